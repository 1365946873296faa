// SPDX-License-Identifier: GPL-3.0-or-later
// AcquisitionEngine: runs one z-stack plan on a ConfocalMicroscope into a run folder.
//
// States: idle -> validating -> running -> finishing -> done | failed | aborted | interrupted (and back to
// idle for the next run). interrupted is an abort for a reason outside the run (SIGTERM): resumable. Threads: run() works on the caller's thread (focus moves and scans) and starts one writer
// thread; slices pass between them through a BoundedQueue (back-pressure: when storage falls behind,
// the scan waits, and a wait longer than EngineOptions::queue_timeout fails the run; nothing is dropped).
// abort(), interrupt(), pause(), resume(), state() and progress() may be called from any thread.
//
// Device errors of the kinds RetryPolicy::retry_on names (timeouts, disconnects) are retried on the same
// slice with exponential back-off; when the attempts run out the run fails with the last error.
//
// The stop sequence (finishing): stop acquiring; close the queue; let the writer drain and store every
// slice already acquired; close the OME-TIFF; unlock the devices and close the laser shutter; write
// run.json; publish `stop`.
//
// Run folder: stack.ome.tif (all channels, XYCZT), run.json, truth.json when the source is simulated,
// and events.jsonl (every document, one per line).
//
// A tile scan or time series (plan `tiles:` / `timelapse:`) is the same run with more stacks: for each
// time point, for each tile, the stage moves to the tile (and settles), then the z-stack; one OME-TIFF
// per stack, tiles/tTTT_tileNNN.ome.tif (time point, tile in acquisition order), each plane with its
// stage position (PositionX/Y/Z). The unit stays the slice, numbered across the stacks (slice k is
// slice k % slices of stack k / slices), so pause, abort and resume work as for one z-stack: a resumed
// run moves the stage back to the tile it stopped in and continues at the next slice. run.json lists
// the tiles with their nominal positions; truth.json (simulated stage) the true ones.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/documents.hpp"
#include "lithoscan/acquisition/plan.hpp"
#include "lithoscan/acquisition/run_control.hpp"
#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/hal/microscope.hpp"

namespace lithoscan::acquisition {


struct EngineOptions : RunEngineOptions {
  bool fsync = true;                                     // durability per slice (tests may turn it off)
  double disk_margin = 1.05;                             // free space needed: planned bytes x margin
};

struct Progress {
  std::uint32_t planned = 0;
  std::uint32_t acquired = 0;
  std::uint32_t stored = 0;
  std::uint32_t retries = 0;
  RunState state = RunState::idle;
  QueueCounters queue;   // the acquisition -> storage queue of the run in progress (zero between runs)
  // Tile scans and time series: the stack being acquired (planned and acquired count slices of all stacks).
  std::uint32_t tile = 0, tiles = 1, time_point = 0, time_points = 1;
};

// RunOutcome (run_control.hpp) with the slices.
struct RunSummary : RunOutcome {
  std::uint32_t planned = 0;
  std::uint32_t stored = 0;       // slices durable in the stack (including any resumed from)
  std::uint32_t first_slice = 0;  // where this run started (non-zero when resumed)
};

// Everything derived from a plan before anything moves.
struct ValidatedPlan {
  ZStackPlan plan;
  hal::ValidatedSettings settings;
  std::uint64_t planned_bytes = 0;
  // Tile scans, acquisition order: the nominal tile centres in sample coordinates (um along the image
  // axes, the plan's frame) and the stage moves that place them (the stage calibration's inverse).
  std::vector<std::array<double, 2>> tile_positions;
  std::vector<std::array<double, 2>> stage_positions;
  hal::StageCalibration stage_calibration;  // the one applied (identity for an uncalibrated simulator)
  double stack_estimate_s = 0.0;                      // one time point, at the instrument's timing
};

class AcquisitionEngine : public EngineControls {
 public:
  AcquisitionEngine(hal::ConfocalMicroscope& microscope, EngineOptions options = {});
  ~AcquisitionEngine();
  AcquisitionEngine(const AcquisitionEngine&) = delete;
  AcquisitionEngine& operator=(const AcquisitionEngine&) = delete;

  // Checks the plan against the instrument; touches nothing. Errors point at the plan's keys.
  [[nodiscard]] Result<ValidatedPlan> validate(const ZStackPlan& plan) const;

  // Validates and runs the plan to its end, on this thread. An invalid plan, an unusable folder or too
  // little disk space return an error and leave nothing behind. Once the run has started, the result is
  // a RunSummary (state done, failed or aborted) and the folder holds what was stored.
  Result<RunSummary> run(const ZStackPlan& plan, const std::filesystem::path& folder, const DocumentCallback& on_document,
                         RunOptions options = {});

  // abort(), interrupt(), pause(), resume(), paused(), state(): EngineControls (run_control.hpp).
  [[nodiscard]] Progress progress() const;

 private:
  class Slices;  // the z-stack as a kind of run (engine.cpp)
  hal::ConfocalMicroscope& microscope_;
  EngineOptions options_;
  std::atomic<std::uint32_t> retries_{0};
  std::atomic<std::uint32_t> planned_{0}, acquired_{0}, stored_{0};
  std::atomic<std::uint32_t> tile_{0}, tiles_{1}, time_point_{0}, time_points_{1};
};

}  // namespace lithoscan::acquisition
