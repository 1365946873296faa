// SPDX-License-Identifier: GPL-3.0-or-later
// The LAZ decoder (formats/src/laz.cpp) behind the LAS reader: only inputs whose point-format byte
// (byte 104 of the LAS public header block) carries LASzip's compression bit 7 or 6; the rest belong to
// fuzz_las. The streaming reader decodes chunk by chunk, then the whole-file conversion runs once more.
#include "fuzz_support.hpp"
#include "lithoscan/formats/las.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  constexpr std::size_t laz_fuzz_format_byte = 104;
  if (size <= laz_fuzz_format_byte || (data[laz_fuzz_format_byte] & 0xC0) == 0) return 0;
  const auto path = lithoscan::fuzz::as_file(data, size);
  auto reader = LasReader::open(path);
  if (!reader) return 0;
  LasPoints points;
  for (int chunk = 0; chunk < 64 && reader->points_remaining() > 0; ++chunk) {
    auto n = reader->read(points, 4096);
    if (!n || *n == 0) break;
  }
  (void)read_las(path);
  return 0;
}
