// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <cmath>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/processing/runner/step_options.hpp"

namespace lithoscan::processing {

void TunnelOptions::add_to(CLI::App& app) {
  app_ = &app;
  app.add_option("--design", design, "The design (YAML, docs/processing-tunnel.md)");
  app.add_option("--allowable-error", allowable, "Allowable excavation error in m (overrides the design's allowable_error_m)");
  app.add_option("--filter-factor", filter_factor, "Model filter keeps points within factor x allowable error of the design")->capture_default_str();
  app.add_option("--voxel", voxel, "Improved voxel filter leaf (m)")->capture_default_str();
  app.add_option("--voxel-anchor", anchor, "Voxel grid starts at the cloud's bounding box (bbox, the paper) or at the origin (origin, as pcl::VoxelGrid)")
      ->capture_default_str();
  app.add_option("--alpha", alpha, "Alpha-shape ball radius (m)")->capture_default_str();
  app.add_option("--hole-max", hole_max, "Largest hole the optimisation fills (m)")->capture_default_str();
  app.add_option("--section-step", section_step, "Chainage step of sections.csv (m)")->capture_default_str();
  app.add_option("--map-pixel", map_pixel, "Deviation map pixel along the axis (m; 0 = 5 cm)")->capture_default_str();
  app.add_option("--colour-limits", limits, "Colour ramp limits: minmax (the paper) or robust (percentiles)")->capture_default_str();
  app.add_option("--percentiles", percentiles, "Robust limits LOW,HIGH in percent")->delimiter(',')->capture_default_str();
  app.add_option("--colour-neighbours", neighbours, "Mesh vertex colour: mean of this many nearest points")->capture_default_str();
  app.add_option("--workers", workers, "Threads for the per-point stages (0 = all cores)");
  app.add_flag("--no-model-filter", no_model_filter, "Keep every point (no model filter)");
  app.add_flag("--no-voxel-filter", no_voxel, "Reconstruct from every kept point");
  app.add_flag("--no-mesh", no_mesh, "No reconstruction (no mesh.ply)");
  app.add_flag("--no-optimize", no_optimize, "Plain alpha shape: no hole filling or refinement");
  app.add_flag("--no-mesh-colours", no_mesh_colours, "No vertex colours on the mesh");
  app.add_option("--sections-dxf", sections_dxf, "Also write the cross sections per chainage step as DXF (design, as-built, deviations, labels)");
}

Result<tunnel::TunnelParams> TunnelOptions::params() const {
  tunnel::TunnelParams p;
  if (app_ != nullptr && app_->count("--allowable-error")) p.allowable_error_m = allowable;
  p.filter_factor = filter_factor;
  p.voxel_m = voxel;
  p.alpha_m = alpha;
  p.section_step_m = section_step;
  p.hole_max_m = hole_max;
  p.map_pixel_m = map_pixel;
  p.colour_neighbours = neighbours;
  p.sections_dxf = sections_dxf;
  p.workers = workers;
  if (limits == "robust") p.ramp = tunnel::RampLimits::percentile;
  else if (limits != "minmax") return fail(Errc::invalid_argument, "--colour-limits {}: expected minmax or robust", limits);
  if (percentiles.size() != 2) return fail(Errc::invalid_argument, "--percentiles takes two numbers, LOW,HIGH (got {})", percentiles.size());
  p.ramp_low_pct = percentiles[0];
  p.ramp_high_pct = percentiles[1];
  if (anchor == "origin") p.voxel_anchor = tunnel::VoxelAnchor::origin;
  else if (anchor != "bbox") return fail(Errc::invalid_argument, "--voxel-anchor {}: expected bbox or origin", anchor);
  p.model_filter = !no_model_filter;
  p.voxel_filter = !no_voxel;
  p.mesh = !no_mesh;
  p.optimize = !no_optimize;
  p.colour_mesh = !no_mesh_colours;
  LITHOSCAN_TRY(tunnel::validate(p));
  return p;
}

void ThicknessOptions::add_to(CLI::App& app) {
  auto& p = values;
  app.add_option("--min-thickness", p.min_thickness_m, "Required minimum thickness (m): the map's blue, the sections' area below it")->capture_default_str();
  app.add_option("--max-thickness", p.max_thickness_m, "AFTER points farther than this from BEFORE are not lining (clutter), m")->capture_default_str();
  app.add_option("--outside-tolerance", p.outside_tolerance_m, "AFTER points farther than this outside BEFORE are not lining (m)")
      ->capture_default_str();
  app.add_option("--fit-radius", p.fit_radius_m, "Radius of BEFORE's local plane fit in chainage x developed length (m; grown up to 3x)")
      ->capture_default_str();
  app.add_option("--min-fit-points", p.min_fit_points, "BEFORE points the fit wants before the radius grows")->capture_default_str();
  app.add_option("--allowable-error", allowable, "BEFORE's model filter: --filter-factor x this (default: the design's allowable_error_m)");
  app.add_option("--filter-factor", p.filter_factor, "BEFORE's model filter factor")->capture_default_str();
  app.add_option("--section-step", p.section_step_m, "Chainage step of sections.csv (m)")->capture_default_str();
  app.add_option("--cell", p.cell_m, "Cell of the area figures (m)")->capture_default_str();
  app.add_option("--map-pixel", p.map_pixel_m, "Map pixel along the chainage (m; 0: 5 cm, at most 3000 px)")->capture_default_str();
  app.add_option("--map-pixel-deg", p.map_pixel_deg, "Map pixel around the profile (deg)")->capture_default_str();
  app.add_option("--workers", p.workers, "Threads (0: every core)")->capture_default_str();
}

Result<tunnel::ThicknessParams> ThicknessOptions::params() const {
  tunnel::ThicknessParams p = values;
  if (allowable > 0.0) p.allowable_error_m = allowable;
  LITHOSCAN_TRY(tunnel::validate(p));
  return p;
}

void ThicknessStepOptions::add_to(CLI::App& app) {
  ThicknessOptions::add_to(app);
  app.add_option("--design", design, "The design (YAML, docs/processing-tunnel.md)");
  app.add_option("--before", before, "The earlier scan (the excavated surface): PLY, PCD, LAS, LAZ, E57, XYZ");
}

}  // namespace lithoscan::processing
