// SPDX-License-Identifier: GPL-3.0-or-later
// processing/tunnel: a tunnel laser scan against its design -> over/under-excavation map and coloured
// mesh (paper 001). TunnelConsumer is the SectorConsumer that `lithoscan tunnel` feeds from a file and
// `lithoscan scan --tunnel` (or the daemon) feeds live: consume() runs the per-point stages (model
// filter, deviation) and fills the deviation map and sections as sectors arrive; finish() runs the
// whole-cloud stages (colour limits, improved voxel filter, alpha-shape reconstruction, optimisation,
// kd-tree vertex colours) and writes the outputs:
//
//   deviation.ply      points kept by the model filter, original coordinates, `deviation` + ramp colours
//   mesh.ply           the reconstructed, optimised, vertex-coloured mesh (per-vertex `deviation`)
//   sections.csv       one row per chainage step
//   deviation-map.png  chainage x angle, in the ramp, with a scale bar
//   report.json        parameters, counts per stage, timings, statistics (and truth metrics)
//
// Threads: consume() and finish() from one thread, in order (processing/consumer.hpp); preview_png()
// from that thread too. The per-point loops use up to `workers` threads internally.
#pragma once

#include <chrono>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/consumer.hpp"
#include "lithoscan/processing/tunnel/sections.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"
#include "lithoscan/processing/tunnel/surface.hpp"

namespace lithoscan::processing::tunnel {

struct TunnelParams {
  std::optional<double> allowable_error_m;  // overrides the design's
  double filter_factor = 1.5;               // model-filter threshold = factor x allowable error (the paper)
  double voxel_m = 0.1;                     // improved voxel filter leaf
  VoxelAnchor voxel_anchor = VoxelAnchor::bounding_box;
  double alpha_m = 0.2;                     // alpha-shape ball radius
  double hole_max_m = 3.0;                  // optimisation: largest hole filled
  double section_step_m = 1.0;
  double map_pixel_m = 0.0;                 // 0: 5 cm (longer tunnels: up to 3000 px wide)
  double map_pixel_deg = 0.25;
  RampLimits ramp = RampLimits::min_max;
  double ramp_low_pct = 1.0, ramp_high_pct = 99.0;
  int colour_neighbours = 3;                // mesh vertex colour = mean of this many nearest rendered points
  // Stages (the deviation itself always runs).
  bool model_filter = true, voxel_filter = true, mesh = true, optimize = true, colour_mesh = true;
  // Below this fraction of points on the design the cloud is taken not to lie along the design's axis.
  double min_on_design_fraction = 0.02;
  std::filesystem::path truth_file;         // truth.ply of a simulated scan: adds accuracy metrics
  bool truth_if_present = false;            // skip the metrics when truth_file does not exist (a real scanner)
  nlohmann::json input;                     // what the caller knows about the input (file, format, NaNs): report.json
  // Also the cross sections as DXF (sections_dxf.hpp), after the other outputs; relative: in the output folder.
  std::filesystem::path sections_dxf;
  unsigned workers = 0;                     // 0: every core (at most 8)
  [[nodiscard]] double threshold(const TunnelDesign& d) const {
    return filter_factor * allowable_error_m.value_or(d.allowable_error_m);
  }
};

// Checks the parameters; errors name the option ("--voxel must be positive ...").
Result<void> validate(const TunnelParams& params);

// Fails (Errc::invalid_argument) when too few of `points` lie on the design (params.min_on_design_fraction):
// the cloud does not lie along the design's axis. Looks at up to `max_samples` evenly spread points, so
// callers can refuse a wrong design or coordinate frame before processing anything.
Result<void> check_on_design(const TunnelDesign& design, const TunnelParams& params, std::span<const Eigen::Vector3d> points,
                             std::size_t max_samples = 20000);

class TunnelConsumer final : public SectorConsumer {
 public:
  TunnelConsumer(TunnelDesign design, TunnelParams params);
  ~TunnelConsumer() override;

  Result<void> consume(const PointSector& sector) override;
  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override;

  // The deviation map so far (live view), coloured with limits of +-threshold.
  [[nodiscard]] Result<std::string> preview_png() const;
  [[nodiscard]] std::uint64_t points_consumed() const noexcept;
  [[nodiscard]] std::uint64_t points_kept() const noexcept;

 private:
  struct State;
  std::unique_ptr<State> state_;
};

// A TunnelConsumer that keeps `live_png` (deviation-map-live.png) current while sectors arrive: after
// the first sector, then at most every `interval`, and once more before finish(). `lithoscan scan
// --tunnel` and lithoscand's `tunnel` step both feed one. Threads: as TunnelConsumer.
class LiveTunnelConsumer final : public SectorConsumer {
 public:
  LiveTunnelConsumer(TunnelDesign design, TunnelParams params, std::filesystem::path live_png,
                     std::chrono::milliseconds interval = std::chrono::milliseconds(500));
  Result<void> consume(const PointSector& sector) override;
  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override;
  [[nodiscard]] std::uint64_t sectors() const noexcept { return sectors_; }

 private:
  void write_live();
  TunnelConsumer consumer_;
  std::filesystem::path live_png_;
  std::chrono::milliseconds interval_;
  std::chrono::steady_clock::time_point last_{};
  std::uint64_t sectors_ = 0;
};

// Accuracy against a simulated scan's truth.ply (same points, same order as the consumed cloud):
// clutter recall, wall retention and deviation error of the kept wall points.
struct TruthInput {
  std::vector<float> label, true_deviation;
  std::vector<float> thickness;  // a lined scan's true lining thickness (empty when the file has none)
  std::vector<std::string> label_names;
  double range_noise_m = 0.0;  // from the truth file, 0 when unknown
};
Result<TruthInput> read_truth(const std::filesystem::path& file);
nlohmann::json truth_metrics(const TruthInput& truth, const std::vector<std::uint8_t>& kept,
                             const std::vector<std::uint64_t>& kept_index, const std::vector<float>& kept_deviation);

}  // namespace lithoscan::processing::tunnel
