// SPDX-License-Identifier: GPL-3.0-or-later
// The VLP-16 data packet decoder against packets written byte by byte here, with the numbers the
// VLP-16 User Manual (63-9243 Rev D) uses as its own examples: azimuth 27742 = 277.42 deg, distance
// 51154 = 102.308 m.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

#include "lithoscan/protocols/vlp16/vlp16.hpp"

using namespace lithoscan;
using namespace lithoscan::drivers::lidar;

namespace {

std::vector<std::byte> packet(std::uint16_t first_azimuth = 27742, std::uint16_t step = 20) {
  std::vector<std::byte> p(1206, std::byte{0});
  auto put = [&](std::size_t at, std::uint16_t v) {
    p[at] = std::byte(v & 0xFF);
    p[at + 1] = std::byte(v >> 8);
  };
  for (std::size_t b = 0; b < 12; ++b) {
    p[b * 100] = std::byte{0xFF};
    p[b * 100 + 1] = std::byte{0xEE};
    put(b * 100 + 2, static_cast<std::uint16_t>((first_azimuth + b * step) % 36000));
  }
  put(4, 51154);                 // block 0, point 0: laser 0, first sequence
  p[6] = std::byte{77};          // its reflectivity
  put(4 + 3 * 17, 5000);         // block 0, point 17: laser 1, second sequence -> 10 m
  put(1200, 0x5678);             // timestamp 0x12345678 us
  put(1202, 0x1234);
  p[1204] = std::byte{0x37};
  p[1205] = std::byte{0x22};
  return p;
}

}  // namespace

TEST(Vlp16Format, DecodesTheManualsExampleValues) {
  auto d = decode_vlp16(packet());
  ASSERT_TRUE(d) << d.error().describe();
  EXPECT_EQ(d->timestamp_us, 0x12345678u);
  EXPECT_EQ(d->return_mode, 0x37);
  ASSERT_EQ(d->returns.size(), 384u);
  const auto& r0 = d->returns[0];
  EXPECT_NEAR(r0.range_m, 102.308, 1e-9);
  EXPECT_NEAR(r0.azimuth_deg, 277.42, 1e-9);
  EXPECT_EQ(r0.reflectivity, 77);
  EXPECT_DOUBLE_EQ(r0.elevation_deg, -15.0);
  EXPECT_DOUBLE_EQ(r0.time_offset_us, 0.0);
  // Point 17: laser 1 of the second firing sequence, 55.296 + 2.304 us after the block started; its
  // azimuth is interpolated over the block's gap of 0.20 deg: 277.42 + 0.2 x 57.6 / 110.592.
  const auto& r17 = d->returns[17];
  EXPECT_EQ(r17.laser, 1);
  EXPECT_DOUBLE_EQ(r17.elevation_deg, 1.0);
  EXPECT_NEAR(r17.range_m, 10.0, 1e-12);
  EXPECT_NEAR(r17.time_offset_us, 57.6, 1e-9);
  EXPECT_NEAR(r17.azimuth_deg, 277.42 + 0.2 * 57.6 / 110.592, 1e-9);
  // Block 3 starts 3 x 110.592 us after the packet's timestamp.
  EXPECT_NEAR(d->returns[3 * 32].time_offset_us, 331.776, 1e-9);
  EXPECT_EQ(d->returns[2].range_m, 0.0) << "distance 0 is no return";
}

TEST(Vlp16Format, AzimuthsWrapAtThreeSixtyDegrees) {
  auto d = decode_vlp16(packet(35990, 20));  // 359.90, 0.10, 0.30, ...
  ASSERT_TRUE(d);
  EXPECT_NEAR(d->block_azimuth_deg[1], 0.10, 1e-9);
  const double a16 = d->returns[16].azimuth_deg;  // 359.90 + half the 0.20 gap: 360 = 0
  EXPECT_LT(std::min(a16, 360.0 - a16), 1e-9) << a16;
  for (const auto& r : d->returns) {
    EXPECT_GE(r.azimuth_deg, 0.0);
    EXPECT_LT(r.azimuth_deg, 360.0);
  }
}

TEST(Vlp16Format, PointsFollowTheManualsFrameWithTheVerticalCorrection) {
  Vlp16Return r;
  r.laser = 1;
  r.elevation_deg = 1.0;
  r.azimuth_deg = 90.0;
  r.range_m = 10.0;
  const auto p = vlp16_point(r);
  const double w = std::numbers::pi / 180.0;
  EXPECT_NEAR(p.x(), 10.0 * std::cos(w), 1e-12);
  EXPECT_NEAR(p.y(), 0.0, 1e-12);
  EXPECT_NEAR(p.z(), 10.0 * std::sin(w) - 0.0007, 1e-12);
}

TEST(Vlp16Format, DamagedPacketsSayWhatIsWrong) {
  auto shortp = packet();
  shortp.resize(1000);
  EXPECT_NE(decode_vlp16(shortp).error().message.find("1206 bytes, this one 1000"), std::string::npos);
  auto flag = packet();
  flag[500] = std::byte{0x00};
  EXPECT_NE(decode_vlp16(flag).error().message.find("data block 5 does not start with the flag 0xFFEE"), std::string::npos);
  auto product = packet();
  product[1205] = std::byte{0x28};
  EXPECT_NE(decode_vlp16(product).error().message.find("not a VLP-16"), std::string::npos);
  auto dual = packet();
  dual[1204] = std::byte{0x39};
  auto r = decode_vlp16(dual);
  EXPECT_EQ(r.error().code, Errc::not_supported);
  auto azimuth = packet();
  azimuth[2] = std::byte{0xFF};
  azimuth[3] = std::byte{0xFF};
  EXPECT_NE(decode_vlp16(azimuth).error().message.find("azimuth 65535 is above 35999"), std::string::npos);
}
