// SPDX-License-Identifier: GPL-3.0-or-later
#include <system_error>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::processing::tunnel {

LiveTunnelConsumer::LiveTunnelConsumer(TunnelDesign design, TunnelParams params, std::filesystem::path live_png,
                                       std::chrono::milliseconds interval)
    : consumer_(std::move(design), std::move(params)), live_png_(std::move(live_png)), interval_(interval) {}

void LiveTunnelConsumer::write_live() {
  if (live_png_.empty()) return;
  last_ = std::chrono::steady_clock::now();
  std::error_code ec;
  std::filesystem::create_directories(live_png_.parent_path(), ec);
  auto png = consumer_.preview_png();
  // The live map is a preview: a failure to write it is logged, never a processing failure.
  if (png) {
    if (auto r = write_file_atomic(live_png_, *png); !r) log::get("tunnel")->warn("{}", r.error().describe());
  }
}

Result<void> LiveTunnelConsumer::consume(const PointSector& sector) {
  LITHOSCAN_TRY(consumer_.consume(sector));
  ++sectors_;
  if (sectors_ == 1 || std::chrono::steady_clock::now() - last_ > interval_) write_live();
  return {};
}

Result<Outputs> LiveTunnelConsumer::finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) {
  if (sectors_ > 0) write_live();
  return consumer_.finish(out_dir, progress);
}

}  // namespace lithoscan::processing::tunnel
