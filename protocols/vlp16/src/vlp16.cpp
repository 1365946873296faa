// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/protocols/vlp16/vlp16.hpp"

#include <cmath>
#include <numbers>

namespace lithoscan::drivers::lidar {
namespace {

std::uint16_t u16(std::span<const std::byte> p, std::size_t at) {
  return static_cast<std::uint16_t>(std::to_integer<unsigned>(p[at]) | (std::to_integer<unsigned>(p[at + 1]) << 8));
}

std::uint32_t u32(std::span<const std::byte> p, std::size_t at) {
  return static_cast<std::uint32_t>(u16(p, at)) | (static_cast<std::uint32_t>(u16(p, at + 2)) << 16);
}

double wrap360(double a) {
  a = std::fmod(a, 360.0);
  return a < 0 ? a + 360.0 : a;
}

}  // namespace

const std::array<double, kVlp16Lasers>& vlp16_elevation_deg() {
  static const std::array<double, kVlp16Lasers> a{-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15};
  return a;
}

const std::array<double, kVlp16Lasers>& vlp16_vertical_correction_m() {
  static const std::array<double, kVlp16Lasers> c{0.0112,  -0.0007, 0.0097,  -0.0022, 0.0081,  -0.0037, 0.0066,  -0.0051,
                                                  0.0051,  -0.0066, 0.0037,  -0.0081, 0.0022,  -0.0097, 0.0007,  -0.0112};
  return c;
}

Result<Vlp16Packet> decode_vlp16(std::span<const std::byte> p) {
  if (p.size() != kVlp16PacketBytes) {
    return fail(Errc::corrupted_data, "a VLP-16 data packet has {} bytes, this one {}", kVlp16PacketBytes, p.size());
  }
  Vlp16Packet out;
  out.timestamp_us = u32(p, 1200);
  out.return_mode = std::to_integer<std::uint8_t>(p[1204]);
  out.product_id = std::to_integer<std::uint8_t>(p[1205]);
  if (out.product_id != kVlp16ProductId) {
    return fail(Errc::corrupted_data, "product id 0x{:02x} is not a VLP-16 (0x22)", out.product_id);
  }
  if (out.return_mode == kReturnDual) {
    return fail(Errc::not_supported, "dual return mode is not supported: set the sensor to Strongest or Last return");
  }
  if (out.return_mode != kReturnStrongest && out.return_mode != kReturnLast) {
    return fail(Errc::corrupted_data, "return mode 0x{:02x} is not 0x37, 0x38 or 0x39", out.return_mode);
  }
  if (out.timestamp_us >= kVlp16HourUs) {
    return fail(Errc::corrupted_data, "timestamp {} us is past the hour", out.timestamp_us);
  }
  for (std::size_t b = 0; b < kVlp16Blocks; ++b) {
    const std::size_t at = b * 100;
    if (std::to_integer<unsigned>(p[at]) != 0xFF || std::to_integer<unsigned>(p[at + 1]) != 0xEE) {
      return fail(Errc::corrupted_data, "data block {} does not start with the flag 0xFFEE", b);
    }
    const std::uint16_t az = u16(p, at + 2);
    if (az > 35999) return fail(Errc::corrupted_data, "data block {}: azimuth {} is above 35999", b, az);
    out.block_azimuth_deg[b] = az / 100.0;
  }
  const auto& elevation = vlp16_elevation_deg();
  out.returns.reserve(kVlp16Blocks * 32);
  double last_gap = 0.0;
  for (std::size_t b = 0; b < kVlp16Blocks; ++b) {
    const double a = out.block_azimuth_deg[b];
    double gap = last_gap;
    if (b + 1 < kVlp16Blocks) {
      gap = wrap360(out.block_azimuth_deg[b + 1] - a);
      last_gap = gap;
    }
    for (std::size_t point = 0; point < 32; ++point) {
      const std::size_t at = b * 100 + 4 + point * 3;
      const std::size_t sequence = point / 16, laser = point % 16;
      const double offset_us = static_cast<double>(sequence) * kVlp16SequenceUs + static_cast<double>(laser) * kVlp16FiringUs;
      Vlp16Return r;
      r.laser = static_cast<std::uint8_t>(laser);
      r.elevation_deg = elevation[laser];
      r.range_m = u16(p, at) * 0.002;
      r.reflectivity = std::to_integer<std::uint8_t>(p[at + 2]);
      r.azimuth_deg = wrap360(a + gap * offset_us / (2.0 * kVlp16SequenceUs));
      r.time_offset_us = (static_cast<double>(b) * 2.0 * kVlp16SequenceUs) + offset_us;
      out.returns.push_back(r);
    }
  }
  return out;
}

Eigen::Vector3d vlp16_point(const Vlp16Return& r) {
  constexpr double deg = std::numbers::pi / 180.0;
  const double w = r.elevation_deg * deg, a = r.azimuth_deg * deg;
  return {r.range_m * std::cos(w) * std::sin(a), r.range_m * std::cos(w) * std::cos(a),
          r.range_m * std::sin(w) + vlp16_vertical_correction_m()[r.laser]};
}

}  // namespace lithoscan::drivers::lidar
