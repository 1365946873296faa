// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/simulators/vlp16/packet_source.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <deque>
#include <numbers>
#include <random>
#include <thread>

#include "lithoscan/protocols/vlp16/vlp16.hpp"

namespace lithoscan::sim {
namespace {

using namespace lithoscan::drivers::lidar;
constexpr double kDeg = std::numbers::pi / 180.0;

void put16(std::uint8_t* p, std::uint16_t v) {
  p[0] = static_cast<std::uint8_t>(v & 0xFF);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}

}  // namespace

Vlp16PacketSource::Vlp16PacketSource(Vlp16SimOptions options) : options_(options) {}

double Vlp16PacketSource::packets_per_revolution() const { return 60.0 / options_.rpm / (kVlp16PacketUs * 1e-6); }

double Vlp16PacketSource::range(double azimuth_deg, int laser) const {
  const auto& s = options_.scene;
  const double w = vlp16_elevation_deg()[static_cast<std::size_t>(laser)] * kDeg, a = azimuth_deg * kDeg;
  const Eigen::Vector3d o(0, 0, vlp16_vertical_correction_m()[static_cast<std::size_t>(laser)]);
  const Eigen::Vector3d d(std::cos(w) * std::sin(a), std::cos(w) * std::cos(a), std::sin(w));
  double best = std::numeric_limits<double>::infinity();
  // Lining: (o + t d) projected on the xz plane at radius R (the sensor is inside, so the far root).
  const double qa = d.x() * d.x() + d.z() * d.z();
  if (qa > 1e-12) {
    const double qb = 2.0 * (o.x() * d.x() + o.z() * d.z());
    const double qc = o.x() * o.x() + o.z() * o.z() - s.tunnel_radius_m * s.tunnel_radius_m;
    const double disc = qb * qb - 4 * qa * qc;
    if (disc >= 0) best = (-qb + std::sqrt(disc)) / (2 * qa);
  }
  if (std::isfinite(s.floor_z_m) && d.z() < -1e-12) {
    const double t = (s.floor_z_m - o.z()) / d.z();
    if (t > 0 && t < best) best = t;
  }
  return best <= s.max_range_m ? best : 0.0;
}

double Vlp16PacketSource::distance_to_surface(const Eigen::Vector3d& p) const {
  const auto& s = options_.scene;
  double d = std::fabs(std::hypot(p.x(), p.z()) - s.tunnel_radius_m);
  if (std::isfinite(s.floor_z_m)) d = std::min(d, std::fabs(p.z() - s.floor_z_m));
  return d;
}

std::array<std::uint8_t, 1206> Vlp16PacketSource::next() {
  std::array<std::uint8_t, 1206> p{};
  const double t0_us = static_cast<double>(made_) * kVlp16PacketUs;  // since the first packet
  const double deg_per_us = options_.rpm * 360.0 / 60.0 * 1e-6;
  const auto azimuth_at = [&](double t_us) { return std::fmod(options_.start_azimuth_deg + deg_per_us * t_us, 360.0); };
  for (std::size_t b = 0; b < kVlp16Blocks; ++b) {
    std::uint8_t* block = p.data() + b * 100;
    block[0] = 0xFF;
    block[1] = 0xEE;
    const double block_us = t0_us + static_cast<double>(b) * 2.0 * kVlp16SequenceUs;
    const auto raw_azimuth = static_cast<std::uint16_t>(static_cast<long>(std::lround(azimuth_at(block_us) * 100.0)) % 36000);
    put16(block + 2, raw_azimuth);
    for (std::size_t point = 0; point < 32; ++point) {
      const std::size_t sequence = point / 16, laser = point % 16;
      const double fire_us = block_us + static_cast<double>(sequence) * kVlp16SequenceUs + static_cast<double>(laser) * kVlp16FiringUs;
      const double r = range(azimuth_at(fire_us), static_cast<int>(laser));
      const double z = r * std::sin(vlp16_elevation_deg()[laser] * kDeg) + vlp16_vertical_correction_m()[laser];
      const bool on_floor = std::isfinite(options_.scene.floor_z_m) && std::fabs(z - options_.scene.floor_z_m) < 1e-6;
      std::uint8_t* at = block + 4 + point * 3;
      put16(at, static_cast<std::uint16_t>(std::min(65535.0, std::round(r / 0.002))));
      at[2] = r > 0 ? (on_floor ? options_.scene.floor_reflectivity : options_.scene.wall_reflectivity) : 0;
    }
  }
  last_timestamp_ = static_cast<std::uint32_t>(
      (static_cast<std::uint64_t>(options_.start_timestamp_us) + static_cast<std::uint64_t>(std::llround(t0_us))) % kVlp16HourUs);
  const std::uint32_t ts = last_timestamp_;
  put16(p.data() + 1200, static_cast<std::uint16_t>(ts & 0xFFFF));
  put16(p.data() + 1202, static_cast<std::uint16_t>(ts >> 16));
  p[1204] = options_.return_mode;
  p[1205] = kVlp16ProductId;
  ++made_;
  return p;
}

Result<Vlp16SendReport> send_vlp16(Vlp16PacketSource& source, const std::string& host, int port, std::uint64_t packets,
                                   const Vlp16SendOptions& o) {
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(static_cast<std::uint16_t>(port));
  if (inet_pton(AF_INET, host.c_str(), &to.sin_addr) != 1) return fail(Errc::invalid_argument, "vlp16 simulator: bad host '{}'", host);
  const int fd = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return fail(Errc::io_error, "vlp16 simulator: socket: {}", std::strerror(errno));
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Vlp16SendReport report;
  std::deque<std::pair<std::uint64_t, std::array<std::uint8_t, 1206>>> held;  // (release at, packet)
  const auto started = std::chrono::steady_clock::now();
  auto send = [&](const std::uint8_t* data, std::size_t size) -> bool {
    while (true) {
      const auto n = ::sendto(fd, data, size, 0, reinterpret_cast<const sockaddr*>(&to), sizeof to);
      if (n >= 0) return true;
      if (errno == ENOBUFS || errno == EAGAIN) {
        std::this_thread::yield();
        continue;
      }
      return false;
    }
  };
  for (std::uint64_t i = 0; i < packets; ++i) {
    if (o.paced) {
      std::this_thread::sleep_until(started + std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(i) * kVlp16PacketUs * 1000.0 / std::max(1e-3, o.speedup))));
    }
    auto packet = source.next();
    ++report.made;
    if (u(rng) < o.loss) {
      ++report.dropped;
      report.dropped_indices.push_back(i);
    } else if (u(rng) < o.reorder) {
      held.emplace_back(i + static_cast<std::uint64_t>(std::max(1, o.reorder_distance)), packet);
      ++report.reordered;
    } else {
      if (!send(packet.data(), packet.size())) {
        ::close(fd);
        return fail(Errc::io_error, "vlp16 simulator: send: {}", std::strerror(errno));
      }
      ++report.sent;
    }
    while (!held.empty() && held.front().first <= i) {
      send(held.front().second.data(), held.front().second.size());
      ++report.sent;
      held.pop_front();
    }
    if (u(rng) < o.garbage) {
      std::vector<std::uint8_t> junk(100 + static_cast<std::size_t>(u(rng) * 1300));
      for (auto& b : junk) b = static_cast<std::uint8_t>(rng());
      send(junk.data(), junk.size());
      ++report.garbage;
    }
  }
  for (auto& h : held) {
    send(h.second.data(), h.second.size());
    ++report.sent;
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  ::close(fd);
  return report;
}

}  // namespace lithoscan::sim
