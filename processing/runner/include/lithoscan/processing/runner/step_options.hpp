// SPDX-License-Identifier: GPL-3.0-or-later
// The parameters of each processing step, defined once: add_to() registers them as CLI11 options (the
// flags of `lithoscan reconstruct|tunnel|traces`, and through parse_step_params() the keys of a plan's
// `processing:` entry and of the API's), params() turns what was given into the back end's parameter
// struct and refuses what is out of range. A plan's key is the flag without its dashes
// (`z_mean_max: 5` is `--z-mean-max 5`); docs/configuration.md lists them.
//
// Threads: an options object is filled and read by one thread.
#pragma once

#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/stitch.hpp"
#include "lithoscan/processing/traces/traces.hpp"
#include "lithoscan/processing/tunnel/thickness.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace CLI {
class App;
}

namespace lithoscan::processing {

// `reconstruct`: the confocal pore model (paper 000).
struct ReconstructOptions {
  std::string channel, method = "mc";
  bool paper = false;
  // preprocessing
  bool equalize = false, clahe = false;
  double clahe_clip = 2.0;
  int clahe_tiles = 8, mean = 1, z_mean = 3, z_mean_max = 7;
  double z_noise = 0.08;
  // segmentation
  std::string segment = "adaptive", pores = "bright", smoothing = "gaussian";
  double threshold = 0.0, level = 0.5, min_separation = 4.0, min_coherence = 0.4, carry = 0.5, max_noise = 0.065;
  int tiles = 16, matrix_window = 0;
  bool boost = false;
  double boost_radius = 2.0, boost_radius_z = 2.0, boost_min_peak = 0.3;
  // surface
  double gp3_radius = 0.0, gp3_mu = 2.5, gp3_surface_angle = 45.0;
  int gp3_neighbours = 100;
  int min_component_faces = 24;
  // holes, subdivision, optimisation
  bool no_holefill = false, no_subdivide = false, no_optimize = false, no_texture = false, no_preview = false;
  int hole_max_edges = 120, subdivide_iterations = 1, opt_iterations = 8, remesh_iterations = 3;
  double hole_max_diameter = 10.0, opt_tolerance = 1e-3, alpha = 0.2, beta = 0.5, gamma = 1.0, delta = 4.0, remesh_edge = 0.0;
  double bad_angle = 25.0, texture_offset = 1.0;
  // The growing model (live_preview.hpp): a preview.bin every N slices (0: none), at least S seconds apart.
  int preview_every = 16;
  double preview_every_s = 2.0;
  int preview_max_triangles = 150000;
  // decimation (issue 23)
  double tolerance = 0.1;
  bool full_resolution = false;
  std::string hole_weights = "cgal", subdivide_scope = "patches", optimizer = "energy", opt_scope = "bad-ring";
  // metrics against a truth
  double tau = 1.0;
  bool error_clouds = false;

  void add_to(CLI::App& app);
  // The parameters from the defaults, the --paper preset and what was given (after parsing `app`).
  [[nodiscard]] Result<confocal::ReconstructParams> params() const;

  // Once params() has been taken and before the CLI::App goes: the options no longer point at it (a
  // later params() sees no option as given, only the values).
  void forget_parser() noexcept { app_ = nullptr; }

 private:
  [[nodiscard]] bool given(const char* flag) const;
  CLI::App* app_ = nullptr;
};

// `tunnel`: over/under-excavation against a tunnel design (paper 001).
struct TunnelOptions {
  std::string design;  // the design file (a plan's relative path: relative to the instrument profile's folder)
  std::string sections_dxf;  // also the cross sections as DXF (a plan: a file name in results/tunnel/)
  double allowable = 0, filter_factor = 1.5, voxel = 0.1, alpha = 0.2, section_step = 1.0, hole_max = 3.0, map_pixel = 0.0;
  std::string limits = "minmax";
  std::vector<double> percentiles{1.0, 99.0};
  std::string anchor = "bbox";
  int neighbours = 3;
  unsigned workers = 0;
  bool no_model_filter = false, no_voxel = false, no_mesh = false, no_optimize = false, no_mesh_colours = false;

  void add_to(CLI::App& app);
  [[nodiscard]] Result<tunnel::TunnelParams> params() const;

  // Once params() has been taken and before the CLI::App goes: the options no longer point at it (a
  // later params() sees no option as given, only the values).
  void forget_parser() noexcept { app_ = nullptr; }

 private:
  CLI::App* app_ = nullptr;
};

// `thickness`: the lining thickness of a laser scan (AFTER) against an earlier scan of the same tunnel
// (BEFORE) along the design normal (docs/processing-thickness.md). The parameters `lithoscan
// thickness` and the step share; the step adds the two files.
struct ThicknessOptions {
  tunnel::ThicknessParams values;
  double allowable = 0.0;
  void add_to(CLI::App& app);
  [[nodiscard]] Result<tunnel::ThicknessParams> params() const;
  void forget_parser() noexcept {}
};
struct ThicknessStepOptions : ThicknessOptions {
  std::string design, before;  // files (a plan's relative path: relative to the instrument profile's folder)
  void add_to(CLI::App& app);
};

// `traces`: discontinuity traces of a rock face (paper 002).
struct TracesOptions {
  std::string control, unwrap = "auto";
  int image_size = 4096;
  double sigma_s = 5.0, sigma_r = 0.05;
  int iterations = 10;
  double canny_low = 50.0, canny_high = 0.0, normal_low = 50.0, normal_high = 0.0;
  std::vector<double> scales{1.0, 0.5, 0.25};
  double min_length = 0.2, overlap = 0.5, max_edge = 0.0;
  int fusion_radius = 2, border = 6;
  bool geometry_only = false, smooth_normals = false;

  void add_to(CLI::App& app);
  // The parameters (the control points read from `control` when it is given).
  [[nodiscard]] Result<traces::TraceParams> params() const;

  // Once params() has been taken and before the CLI::App goes: the options no longer point at it (a
  // later params() sees no option as given, only the values).
  void forget_parser() noexcept { app_ = nullptr; }

 private:
  CLI::App* app_ = nullptr;
};

// `sets`: discontinuity sets of a rock face (issue 24).
struct SetsOptions {
  int sets = 0, normal_rings = -1, min_triangles = 8, spacing_bins = 10;
  double facet_angle = 12.0, flatness = 0.02, min_facet_area = 0.1, max_edge = 0.0, spacing_join = 0.0;
  double normal_scale = 0.05, bandwidth = 8.0, merge = 12.0, min_share = 0.05, set_angle = 25.0, trace_angle = 20.0, censor = 0.0;

  void add_to(CLI::App& app);
  [[nodiscard]] Result<sets::SetsParams> params() const;
  void forget_parser() noexcept {}
};

// `stitch`: the tiles of a tile scan (issue 21); the parameters `lithoscan stitch` and the step share.
struct StitchStepOptions {
  std::string channel;  // a name or an index (default: the first channel)
  double max_shift_um = 50, min_correlation = 0.3, max_residual = 2.0, blend = 64;
  void add_to(CLI::App& app);
  // The stitcher's options for tiles of this voxel size.
  [[nodiscard]] stitch::StitchOptions params(const VoxelSize& voxel) const;
};

class StepRegistry;
// Adds the `stitch` step (processing/runner/src/stitch_step.cpp).
void register_stitch_step(StepRegistry& registry);

}  // namespace lithoscan::processing
