// SPDX-License-Identifier: GPL-3.0-or-later
// The E57 reader (formats/src/e57.cpp): header, XML section, every scan's points, every page's CRC.
#include "fuzz_support.hpp"
#include "lithoscan/formats/e57.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  auto reader = E57Reader::open(lithoscan::fuzz::as_file(data, size));
  if (!reader) return 0;
  for (std::size_t i = 0; i < reader->scans().size() && i < 8; ++i) {
    lithoscan::PointCloud cloud;
    (void)reader->read_scan(i, cloud);
  }
  (void)reader->verify_all_pages();
  return 0;
}
