// SPDX-License-Identifier: GPL-3.0-or-later
// The Velodyne VLP-16 data packet (VLP-16 User Manual 63-9243 Rev D, chapter 9 "Sensor Data"), decoded
// into returns with their precise azimuth, elevation, range and time. Pure functions; any thread. The
// udp_lidar back end and its tests use it; the packet simulator (simulators/vlp16) writes packets with
// its own encoder.
//
// The packet is the 1206-byte UDP payload sent to port 2368 (1248 bytes on the wire with the 42-byte
// Ethernet/IP/UDP headers):
//   12 data blocks of 100 bytes: flag 0xFF 0xEE, azimuth (uint16 LE, hundredths of a degree, 0-35999),
//       32 data points of 3 bytes: distance (uint16 LE, 2 mm units; 0 = no return), calibrated
//       reflectivity (uint8). Points 0-15 are the first firing sequence of laser IDs 0-15, points 16-31
//       the second; one firing sequence takes 55.296 us, one laser firing 2.304 us (section 9.4).
//   timestamp: uint32 LE at offset 1200, microseconds past the top of the hour, of the first firing of
//       the packet; the packet period is 24 x 55.296 us = 1327.104 us (753.5 packets/s).
//   factory bytes at 1204-1205: return mode (0x37 strongest, 0x38 last, 0x39 dual) and product id
//       (0x22 VLP-16 and Puck LITE). Single-return modes are decoded; dual return is refused.
// Elevation and vertical correction of laser IDs 0-15: manual Table 9-1. Point coordinates (section 9.2,
// sensor frame, metres): x = R cos(w) sin(a), y = R cos(w) cos(a), z = R sin(w) + vertical correction.
// The azimuth of each firing is interpolated between blocks (section 9.5):
//   a = a_block + gap x (sequence x 55.296 + laser x 2.304) / (2 x 55.296), gap = next block's a - a_block.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"

namespace lithoscan::drivers::lidar {

inline constexpr std::size_t kVlp16PacketBytes = 1206;
inline constexpr std::size_t kVlp16Blocks = 12;
inline constexpr std::size_t kVlp16Lasers = 16;
inline constexpr double kVlp16FiringUs = 2.304;
inline constexpr double kVlp16SequenceUs = 55.296;
inline constexpr double kVlp16PacketUs = 24.0 * kVlp16SequenceUs;  // 1327.104
inline constexpr std::uint32_t kVlp16HourUs = 3600u * 1000000u;
inline constexpr std::uint8_t kVlp16ProductId = 0x22;
inline constexpr std::uint8_t kReturnStrongest = 0x37, kReturnLast = 0x38, kReturnDual = 0x39;

const std::array<double, kVlp16Lasers>& vlp16_elevation_deg();         // by laser ID
const std::array<double, kVlp16Lasers>& vlp16_vertical_correction_m();  // by laser ID

struct Vlp16Return {
  double azimuth_deg = 0.0;    // precise (interpolated), [0, 360)
  double elevation_deg = 0.0;
  double range_m = 0.0;        // 0: no return
  std::uint8_t reflectivity = 0;
  std::uint8_t laser = 0;
  double time_offset_us = 0.0; // from the packet's timestamp
};

struct Vlp16Packet {
  std::uint32_t timestamp_us = 0;  // past the top of the hour
  std::uint8_t return_mode = 0;
  std::uint8_t product_id = 0;
  std::array<double, kVlp16Blocks> block_azimuth_deg{};
  std::vector<Vlp16Return> returns;  // 384 in single-return mode, including no-returns (range 0)
};

// Validates size, flags, azimuths and factory bytes; a bad packet is Errc::corrupted_data saying why.
Result<Vlp16Packet> decode_vlp16(std::span<const std::byte> payload);

// The return in the sensor frame (metres).
Eigen::Vector3d vlp16_point(const Vlp16Return& r);

}  // namespace lithoscan::drivers::lidar
