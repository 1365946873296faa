// SPDX-License-Identifier: GPL-3.0-or-later
// RunControl: what an operator (or the daemon) asks of a running plan, answered between two units of
// data (slices of a z-stack, sectors of a laser scan): pause, resume, abort, interrupt. Both engines
// hold one, so a laser scan pauses and is interrupted exactly as a z-stack is. Its waits (a pause, a
// retry's back-off) end as soon as the run is aborted, so an abort never waits out a back-off.
//
// Threads: every method may be called from any thread; the waits block only the caller.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan::acquisition {

// How a unit whose acquisition failed is tried again (the profile's runs.retry section).
struct RetryPolicy {
  std::uint32_t attempts = 1;                            // 1 = no retry
  std::chrono::milliseconds backoff{200};                // wait before the second attempt
  double backoff_factor = 2.0;                           // each further wait is this much longer
  std::chrono::milliseconds max_backoff{10000};
  std::vector<Errc> retry_on{Errc::timeout, Errc::disconnected};

  [[nodiscard]] bool retries(Errc code) const;
  // The wait after `current`: current x backoff_factor, at most max_backoff.
  [[nodiscard]] std::chrono::milliseconds next(std::chrono::milliseconds current) const;
};

class RunControl {
 public:
  // A new run: not paused, not aborted.
  void reset();
  // Abort stops after the unit in progress (stored units stay); interrupt is an abort for a reason
  // outside the run (a signal, a shutdown), which a later run may resume.
  void abort();
  void interrupt();
  void pause();
  void resume();
  [[nodiscard]] bool paused() const;
  [[nodiscard]] bool aborted() const noexcept { return abort_.load(); }
  [[nodiscard]] bool interrupted() const noexcept { return interrupt_.load(); }

  // Blocks while paused. True when the run may go on, false when it was aborted.
  bool wait_while_paused();
  // Waits `delay` (a retry's back-off). True when it went by, false when the run was aborted first.
  bool wait_for(std::chrono::milliseconds delay);

 private:
  std::atomic<bool> abort_{false};
  std::atomic<bool> interrupt_{false};
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  bool paused_ = false;
};

}  // namespace lithoscan::acquisition
