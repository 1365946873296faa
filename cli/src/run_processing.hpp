// SPDX-License-Identifier: GPL-3.0-or-later
// The processing of `lithoscan acquire|scan|process`: the plan's steps from the processing runner's
// registry (the same steps, parameters and pipeline as lithoscand), fed live from the engine's `event`
// documents (and, on --resume, the stored slices or sectors again first), or from a stored run folder.
// Outputs go to RUN/results/<step>/ as in lithoscand.
//
// Threads: feed_*() from the engine's writer thread (they block on the pipeline's back-pressure);
// conclude() from the command's thread after the engine's run() returned.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/config.hpp"
#include "lithoscan/processing/runner/pipeline.hpp"
#include "lithoscan/processing/runner/steps.hpp"

namespace lithoscan::cli {

// The registry of every step this build has (built once).
const processing::StepRegistry& step_registry();

class RunProcessing {
 public:
  // Binds the steps (an unknown step, parameter or the wrong kind of run is bad input, before the run).
  static Result<std::unique_ptr<RunProcessing>> bind(const std::vector<StepSpec>& steps, const processing::StepContext& context,
                                                     bool verbose);
  [[nodiscard]] bool empty() const { return pipeline_->empty(); }
  processing::ProcessingPipeline& pipeline() { return *pipeline_; }

  // One stored unit, live. The first failure is kept; the engine should then be aborted.
  Result<void> feed_slice(std::uint32_t index, std::shared_ptr<const FrameSet> frames);
  Result<void> feed_sector(std::uint32_t index, std::shared_ptr<const PointSector> sector);
  // A resumed run: the first `count` stored units again, from the folder.
  Result<void> refeed(std::uint32_t count, double start_um, double step_um);

  // After the run: a complete run finishes every step (outputs written); any other cancels them.
  // Returns the steps' results as run.json's `processing` lists them, or the first failure.
  Result<nlohmann::json> conclude(bool complete);

 private:
  RunProcessing() = default;
  std::unique_ptr<processing::ProcessingPipeline> pipeline_;
  processing::StepContext context_;
  std::optional<Error> error_;
};

// Prints the steps' results ("  reconstruct (fluorescence): results/reconstruct/mesh.ply ...").
void print_results(const nlohmann::json& results, const std::filesystem::path& folder);

// After a run: prints "Processing:" and each step's outputs (when `print`), or the processing failure on
// stderr. The exit code processing asks for: kExitFailure when it failed and the run itself did not.
int report_processing(const Result<nlohmann::json>& results, const std::filesystem::path& folder, bool print, bool run_failed);

// --resume: the plan a run folder keeps in its run.json (`plan`), or "nothing to resume"; its run id.
Result<ConfigNode> resumed_plan(const std::filesystem::path& folder);
std::string resumed_run_id(const std::filesystem::path& folder);

}  // namespace lithoscan::cli
