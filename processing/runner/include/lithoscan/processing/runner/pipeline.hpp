// SPDX-License-Identifier: GPL-3.0-or-later
// ProcessingPipeline: runs a run's processing steps on their own thread while the scan goes on. The
// executor feeds each stored slice or sector (from the engine's `event` document, or re-read from the
// run folder after a restart) through a bounded queue: when processing falls behind, feed() blocks, which holds
// the engine's writer and so the scan (back-pressure); a wait past the deadline is an error that fails
// the run loudly, with the counters. Nothing is dropped.
//
// Stop sequence: finish() closes the queue; the thread consumes what is queued, calls every step's
// finish() into <run>/results/<step>/, reports each result, and ends; wait() joins it. cancel() instead
// drops what is queued on purpose (the run did not complete; a resume re-feeds the stored slices).
//
// Threads: feed(), finish(), cancel(), wait() from the executor; counters() from any thread; the
// callbacks come from the pipeline's thread.
#pragma once

#include <atomic>
#include <chrono>
#include <filesystem>
#include <functional>
#include <optional>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/processing/runner/steps.hpp"

namespace lithoscan::processing {

struct StepResult {
  std::string step, channel;
  std::optional<Error> error;        // why the step failed
  std::vector<std::string> files;    // relative to the run folder
  double seconds = 0.0;              // in finish()
};

struct PipelineCallbacks {
  std::function<void(const std::string& step, const StageProgress&)> on_progress;
  std::function<void(const StepResult&)> on_result;
};

class ProcessingPipeline {
 public:
  ProcessingPipeline(std::vector<StepBinding> bindings, std::filesystem::path run_folder, std::size_t capacity,
                     std::chrono::milliseconds timeout, PipelineCallbacks callbacks);
  ~ProcessingPipeline();
  ProcessingPipeline(const ProcessingPipeline&) = delete;
  ProcessingPipeline& operator=(const ProcessingPipeline&) = delete;

  [[nodiscard]] bool empty() const noexcept { return bindings_.empty(); }
  // Slice `index` (0, 1, 2, ... without gaps). Blocks while the queue is full, up to the timeout.
  Result<void> feed(std::uint32_t index, std::shared_ptr<const FrameSet> frames);
  // Sector `index` of a laser scan (counted over all stations, without gaps); as feed().
  Result<void> feed_sector(std::uint32_t index, std::shared_ptr<const PointSector> sector);
  // A pause before each item (daemon configuration processing.delay_ms): rehearses a back end that
  // cannot keep up, so that back-pressure and the loud failure can be tried end to end. Call before
  // the first feed.
  void set_item_delay(std::chrono::milliseconds delay) noexcept { delay_ = delay; }
  void finish();
  void cancel();
  // Joins the thread; the results of the steps that finished (after finish()).
  std::vector<StepResult> wait();

  [[nodiscard]] QueueCounters counters() const { return queue_.counters(); }
  [[nodiscard]] std::uint32_t consumed() const noexcept { return consumed_.load(); }
  [[nodiscard]] std::chrono::milliseconds timeout() const noexcept { return timeout_; }

 private:
  struct Item {
    std::uint32_t index = 0;
    std::shared_ptr<const FrameSet> frames;
    std::shared_ptr<const PointSector> sector;
  };
  Result<void> push(Item item, const char* unit);
  void loop();

  std::vector<StepBinding> bindings_;
  std::vector<std::optional<Error>> failed_;
  std::filesystem::path folder_;
  std::chrono::milliseconds timeout_;
  std::chrono::milliseconds delay_{0};
  PipelineCallbacks callbacks_;
  BoundedQueue<Item> queue_;
  std::atomic<bool> cancelled_{false};
  std::atomic<std::uint32_t> consumed_{0};
  std::vector<StepResult> results_;
  std::thread thread_;
};

}  // namespace lithoscan::processing
