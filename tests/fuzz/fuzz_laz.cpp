// SPDX-License-Identifier: GPL-3.0-or-later
// The LAZ decoder (formats/src/laz.cpp) behind the LAS reader: only inputs whose point-format byte
// carries LASzip's compression bit (the rest belong to fuzz_las), decoded chunk by chunk by the
// streaming reader, then once more by the whole-file conversion.
#include "fuzz_las_common.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (!lithoscan::fuzz::says_laz(data, size)) return 0;
  lithoscan::fuzz::read_las_file(lithoscan::fuzz::as_file(data, size));
  return 0;
}
