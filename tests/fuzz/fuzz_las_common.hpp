// SPDX-License-Identifier: GPL-3.0-or-later
// What fuzz_las and fuzz_laz share: which inputs are LAZ (the point-format byte, byte 104 of the LAS
// public header block, with LASzip's compression bit 7 or 6 set), and the reader's calls on one file:
// the streaming reader chunk by chunk, then the whole-file cloud conversion.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>

#include "lithoscan/formats/las.hpp"

namespace lithoscan::fuzz {

inline bool says_laz(const std::uint8_t* data, std::size_t size) {
  constexpr std::size_t format_byte = 104;
  return size > format_byte && (data[format_byte] & 0xC0) != 0;
}

inline void read_las_file(const std::filesystem::path& path) {
  using namespace lithoscan::formats;
  auto reader = LasReader::open(path);
  if (!reader) return;
  LasPoints points;
  for (int chunk = 0; chunk < 64 && reader->points_remaining() > 0; ++chunk) {
    auto n = reader->read(points, 4096);
    if (!n || *n == 0) break;
  }
  (void)read_las(path);
}

}  // namespace lithoscan::fuzz
