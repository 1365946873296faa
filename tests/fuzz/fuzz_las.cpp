// SPDX-License-Identifier: GPL-3.0-or-later
// The LAS reader (formats/src/las.cpp) on uncompressed files: the streaming reader chunk by chunk, then
// the whole-file cloud conversion. Inputs whose point-format byte says LAZ (ASPRS LAS 1.4 R15 table 3,
// and LASzip's bit 7 or 6) are left to fuzz_laz: decoding a LAZ chunk costs a thousand times a LAS
// record, and the LAZ seeds made the combined harness run at 8-40 exec/s.
#include "fuzz_las_common.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (lithoscan::fuzz::says_laz(data, size)) return 0;
  lithoscan::fuzz::read_las_file(lithoscan::fuzz::as_file(data, size));
  return 0;
}
