// SPDX-License-Identifier: GPL-3.0-or-later
// The PLY reader, ASCII and binary (formats/src/ply.cpp), and the conversion of what it read to a mesh.
#include "fuzz_support.hpp"
#include "lithoscan/formats/ply.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  auto ply = read_ply(lithoscan::fuzz::as_file(data, size));
  if (ply) (void)to_mesh(std::move(*ply));
  return 0;
}
