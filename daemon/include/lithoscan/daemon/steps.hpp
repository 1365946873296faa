// SPDX-License-Identifier: GPL-3.0-or-later
// The processing steps a plan may name (`processing: [summary, reconstruct]`), by name -> factory. A
// factory binds one or more SliceConsumers to channels of the run; the ProcessingPipeline feeds them.
// register_builtin_steps() lists every step of this build: adding a back end is one line there.
//
// Threads: the registry is filled once at start-up and read-only afterwards.
#pragma once

#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/processing/consumer.hpp"

namespace lithoscan::daemon {

// What a step knows about the run it is bound to.
struct StepContext {
  std::vector<std::string> channels;  // the plan's channels, in stack order
  VoxelSize voxel;                    // um
  std::uint32_t slices_planned = 0;
  std::filesystem::path run_dir;      // the run folder (empty while a plan is only checked)
};

// One consumer fed with one channel of every slice.
struct StepBinding {
  std::string step;                   // the step's name (results/<step>/ holds its outputs)
  std::string channel;
  std::size_t channel_index = 0;
  std::unique_ptr<processing::SliceConsumer> consumer;
};

using StepFactory = std::function<Result<std::vector<StepBinding>>(const StepContext&)>;

class StepRegistry {
 public:
  void add(std::string name, std::string description, StepFactory factory);
  // A step with one consumer on one channel ("fluorescence"; empty: the plan's first channel).
  void add_slice_step(std::string name, std::string description, std::string channel,
                      std::function<Result<std::unique_ptr<processing::SliceConsumer>>(const StepContext&)> make);

  [[nodiscard]] std::vector<std::string> names() const;
  [[nodiscard]] std::string description(std::string_view name) const;
  [[nodiscard]] Result<std::vector<StepBinding>> bind(std::string_view name, const StepContext& context) const;

 private:
  struct Entry {
    std::string name, description;
    StepFactory factory;
  };
  std::vector<Entry> entries_;
};

// Every step of this build: "summary" (per-slice statistics and projections of every channel), and the
// reconstruction back ends as they land.
void register_builtin_steps(StepRegistry& registry);

}  // namespace lithoscan::daemon
