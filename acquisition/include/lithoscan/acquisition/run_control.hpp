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
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan::acquisition {

// A run's states: idle -> validating -> running -> finishing -> done | failed | aborted | interrupted
// (and back to idle for the next run). interrupted is an abort for a reason outside the run (a signal,
// a shutdown): resumable.
enum class RunState { idle, validating, running, finishing, done, failed, aborted, interrupted };
std::string_view run_state_name(RunState s) noexcept;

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

// What every engine takes, whatever its unit of data (engine.hpp and laser_scan.hpp add their own).
struct RunEngineOptions {
  std::size_t queue_capacity = 8;                  // units between acquisition and storage
  std::chrono::milliseconds queue_timeout{60000};  // longest wait for storage before failing the run
  std::string profile_name;                        // for run.json
  std::string run_id;                              // for documents; generated when empty
  RetryPolicy retry;                               // device errors while acquiring a unit
  // Group commit: the writer stores up to this many queued units with one round of fdatasyncs (1 =
  // one by one). Each unit is announced only after its group is durable.
  std::size_t max_group = 16;
  // A unit durable later than this after it was acquired fails the run: the storage cannot keep up
  // (0 = no bound, for callers that bound it themselves; lithoscand always sets one, 10 s by default).
  std::chrono::milliseconds max_durable_latency{10000};
};

struct RunOptions {
  bool resume = false;  // continue the run in the folder from its next unit
};

// How a run that started ended, whatever its unit (RunSummary and ScanSummary add their counts).
struct RunOutcome {
  std::string run_id;
  RunState state = RunState::idle;
  std::optional<Error> error;  // why it failed or was aborted
  std::filesystem::path folder;
  std::vector<std::filesystem::path> files;
  std::vector<std::string> warnings;
  double wall_s = 0.0;
  std::uint32_t retries = 0;   // units (slices, station sweeps) tried again after a device error
  QueueCounters queue;         // the acquisition -> storage queue
  nlohmann::json report;       // what run.json holds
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

// What every engine offers its caller, the same for a z-stack and a laser scan: the run's controls
// (abort and interrupt stop after the unit in progress; pause holds between units), its state and its
// storage queue. Every method may be called from any thread.
class EngineControls {
 public:
  void abort() { control_.abort(); }
  void interrupt() { control_.interrupt(); }
  void pause() { control_.pause(); }
  void resume() { control_.resume(); }
  [[nodiscard]] bool paused() const { return control_.paused(); }
  [[nodiscard]] RunControl& control() noexcept { return control_; }
  [[nodiscard]] RunState state() const noexcept { return state_.load(); }
  // The acquisition -> storage queue of the run in progress (zero between runs).
  [[nodiscard]] QueueCounters queue() const {
    std::lock_guard lock(queue_mutex_);
    return queue_counters_ ? queue_counters_() : QueueCounters{};
  }

  // What the run skeleton (acquisition/src/run_skeleton.hpp) works with: the state, the controls and
  // the hook through which queue() reads the run's queue.
  struct Core {
    std::atomic<RunState>& state;
    RunControl& control;
    std::mutex& queue_mutex;
    std::function<QueueCounters()>& queue_counters;
  };

 protected:
  EngineControls() = default;
  ~EngineControls() = default;
  [[nodiscard]] Core core() noexcept { return {state_, control_, queue_mutex_, queue_counters_}; }
  RunControl control_;
  std::atomic<RunState> state_{RunState::idle};

 private:
  mutable std::mutex queue_mutex_;
  std::function<QueueCounters()> queue_counters_;
};

}  // namespace lithoscan::acquisition
