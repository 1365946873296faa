// SPDX-License-Identifier: GPL-3.0-or-later
// The processing steps a plan may name (`processing: [summary, {reconstruct: {method: gp3}}]`), by
// name -> factory. A factory reads the step's parameters (StepSpec, step_params.hpp) and binds one or
// more SliceConsumers to channels of a z-stack run, or one SectorConsumer to a laser-scan run; the
// ProcessingPipeline feeds them. A step refuses the kind of run it cannot process and the parameters it
// does not know. register_processing_steps() (processing/runner/src/all_steps.cpp) lists every step of
// this build: adding a back end is one call there. lithoscand, `lithoscan acquire|scan|process` and
// the offline commands all bind their steps here.
//
// Threads: the registry is filled once at start-up and read-only afterwards.
#pragma once

#include <array>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/core/step_spec.hpp"
#include "lithoscan/processing/consumer.hpp"

namespace lithoscan::processing {

// What a step knows about the run it is bound to.
struct StepContext {
  std::vector<std::string> channels;  // the plan's channels, in stack order
  VoxelSize voxel;                    // um
  std::uint32_t slices_planned = 0;
  std::filesystem::path run_dir;      // the run folder (empty while a plan is only checked)
  std::string kind = "zstack";        // the plan's kind: "zstack" or "laser_scan"
  std::filesystem::path base_dir;     // where a relative file in a step's parameters is (the profile's folder)
  // A tile scan (issue 21): its tiles per time point (0: one stack, not a tile scan), time points and
  // the nominal stage position of each tile (um, acquisition order). A slice's index then counts over
  // the stacks: stack = index / slices_planned, stack = time_point x tiles + tile.
  std::uint32_t tiles = 0;
  std::uint32_t time_points = 1;
  std::vector<std::array<double, 2>> tile_nominal_um{};  // (initialised: a context written without the tile fields stays warning-free)
  // What a step announces while it runs (`preview`: the growing model of reconstruct), from any of its
  // threads; lithoscand publishes it in the run's events. Empty: nobody listens.
  std::function<void(const std::string& kind, const nlohmann::json& body)> notify{};

  [[nodiscard]] bool tile_scan() const noexcept { return tiles > 0; }
};

// One tile's stack of a tile scan, as a step is told of it.
struct TileInfo {
  std::uint32_t stack = 0, tile = 0, time_point = 0;
  std::array<double, 3> nominal_um{0, 0, 0};  // the plan's x, y; z of the stack's first slice
  std::filesystem::path file;                 // relative to the run folder: tiles/tTTT_tileNNN.ome.tif
  std::uint32_t slices = 0;                   // per stack
};
// The stored file of stack `stack` of a tile scan (tiles/t000_tile003.ome.tif).
std::string tile_stack_file(std::uint32_t stack, std::uint32_t tiles);

// A step of tile scans: the runner tells it where each tile's stack begins and ends. consume() (the
// pipeline's call, slice indices over all stacks) is turned into begin_tile, tile_slice for each of the
// stack's slices, end_tile. Steps that are not TileSteps handle one stack, and bind_all refuses them on a
// tile scan unless a step before them makes one volume of the mosaic (a FusedSource: `stitch`).
class TileStep : public SliceConsumer {
 public:
  explicit TileStep(const StepContext& context);
  Result<void> consume(const Frame& slice, std::uint32_t index) final;

 protected:
  virtual Result<void> begin_tile(const TileInfo& tile) = 0;
  virtual Result<void> tile_slice(const TileInfo& tile, const Frame& slice, std::uint32_t z) = 0;
  virtual Result<void> end_tile(const TileInfo& tile) = 0;

