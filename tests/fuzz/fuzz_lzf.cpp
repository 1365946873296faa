// SPDX-License-Identifier: GPL-3.0-or-later
// The LZF codec of binary_compressed PCD on its own: the first 4 bytes (little-endian) are the size the
// caller expects, the rest the compressed stream. What decompresses is compressed again and must come
// back unchanged.
#include <cstring>

#include "fuzz_support.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  if (size < 4) return 0;
  std::uint32_t expected = 0;
  std::memcpy(&expected, data, 4);
  expected %= 1u << 17;
  auto out = lzf_decompress({data + 4, size - 4}, expected);
  if (out) {
    const auto again = lzf_compress(*out);
    auto back = lzf_decompress(again, out->size());
    if (!back || *back != *out) std::abort();
  }
  return 0;
}
