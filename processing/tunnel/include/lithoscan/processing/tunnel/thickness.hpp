// SPDX-License-Identifier: GPL-3.0-or-later
// Lining thickness (issue 22): the layer between two stages of a tunnel, measured along the design
// normal. BEFORE (the excavated surface) is located on the design (model_filter of stages.hpp) and
// indexed on a grid of chainage s x developed length u; every AFTER point is located the same way and
// the BEFORE surface is fitted locally on the same normal (a least-squares plane d = a + b ds + c du of
// the BEFORE points within the fit radius in (s, u), the radius grown up to three times until enough
// points are found; refitted once without the points farther than 2.5 x its residual RMS, at least
// 1 cm). thickness = d_BEFORE(s, u) - d_AFTER: positive where AFTER lies inside BEFORE.
//
// ThicknessConsumer is a SectorConsumer of the AFTER scan (BEFORE given whole at construction), so a
// file and a live scan feed it alike. finish() writes
//   thickness.ply        every AFTER point with a thickness: float `thickness` (m), chainage_m, angle_deg, ramp colours
//   thickness.las        the same as LAS 1.4 with the scalars as extra bytes (write_las), when asked
//   thickness.e57        the points with their ramp colours (E57 has no free scalar field), when asked
//   thickness-map.png    chainage x angle, blue below the minimum thickness, yellow to red above, scale bar
//   sections.csv         per chainage step: points, min / mean / max thickness, covered area, area below the minimum
//   report.json          parameters, counts, statistics, georeference, CRS, timings (and truth metrics)
// Threads: consume() and finish() from one thread, in order; the per-point loops use `workers` threads.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/consumer.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"

namespace lithoscan::processing::tunnel {

struct ThicknessParams {
  double min_thickness_m = 0.0;        // required minimum (0: none); the map and the areas are relative to it
  double max_thickness_m = 1.0;        // AFTER points beyond (clutter in front of the lining) are not lining
  double outside_tolerance_m = 0.05;   // nor are those farther than this outside BEFORE (the walls of an opening)
  double fit_radius_m = 0.1;           // BEFORE's local plane fit, in (s, u); grown up to 3x for sparse scans
  int min_fit_points = 8;
  std::optional<double> allowable_error_m;  // BEFORE's model filter: filter_factor x this (the design's by default)
  double filter_factor = 1.5;
  double section_step_m = 1.0;
  double cell_m = 0.1;                 // cells of the area figures
  double map_pixel_m = 0.0, map_pixel_deg = 0.25;
  double min_overlap_fraction = 0.02;  // of the AFTER points on the design that must have BEFORE support
  bool write_las = false, write_e57 = false;
  std::string crs_wkt;                 // carried into LAS, E57 (and the PLY comments and report)
  std::string crs_spec;                // as given (EPSG:n or WKT), for the report
  nlohmann::json georef;               // the control transform(s) applied to the inputs, for the report
  nlohmann::json input;                // what the caller knows about the inputs
  std::filesystem::path truth_file;    // truth.ply of a simulated AFTER scan (per-point `thickness`): accuracy
  unsigned workers = 0;
  [[nodiscard]] double before_threshold(const TunnelDesign& d) const { return filter_factor * allowable_error_m.value_or(d.allowable_error_m); }
};

// Checks the parameters; errors name the option.
Result<void> validate(const ThicknessParams& params);

class ThicknessConsumer final : public SectorConsumer {
 public:
  // Locates and indexes BEFORE; fails (invalid_argument) when too few BEFORE points lie on the design.
  static Result<std::unique_ptr<ThicknessConsumer>> create(TunnelDesign design, ThicknessParams params, std::span<const Eigen::Vector3d> before);
  ~ThicknessConsumer() override;

  Result<void> consume(const PointSector& after) override;
  // Fails when AFTER and BEFORE do not overlap (params.min_overlap_fraction).
  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override;

  // Thickness at chainage s, developed length u of an AFTER point at deviation d (NaN without BEFORE
  // support): the measurement itself, for tests.
  [[nodiscard]] float thickness_at(float s, float u, float deviation) const noexcept;

 private:
  ThicknessConsumer();
  struct State;
  std::unique_ptr<State> state_;
};

}  // namespace lithoscan::processing::tunnel
