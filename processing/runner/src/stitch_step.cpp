// SPDX-License-Identifier: GPL-3.0-or-later
// The `stitch` step (issue 21): the tiles of a tile scan registered as they arrive (each completed
// tile goes to Stitcher::add_tile on a worker while the next one is acquired), then the global fit and
// the fused mosaic into results/stitch/: positions.csv, report.json, fused.ome.tif, fused.ome.zarr. The
// steps after it in the plan that work on one stack are fed the fused mosaic (steps.hpp, FusedSource).
#include <chrono>
#include <future>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/runner/step_params.hpp"
#include "lithoscan/processing/runner/steps.hpp"
#include "lithoscan/processing/stitch_outputs.hpp"

namespace lithoscan::processing {

void StitchStepOptions::add_to(CLI::App& app) {
  app.add_option("--channel", channel, "Channel to register and fuse, by name or index (default: the first)");
  app.add_option("--max-shift", max_shift_um, "Largest correction searched between two tiles, um (default 50)")->check(CLI::PositiveNumber);
  app.add_option("--min-correlation", min_correlation, "Drop links whose normalised cross-correlation is below this (default 0.3)")
      ->check(CLI::Range(-1.0, 1.0));
  app.add_option("--max-residual", max_residual, "Drop links whose residual after the global fit exceeds this, voxels (default 2)")
      ->check(CLI::PositiveNumber);
  app.add_option("--blend", blend, "Width of the linear blending ramp at tile borders, pixels (default 64)")->check(CLI::NonNegativeNumber);
}

stitch::StitchOptions StitchStepOptions::params(const VoxelSize& voxel) const {
  stitch::StitchOptions so;
  so.correlation.max_shift = {max_shift_um / voxel.x_um, max_shift_um / voxel.y_um, max_shift_um / voxel.z_um};
  so.min_correlation = min_correlation;
  so.max_residual = max_residual;
  so.blend = blend;
  return so;
}

namespace {

using StitchClock = std::chrono::steady_clock;

class StitchStep final : public TileStep, public FusedSource {
 public:
  StitchStep(const StepContext& c, std::size_t channel, const stitch::StitchOptions& options)
      : TileStep(c), voxel_(c.voxel), channel_(channel), channel_name_(c.channels.at(channel)), stitcher_(options) {}

  ~StitchStep() override {
    if (pending_.valid()) pending_.wait();
  }

  [[nodiscard]] std::size_t fused_channel() const override { return channel_; }
  void add_fused_sink(std::function<Result<void>(const Frame&, std::uint32_t)> sink) override { sinks_.push_back(std::move(sink)); }

  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override {
    const auto t0 = StitchClock::now();
    LITHOSCAN_TRY(wait_pending());
    const double wait_s = seconds_since(t0);
    if (stitcher_.size() == 0) return fail(Errc::not_found, "processing 'stitch': no complete tile was stored");
    if (progress) progress({"fuse", 0.0, fmt::format("{} tiles", stitcher_.size())});
    stitch::FusedFiles files(out_dir, voxel_, channel_name_, [this](const Frame& f, std::size_t z) -> Result<void> {
      for (auto& s : sinks_) LITHOSCAN_TRY(s(f, static_cast<std::uint32_t>(z)));
      return {};
    });
    const auto t_fuse = StitchClock::now();
    auto result = stitcher_.finish(files.sink());
    if (!result) return fail(result.error());
    LITHOSCAN_TRY(files.close());
    const double fuse_s = seconds_since(t_fuse);
    LITHOSCAN_TRY(stitch::write_positions_csv(out_dir / "positions.csv", records_, *result, voxel_));
    auto report = stitch::stitch_report(stitcher_, records_, *result, voxel_);
    report["channel"] = channel_name_;
    report["seconds"] = {{"register", register_s_},
                         {"wait_for_last_tile", wait_s},
                         {"fit", result->fit_seconds},
                         {"fuse_and_write", fuse_s},
                         {"zarr", files.zarr_seconds()},
                         {"after_last_tile", seconds_since(t0)}};
    LITHOSCAN_TRY(write_file_atomic(out_dir / "report.json", report.dump(2) + "\n"));
    if (progress) progress({"fuse", 1.0, fmt::format("{} x {} x {}", result->size[0], result->size[1], result->size[2])});
    Outputs out;
    out.files = {out_dir / "positions.csv", out_dir / "report.json"};
    for (auto& f : files.files()) out.files.push_back(f);
    out.report = std::move(report);
    return out;
  }

