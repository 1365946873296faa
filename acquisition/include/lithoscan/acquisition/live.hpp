// SPDX-License-Identifier: GPL-3.0-or-later
// Live mode: the scan head images continuously at the current settings and focus, nothing is stored,
// and the newest frame wins (a slot of one: a frame nobody looked at before the next one arrived counts
// as dropped). The operator console uses it to find the sample; the daemon owns one LiveScan at a time
// and never while a run holds the devices (start() refuses then, too).
//
// Threads: start() and stop() from any one controlling thread; the scan loop runs on a thread of its
// own; newest(), wait_newer(), mark_shown() and counters() from any thread.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/hal/microscope.hpp"

namespace lithoscan::acquisition {

// What the operator needs to judge exposure: the value range, mean, a coarse histogram over the
// digitiser's range and how many pixels sit at its top (saturated).
struct FrameStats {
  double min = 0.0;
  double max = 0.0;
  double mean = 0.0;
  std::uint32_t full_scale = 255;             // 2^significant_bits - 1
  std::uint64_t saturated = 0;                // pixels at full_scale
  double saturated_fraction = 0.0;
  std::vector<std::uint32_t> histogram;       // `bins` equal bins over [0, full_scale]
};
FrameStats frame_stats(const Frame& frame, std::size_t bins = 64);

struct LiveFrame {
  std::uint64_t id = 0;                                  // 1, 2, ... within one LiveScan
  std::chrono::system_clock::time_point acquired;        // when the scan returned the frame
  double z_um = 0.0;                                     // focus position while it was scanned
  FrameSet frames;                                       // one per channel, in LiveOptions order
  std::vector<FrameStats> stats;                         // one per channel
};

struct LiveCounters {
  std::uint64_t acquired = 0;   // frames scanned
  std::uint64_t shown = 0;      // frames a client took (mark_shown) before the next arrived
  std::uint64_t dropped = 0;    // frames replaced before anyone took them (newest wins)
  std::uint64_t errors = 0;     // scans that failed (the loop goes on after a pause)
};

struct LiveOptions {
  std::vector<std::string> channels{"fluorescence"};
  // Pause after a failed scan before the next try (a disconnected device is not hammered).
  std::chrono::milliseconds error_pause{500};
};

class LiveScan {
 public:
  // Checks the channels against the microscope's detectors and refuses (busy) while a run holds the
  // devices (lock_for_run), then starts the scan loop. The microscope must outlive the LiveScan.
  static Result<std::unique_ptr<LiveScan>> start(hal::ConfocalMicroscope& microscope, LiveOptions options);
  ~LiveScan();
  LiveScan(const LiveScan&) = delete;
  LiveScan& operator=(const LiveScan&) = delete;

  // Stop sequence: ask the loop to stop, let the scan in progress finish (it has its own deadline),
  // join the thread, wake every waiter. The newest frame stays readable.
  void stop();
  [[nodiscard]] bool running() const noexcept { return !stopping_.load(); }

  [[nodiscard]] std::shared_ptr<const LiveFrame> newest() const;
  // The newest frame once its id is above `after`, or nullptr at the timeout or after stop().
  std::shared_ptr<const LiveFrame> wait_newer(std::uint64_t after, std::chrono::milliseconds timeout) const;
  // A client took frame `id` (counted once per frame; a frame already replaced is not counted).
  void mark_shown(std::uint64_t id);
  [[nodiscard]] LiveCounters counters() const;
  [[nodiscard]] std::optional<Error> last_error() const;
  [[nodiscard]] const LiveOptions& options() const noexcept { return options_; }

 private:
  LiveScan(hal::ConfocalMicroscope& microscope, LiveOptions options);
  void loop();

  hal::ConfocalMicroscope& microscope_;
  const LiveOptions options_;
  std::atomic<bool> stopping_{false};
  mutable std::mutex mutex_;  // guards newest_, shown_id_, counters_, last_error_
  mutable std::condition_variable cv_;
  std::shared_ptr<const LiveFrame> newest_;
  std::uint64_t shown_id_ = 0;  // the newest frame id counted as shown
  LiveCounters counters_;
  std::optional<Error> last_error_;
  std::thread thread_;
};

}  // namespace lithoscan::acquisition
