// SPDX-License-Identifier: GPL-3.0-or-later
// A stored run folder as a source of processing: what run.json says of it (kind, plan steps, channels,
// voxel size, how much is stored) and the stored slices (stack.ome.tif) or sectors (sectors/*.ply) fed
// to a ProcessingPipeline in order, exactly as they were fed live. Used by `lithoscan process RUN_DIR`,
// POST /api/v1/runs/{id}/process, and by a resumed run to re-feed its steps.
//
// Threads: the feeds run on the caller's thread and block on the pipeline's back-pressure.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/step_spec.hpp"
#include "lithoscan/processing/runner/pipeline.hpp"
#include "lithoscan/processing/runner/steps.hpp"

namespace lithoscan::processing {

struct StoredRun {
  std::filesystem::path folder;
  std::string run_id;
  std::string kind = "zstack";     // "zstack" or "laser_scan"
  std::string state;               // run.json's state ("done", "running" while written or after a crash, ...)
  std::vector<StepSpec> steps;     // the plan's processing list
  StepContext context;             // for binding the steps (run_dir = folder)
  std::uint32_t stored = 0;        // slices or sectors stored
  double start_um = 0.0, step_um = 1.0;
};

// Reads <folder>/run.json (and counts what the folder holds). Errors name the folder.
// The newest run.json version this build reads (and writes: acquisition/src/run_skeleton.hpp).
inline constexpr int kRunJsonVersion = 1;

Result<StoredRun> open_stored_run(const std::filesystem::path& folder);

// Feeds slices 0 .. count-1 of <folder>/stack.ome.tif (`channels` channels, every one) to the pipeline,
// z of slice k being z_of(k). Stops early, without an error, when the pipeline was stopped or `stop`
// (asked before each slice: a daemon told to stop, a run aborted) says so. A tile scan or time series
// (no stack.ome.tif, a folder tiles/): the slices of tiles/tTTT_tileNNN.ome.tif in acquisition order,
// k counting over the stacks as the engine's slice index does, z of a slice its Plane's PositionZ.
Result<void> feed_stored_slices(ProcessingPipeline& pipeline, const std::filesystem::path& folder, std::size_t channels,
                                std::uint32_t count, const std::function<double(std::uint32_t)>& z_of,
                                const std::function<bool()>& stop = {});
// Feeds the first `count` stored sectors of the folder (scan order) to the pipeline; `stop` as above.
Result<void> feed_stored_sectors(ProcessingPipeline& pipeline, const std::filesystem::path& folder, std::uint32_t count,
                                 const std::function<bool()>& stop = {});
// Every stored slice or sector of the run.
Result<void> feed_stored_run(ProcessingPipeline& pipeline, const StoredRun& run);

}  // namespace lithoscan::processing