 protected:
  Result<void> begin_tile(const TileInfo&) override {
    stack_ = ImageStack(voxel_, channel_name_);
    return {};
  }
  Result<void> tile_slice(const TileInfo& tile, const Frame& slice, std::uint32_t z) override {
    if (auto r = stack_.append(slice); !r) return fail(r.error().with_context(fmt::format("{}, slice {}", tile.file.generic_string(), z)));
    return {};
  }
  // The tile goes to a worker and the next tile's slices keep coming: each worker registers its tile
  // after the one before it (the tiles' order is kept), so the acquisition never waits for it.
  Result<void> end_tile(const TileInfo& tile) override {
    if (pending_.valid() && pending_.wait_for(std::chrono::seconds(0)) == std::future_status::ready) LITHOSCAN_TRY(pending_.get());
    const std::string name = tile.file.generic_string();
    records_.push_back({name, {tile.nominal_um[0], tile.nominal_um[1], tile.nominal_um[2]}});
    const stitch::Vec3 nominal{tile.nominal_um[0] / voxel_.x_um, tile.nominal_um[1] / voxel_.y_um, tile.nominal_um[2] / voxel_.z_um};
    std::shared_future<Result<void>> before = pending_;
    pending_ = std::async(std::launch::async, [this, before, name, nominal, stack = std::move(stack_)]() mutable -> Result<void> {
                 if (before.valid()) LITHOSCAN_TRY(before.get());
                 const auto t0 = StitchClock::now();
                 auto added = stitcher_.add_tile(name, std::move(stack), nominal);
                 register_s_ += seconds_since(t0);
                 if (!added) return fail(added.error());
                 return {};
               }).share();
    stack_ = ImageStack{};
    return {};
  }

 private:
  Result<void> wait_pending() {
    if (!pending_.valid()) return {};
    return pending_.get();
  }

  VoxelSize voxel_;
  std::size_t channel_;
  std::string channel_name_;
  stitch::Stitcher stitcher_;
  ImageStack stack_;
  std::shared_future<Result<void>> pending_;  // the last tile's worker (it waits for the one before)
  double register_s_ = 0;  // (written by the worker, read after wait_pending)
  std::vector<stitch::TileRecord> records_;
  std::vector<std::function<Result<void>(const Frame&, std::uint32_t)>> sinks_;
};

}  // namespace

void register_stitch_step(StepRegistry& registry) {
  registry.add(
      "stitch",
      "tile scans: the tiles registered as they arrive (3D phase correlation), the global fit, the fused mosaic: positions.csv, "
      "report.json, fused.ome.tif, fused.ome.zarr; the one-stack steps after it work on the fused mosaic",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::vector<StepBinding>> {
        const std::string where = spec.location.empty() ? std::string() : spec.location + ": ";
        if (!c.tile_scan()) {
          return fail(Errc::invalid_argument, "{}processing 'stitch' works on tile scans (a plan with tiles:), not on one z-stack", where);
        }
        StitchStepOptions o;
        CLI::App holder("stitch");
        o.add_to(holder);
        LITHOSCAN_TRY(parse_step_params(holder, spec));
        auto channel = resolve_channel("stitch", c, o.channel);
        if (!channel) {
          // An index, as lithoscan stitch --channel takes.
          char* end = nullptr;
          const long k = std::strtol(o.channel.c_str(), &end, 10);
          if (end == o.channel.c_str() || *end != '\0' || k < 0 || static_cast<std::size_t>(k) >= c.channels.size()) return fail(channel.error());
          channel = static_cast<std::size_t>(k);
        }
        std::vector<StepBinding> out;
        out.push_back({"stitch", c.channels[*channel], *channel, std::make_unique<StitchStep>(c, *channel, o.params(c.voxel)), nullptr});
        return out;
      });
}

}  // namespace lithoscan::processing
