// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/run_control.hpp"

#include <algorithm>

namespace lithoscan::acquisition {

std::string_view run_state_name(RunState s) noexcept {
  switch (s) {
    case RunState::idle: return "idle";
    case RunState::validating: return "validating";
    case RunState::running: return "running";
    case RunState::finishing: return "finishing";
    case RunState::done: return "done";
    case RunState::failed: return "failed";
    case RunState::aborted: return "aborted";
    case RunState::interrupted: return "interrupted";
  }
  return "unknown";
}


bool RetryPolicy::retries(Errc code) const { return std::find(retry_on.begin(), retry_on.end(), code) != retry_on.end(); }

std::chrono::milliseconds RetryPolicy::next(std::chrono::milliseconds current) const {
  return std::min(max_backoff, std::chrono::milliseconds(static_cast<std::int64_t>(static_cast<double>(current.count()) * backoff_factor)));
}

void RunControl::reset() {
  abort_ = false;
  interrupt_ = false;
  resume();
}

void RunControl::abort() {
  {
    std::lock_guard lock(mutex_);
    abort_ = true;
    paused_ = false;
  }
  cv_.notify_all();
}

void RunControl::interrupt() {
  interrupt_ = true;
  abort();
}

void RunControl::pause() {
  std::lock_guard lock(mutex_);
  paused_ = true;
}

void RunControl::resume() {
  {
    std::lock_guard lock(mutex_);
    paused_ = false;
  }
  cv_.notify_all();
}

bool RunControl::paused() const {
  std::lock_guard lock(mutex_);
  return paused_;
}

bool RunControl::wait_while_paused() {
  std::unique_lock lock(mutex_);
  cv_.wait(lock, [&] { return !paused_ || abort_.load(); });
  return !abort_;
}

bool RunControl::wait_for(std::chrono::milliseconds delay) {
  std::unique_lock lock(mutex_);
  return !cv_.wait_for(lock, delay, [&] { return abort_.load(); });
}

}  // namespace lithoscan::acquisition
