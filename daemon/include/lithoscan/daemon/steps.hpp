// SPDX-License-Identifier: GPL-3.0-or-later
// The processing steps a plan may name (`processing: [summary, reconstruct]`), by name -> factory. A
// factory binds one or more SliceConsumers to channels of a z-stack run, or one SectorConsumer to a
// laser-scan run; the ProcessingPipeline feeds them. A step refuses the kind of run it cannot process.
// register_processing_steps() (daemon/src/processing_steps.cpp) lists every step of this build: adding
// a back end is one call there.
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
  std::string kind = "zstack";        // the plan's kind: "zstack" or "laser_scan"
  std::filesystem::path tunnel_design;  // laser scans: the plan's tunnel.design, resolved
};

// One consumer fed with one channel of every slice (z-stacks), or with every sector (laser scans:
// `sector_consumer`, channel empty).
struct StepBinding {
  std::string step;                   // the step's name (results/<step>/ holds its outputs)
  std::string channel;
  std::size_t channel_index = 0;
  std::unique_ptr<processing::SliceConsumer> consumer;
  std::unique_ptr<processing::SectorConsumer> sector_consumer;
};

using StepFactory = std::function<Result<std::vector<StepBinding>>(const StepContext&)>;

class StepRegistry {
 public:
  void add(std::string name, std::string description, StepFactory factory);
  // A step with one consumer on one channel ("fluorescence"; empty: the plan's first channel).
  void add_slice_step(std::string name, std::string description, std::string channel,
                      std::function<Result<std::unique_ptr<processing::SliceConsumer>>(const StepContext&)> make);
  // A step with one consumer of every sector of a laser scan.
  void add_sector_step(std::string name, std::string description,
                       std::function<Result<std::unique_ptr<processing::SectorConsumer>>(const StepContext&)> make);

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

// The steps of the daemon library itself: "summary" (per-slice statistics and projections of every
// channel).
void register_builtin_steps(StepRegistry& registry);

// Every step of this build: the built-in ones and the processing back ends ("reconstruct": the confocal
// pore model; "tunnel": deviation maps of a tunnel scan against its design; "traces": discontinuity
// traces of a scanned rock face). In its own library (lithoscan::daemon_steps), so that what links lithoscan::daemon alone
// (the unit tests, the sanitizer build) does not pull in PCL and CGAL; lithoscand passes it to
// RunManager::create().
void register_processing_steps(StepRegistry& registry);

using StepRegistrar = void (*)(StepRegistry&);

}  // namespace lithoscan::daemon
