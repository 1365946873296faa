// SPDX-License-Identifier: GPL-3.0-or-later
// The LAS reader (formats/src/las.cpp) on uncompressed files: the streaming reader chunk by chunk, then
// the whole-file cloud conversion. Inputs whose point-format byte says LAZ (bit 7 or 6 of byte 104 of the
// public header block, ASPRS LAS 1.4 R15 table 3 and LASzip's convention) are left to fuzz_laz: decoding
// a LAZ chunk costs a thousand times a LAS record, and the LAZ seeds made this harness 8-40 exec/s.
#include "fuzz_support.hpp"
#include "lithoscan/formats/las.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  constexpr std::size_t las_fuzz_format_byte = 104;
  if (size > las_fuzz_format_byte && (data[las_fuzz_format_byte] & 0xC0) != 0) return 0;
  const auto path = lithoscan::fuzz::as_file(data, size);
  auto reader = LasReader::open(path);
  if (!reader) return 0;
  if (reader->header().compressed) return 0;
  LasPoints points;
  for (int chunk = 0; chunk < 64 && reader->points_remaining() > 0; ++chunk) {
    auto n = reader->read(points, 4096);
    if (!n || *n == 0) break;
  }
  (void)read_las(path);
  return 0;
}
