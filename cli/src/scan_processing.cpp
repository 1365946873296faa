// SPDX-License-Identifier: GPL-3.0-or-later
#include "scan_processing.hpp"

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"

namespace lithoscan::cli {

namespace tun = lithoscan::processing::tunnel;

Result<std::unique_ptr<LiveTunnel>> LiveTunnel::open(const std::string& design_file, std::filesystem::path out, bool verbose) {
  auto design = load_tunnel_design(design_file);
  if (!design) return fail(design.error());
  return std::unique_ptr<LiveTunnel>(new LiveTunnel(std::move(*design), std::move(out), verbose));
}

LiveTunnel::LiveTunnel(TunnelDesign design, std::filesystem::path out, bool verbose)
    : consumer_(std::make_unique<tun::TunnelConsumer>(std::move(design), tun::TunnelParams{})), out_(std::move(out)), verbose_(verbose) {
  thread_ = std::jthread([this] { run(); });
}

LiveTunnel::~LiveTunnel() {
  queue_.close();
  if (thread_.joinable()) thread_.join();
}

void LiveTunnel::push(std::shared_ptr<const PointSector> sector) {
  if (queue_.push(std::move(sector), std::chrono::seconds(120)) == QueueStatus::timeout && !error_) {
    error_ = Error{Errc::resource_exhausted, "live tunnel processing fell more than 120 s behind the scan"};
  }
}

void LiveTunnel::run() {
  std::error_code ec;
  std::shared_ptr<const PointSector> s;
  auto last_preview = std::chrono::steady_clock::now();
  std::uint64_t sectors = 0;
  while (true) {
    const auto status = queue_.pop(s, std::chrono::milliseconds(200));
    if (status == QueueStatus::timeout) continue;
    if (status == QueueStatus::closed) break;
    if (error_) continue;
    if (auto r = consumer_->consume(*s); !r) {
      error_ = r.error();
      continue;
    }
    ++sectors;
    // The live map, at most every half second (and after the first sector).
    if (sectors == 1 || std::chrono::steady_clock::now() - last_preview > std::chrono::milliseconds(500)) {
      last_preview = std::chrono::steady_clock::now();
      std::filesystem::create_directories(out_, ec);
      if (auto png = consumer_->preview_png(); png) (void)write_file_atomic(out_ / "deviation-map-live.png", *png);
    }
  }
}

Result<nlohmann::json> LiveTunnel::finish() {
  queue_.close();
  if (thread_.joinable()) thread_.join();
  if (error_) return fail(*error_);
  if (auto png = consumer_->preview_png(); png) (void)write_file_atomic(out_ / "deviation-map-live.png", *png);
  auto outputs = consumer_->finish(out_, {});
  if (!outputs) return fail(outputs.error());
  return outputs->report;
}

}  // namespace lithoscan::cli
