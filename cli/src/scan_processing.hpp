// SPDX-License-Identifier: GPL-3.0-or-later
// Live tunnel processing during `lithoscan scan --tunnel DESIGN`: stored sectors go through a bounded
// queue to a LiveTunnelConsumer on its own thread (the engine's writer thread only enqueues), which writes
// deviation-map-live.png as the map fills in and the full outputs when the scan ends.
#pragma once

#include <filesystem>
#include <memory>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::cli {

class LiveTunnel {
 public:
  static Result<std::unique_ptr<LiveTunnel>> open(const std::string& design_file, std::filesystem::path out, bool verbose);
  ~LiveTunnel();
  // Called from the scan's writer thread; blocks (back-pressure) while the queue is full.
  void push(std::shared_ptr<const PointSector> sector);
  // Drains the queue, then runs the whole-cloud stages; returns report.json.
  Result<nlohmann::json> finish();

 private:
  LiveTunnel(TunnelDesign design, std::filesystem::path out, bool verbose);
  void run();
  std::unique_ptr<processing::tunnel::LiveTunnelConsumer> consumer_;
  std::filesystem::path out_;
  bool verbose_;
  BoundedQueue<std::shared_ptr<const PointSector>> queue_{64};
  std::optional<Error> error_;
  std::jthread thread_;
};

}  // namespace lithoscan::cli
