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
    : consumer_(std::make_unique<tun::LiveTunnelConsumer>(std::move(design), tun::TunnelParams{}, out / "deviation-map-live.png")),
      out_(std::move(out)),
      verbose_(verbose) {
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
  std::shared_ptr<const PointSector> s;
  while (true) {
    const auto status = queue_.pop(s, std::chrono::milliseconds(200));
    if (status == QueueStatus::timeout) continue;
    if (status == QueueStatus::closed) break;
    if (error_) continue;
    if (auto r = consumer_->consume(*s); !r) error_ = r.error();
  }
}

Result<nlohmann::json> LiveTunnel::finish() {
  queue_.close();
  if (thread_.joinable()) thread_.join();
  if (error_) return fail(*error_);
  auto outputs = consumer_->finish(out_, {});
  if (!outputs) return fail(outputs.error());
  return outputs->report;
}

}  // namespace lithoscan::cli
