// SPDX-License-Identifier: GPL-3.0-or-later
// The Wavefront OBJ reader (formats/src/obj.cpp).
#include "fuzz_support.hpp"
#include "lithoscan/formats/obj.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)lithoscan::formats::read_obj(lithoscan::fuzz::as_file(data, size));
  return 0;
}