 private:
  std::uint32_t slices_ = 1, tiles_ = 1;
  std::vector<std::array<double, 2>> nominal_;
  TileInfo current_;
  bool open_ = false;
};

// A step that makes one volume of a tile scan (the fused mosaic) in its finish(), slice by slice: the
// steps after it that handle one stack are fed that volume (z slab by z slab, as it is written).
class FusedSource {
 public:
  virtual ~FusedSource() = default;
  [[nodiscard]] virtual std::size_t fused_channel() const = 0;
  // `sink` gets every slice of the fused volume (z = 0, 1, ...) before this step's finish() returns.
  virtual void add_fused_sink(std::function<Result<void>(const Frame& slice, std::uint32_t z)> sink) = 0;
};

// A relative path from a step's parameters, resolved against the context's base_dir.
std::filesystem::path resolve_path(const StepContext& context, const std::string& file);
// The index of `wanted` among the run's channels (empty: the first), or an error naming the step.
Result<std::size_t> resolve_channel(std::string_view step, const StepContext& context, const std::string& wanted);
// Fails unless the run is of `kind` ("zstack", "laser_scan"), naming the step.
Result<void> require_kind(std::string_view step, const StepContext& context, std::string_view kind);

// One consumer fed with one channel of every slice (z-stacks), or with every sector (laser scans:
// `sector_consumer`, channel empty).
struct StepBinding {
  std::string step;                   // the step's name (results/<step>/ holds its outputs)
  std::string channel;
  std::size_t channel_index = 0;
  std::unique_ptr<SliceConsumer> consumer;
  std::unique_ptr<SectorConsumer> sector_consumer;
};

using StepFactory = std::function<Result<std::vector<StepBinding>>(const StepContext&, const StepSpec&)>;

class StepRegistry {
 public:
  // `file_params`: the step's parameters that name files (a tunnel's design), which absolute_files()
  // makes absolute.
  void add(std::string name, std::string description, StepFactory factory, std::vector<std::string> file_params = {});
  // A step with one consumer of every sector of a laser scan.
  void add_sector_step(std::string name, std::string description,
                       std::function<Result<std::unique_ptr<SectorConsumer>>(const StepContext&, const StepSpec&)> make,
                       std::vector<std::string> file_params = {});

  [[nodiscard]] std::vector<std::string> names() const;
  [[nodiscard]] std::string description(std::string_view name) const;
  // The step's consumers for a run; refuses an unknown step, the wrong kind of run and a parameter
  // the step does not take (before anything runs: a submitted plan is bound once to check it).
  [[nodiscard]] Result<std::vector<StepBinding>> bind(const StepSpec& step, const StepContext& context) const;
  // Every step of a list, in order. On a tile scan: every step must be a TileStep, or come after a
  // FusedSource (`stitch`) and work on its channel: it is then bound as for one z-stack of unknown depth
  // (no run folder: no stored stack, no truth) and fed the fused mosaic. Anything else, and any step on
  // a time series, is refused (invalid_argument naming the step) before the run starts.
  [[nodiscard]] Result<std::vector<StepBinding>> bind_all(const std::vector<StepSpec>& steps, const StepContext& context) const;
  // Makes the files the steps' parameters name absolute against `base_dir` (each step says which of
  // its parameters are files), so that the plan kept in run.json finds them when the run is processed
  // again from anywhere.
  void absolute_files(std::vector<StepSpec>& steps, const std::filesystem::path& base_dir) const;

 private:
  struct Entry {
    std::string name, description;
    StepFactory factory;
    std::vector<std::string> file_params;
  };
  std::vector<Entry> entries_;
};

// The light steps (no PCL or CGAL): "summary" (per-slice statistics and projections of every channel).
void register_builtin_steps(StepRegistry& registry);

// Every step of this build: the built-in ones and the processing back ends ("reconstruct": the confocal
// pore model; "tunnel": deviation maps of a tunnel scan against its design; "traces": discontinuity
// traces of a scanned rock face). In its own library (lithoscan::processing_steps), so that what links
// the runner alone (the daemon library, the unit tests, the sanitizer build) does not pull in PCL and
// CGAL; lithoscand passes it to RunManager::create(), the CLI calls it.
void register_processing_steps(StepRegistry& registry);

using StepRegistrar = void (*)(StepRegistry&);

}  // namespace lithoscan::processing
