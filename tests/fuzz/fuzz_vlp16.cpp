// SPDX-License-Identifier: GPL-3.0-or-later
// The VLP-16 data-packet decoder (protocols/vlp16), and the point of every return it decoded.
#include <cmath>

#include "fuzz_support.hpp"
#include "lithoscan/protocols/vlp16/vlp16.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::drivers::lidar;
  auto packet = decode_vlp16({reinterpret_cast<const std::byte*>(data), size});
  if (!packet) return 0;
  for (const auto& r : packet->returns) {
    if (!(r.azimuth_deg >= 0.0 && r.azimuth_deg < 360.0) || !std::isfinite(r.range_m)) std::abort();
    (void)vlp16_point(r);
  }
  return 0;
}
