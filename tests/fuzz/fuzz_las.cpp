// SPDX-License-Identifier: GPL-3.0-or-later
// The LAS reader and, when the header says compressed, the LAZ decoder (formats/src/las.cpp, laz.cpp):
// the streaming reader chunk by chunk, then the whole-file cloud conversion.
#include "fuzz_support.hpp"
#include "lithoscan/formats/las.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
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
