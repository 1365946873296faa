// SPDX-License-Identifier: GPL-3.0-or-later
// TIFF / OME-TIFF / ImageJ reader: probe, then every channel's stack (formats/src/tiff_reader.cpp).
#include "fuzz_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  const auto path = lithoscan::fuzz::as_file(data, size);
  auto info = probe_tiff(path);
  if (!info) return 0;
  (void)find_channel(*info, "0");
  for (std::uint32_t c = 0; c < info->channels && c < 4; ++c) {
    auto stack = read_tiff_channel(path, c, true);
    if (!stack) break;
  }
  return 0;
}
