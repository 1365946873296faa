// SPDX-License-Identifier: GPL-3.0-or-later
// The PCD reader: ascii, binary and binary_compressed (LZF) (formats/src/point_cloud_io.cpp).
#include "fuzz_support.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)lithoscan::formats::read_pcd(lithoscan::fuzz::as_file(data, size));
  return 0;
}
