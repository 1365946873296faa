// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <cmath>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/processing/runner/step_options.hpp"

namespace lithoscan::processing {
namespace {

Error bad(std::string message) { return Error{Errc::invalid_argument, std::move(message)}; }

}  // namespace

bool ReconstructOptions::given(const char* flag) const { return app_ != nullptr && app_->count(flag) > 0; }

void ReconstructOptions::add_to(CLI::App& app) {
  app_ = &app;
  app.add_option("--channel", channel, "Channel name or index (default: fluorescence if present, else 0)");
  app.add_option("--method", method, "Surface: mc (marching cubes, streaming; default) or gp3 (greedy projection)")->capture_default_str();
  app.add_flag("--error-clouds", error_clouds, "With --truth: also errors.ply, where the model is off and what it misses");
  app.add_option("--tau", tau, "Tolerance of MC, precision and recall (um)")->capture_default_str();
  app.add_flag("--paper", paper, "The paper's chain: equalization, CLAHE, 3 x 3 mean filter, gp3, weighted hole filling");
  auto* pre = "Preprocessing";
  app.add_flag("--equalize,!--no-equalize", equalize, "Histogram equalization (eq. 1) per slice")->group(pre);
  app.add_flag("--clahe,!--no-clahe", clahe, "Adaptive histogram equalization (CLAHE) per slice")->group(pre);
  app.add_option("--clahe-clip", clahe_clip, "CLAHE clip limit")->capture_default_str()->group(pre);
  app.add_option("--clahe-tiles", clahe_tiles, "CLAHE tiles per side")->capture_default_str()->group(pre);
  app.add_option("--mean", mean, "Mean filter size (odd; 1 = off)")->capture_default_str()->group(pre);
  app.add_option("--z-mean", z_mean, "Mean across this many slices (odd; 1 = off)")->capture_default_str()->group(pre);
  app.add_option("--z-mean-max", z_mean_max, "Adaptive: widen the z mean up to this many slices where the noise is above --z-noise (<= --z-mean: fixed)")->capture_default_str()->group(pre);
  app.add_option("--z-noise", z_noise, "Adaptive: occupancy noise above which the z mean widens")->capture_default_str()->group(pre);
  auto* sg = "Segmentation";
  app.add_option("--segment", segment, "adaptive, threshold or global-otsu")->capture_default_str()->group(sg);
  app.add_option("--threshold", threshold, "Given threshold on the preprocessed intensity (implies --segment threshold)")->group(sg);
  app.add_option("--pores", pores, "bright (resin in fluorescence) or dark (micro-CT)")->capture_default_str()->group(sg);
  app.add_option("--level", level, "Adaptive: occupancy of the surface, 0..1")->capture_default_str()->group(sg);
  app.add_option("--tiles", tiles, "Adaptive: tiles per side for the pore-level fit")->capture_default_str()->group(sg);
  app.add_option("--matrix-window", matrix_window, "Adaptive: matrix window in px (0 = width/16)")->capture_default_str()->group(sg);
  app.add_option("--min-separation", min_separation, "Adaptive: pore contrast in matrix sigmas below which a slice has no pores")->capture_default_str()->group(sg);
  app.add_option("--min-coherence", min_coherence, "Adaptive: share of bright pixels with a bright neighbour below which a slice is noise")->capture_default_str()->group(sg);
  app.add_option("--carry", carry, "Adaptive: weight of the previous slice's pore level")->capture_default_str()->group(sg);
  app.add_option("--max-noise", max_noise, "Adaptive: occupancy noise above which a slice is smoothed (0 = never)")->capture_default_str()->group(sg);
  app.add_option("--smoothing", smoothing, "Adaptive: gaussian (exactly down to --max-noise) or box (the smallest odd box under it)")->capture_default_str()->group(sg);
  app.add_flag("--boost,!--no-boost", boost, "Adaptive: thin-structure boost (fractures keep a surface at half their peak)")->group(sg);
  app.add_option("--boost-radius", boost_radius, "Adaptive: in-plane radius of the local peak (um)")->capture_default_str()->group(sg);
  app.add_option("--boost-radius-z", boost_radius_z, "Adaptive: z radius of the local peak (um)")->capture_default_str()->group(sg);
  app.add_option("--boost-min-peak", boost_min_peak, "Adaptive: weakest local peak (occupancy) that is boosted")->capture_default_str()->group(sg);
  auto* sf = "Surface";
  app.add_option("--gp3-radius", gp3_radius, "GP3 search radius in um (0 = 3 voxels)")->capture_default_str()->group(sf);
  app.add_option("--gp3-mu", gp3_mu, "GP3 nearest-neighbour multiplier")->capture_default_str()->group(sf);
  app.add_option("--gp3-neighbours", gp3_neighbours, "GP3 maximum nearest neighbours")->capture_default_str()->group(sf);
  app.add_option("--gp3-surface-angle", gp3_surface_angle, "GP3 maximum surface angle (deg)")->capture_default_str()->group(sf);
  app.add_option("--min-component-faces", min_component_faces, "Drop surface pieces of fewer faces (noise)")->capture_default_str()->group(sf);
  auto* mp = "Mesh post-processing";
  app.add_flag("--no-holefill", no_holefill, "Skip hole filling")->group(mp);
  app.add_option("--hole-max-edges", hole_max_edges, "Holes with more boundary edges are left open")->capture_default_str()->group(mp);
  app.add_option("--hole-max-diameter", hole_max_diameter, "Holes wider than this many lateral voxels are left open (0 = no bound)")->capture_default_str()->group(mp);
  app.add_option("--hole-weights", hole_weights, "cgal (fairing) or paper (eqs. 2-6)")->capture_default_str()->group(mp);
  app.add_flag("--no-subdivide", no_subdivide, "Skip Loop subdivision")->group(mp);
  app.add_option("--subdivide-iterations", subdivide_iterations, "Loop subdivision steps")->capture_default_str()->group(mp);
  app.add_option("--subdivide-scope", subdivide_scope, "patches (the filled holes) or whole")->capture_default_str()->group(mp);
  app.add_flag("--no-optimize", no_optimize, "Skip the mesh optimisation")->group(mp);
  app.add_option("--optimizer", optimizer, "energy (eq. 8) or remesh (CGAL isotropic remeshing)")->capture_default_str()->group(mp);
  app.add_option("--opt-alpha", alpha, "eq. 8 area weight")->capture_default_str()->group(mp);
  app.add_option("--opt-beta", beta, "eq. 8 edge-length weight")->capture_default_str()->group(mp);
  app.add_option("--opt-gamma", gamma, "eq. 8 angle weight")->capture_default_str()->group(mp);
  app.add_option("--opt-delta", delta, "eq. 8 shape weight")->capture_default_str()->group(mp);
  app.add_option("--opt-iterations", opt_iterations, "eq. 8 iteration limit")->capture_default_str()->group(mp);
  app.add_option("--opt-tolerance", opt_tolerance, "eq. 8 convergence threshold (relative energy decrease)")->capture_default_str()->group(mp);
  app.add_option("--opt-scope", opt_scope, "bad (vertices of triangles under --bad-angle), bad-ring (and of the triangles around them) or all")->capture_default_str()->group(mp);
  app.add_option("--bad-angle", bad_angle, "Smallest angle (deg) below which a triangle is optimised")->capture_default_str()->group(mp);
  app.add_option("--remesh-edge", remesh_edge, "Isotropic remeshing target edge (um; 0 = mean edge)")->capture_default_str()->group(mp);
  app.add_option("--remesh-iterations", remesh_iterations, "Isotropic remeshing iterations")->capture_default_str()->group(mp);
  app.add_option("--tolerance", tolerance, "Decimate the mesh: every vertex of the model and of the full-resolution mesh within this many lateral voxels of the other's surface (above 0, at most 2; e.g. 0.1)")->capture_default_str()->group(mp);
  app.add_flag("--full-resolution", full_resolution, "No decimation (the default): write the full-resolution mesh (not with --tolerance)")->group(mp);
  app.add_flag("--no-texture", no_texture, "No per-vertex colour")->group(mp);
  app.add_option("--texture-offset", texture_offset, "Colour sampled this many voxels out of the pore")->capture_default_str()->group(mp);
  app.add_flag("--no-preview", no_preview, "No preview.png")->group(mp);
  app.add_option("--preview-every", preview_every, "In a run folder: the growing model (results/reconstruct/preview.bin) every this many slices (0 = none)")->capture_default_str()->group(mp);
  app.add_option("--preview-every-s", preview_every_s, "... and at least this many seconds apart")->capture_default_str()->group(mp);
  app.add_option("--preview-max-triangles", preview_max_triangles, "The growing model's budget of triangles (1000 to 2000000)")->capture_default_str()->group(mp);
}

Result<confocal::ReconstructParams> ReconstructOptions::params() const {
  confocal::ReconstructParams p;
  if (paper) {
    // The paper's chain: equalization (eq. 1), CLAHE, mean filter, greedy projection, weighted hole filling.
    p.preprocess.equalize = true;
    p.preprocess.clahe = true;
    p.preprocess.mean_size = 3;
    p.method = confocal::SurfaceMethod::gp3;
    p.holes.weights = mesh::HoleWeights::paper;
  }
  if (given("--equalize")) p.preprocess.equalize = equalize;
  if (given("--clahe")) p.preprocess.clahe = clahe;
  p.preprocess.clahe_params = {clahe_clip, clahe_tiles};
  if (clahe_tiles < 1 || clahe_tiles > 64) return fail(bad(fmt::format("--clahe-tiles {} is out of range (1 to 64)", clahe_tiles)));
  if (mean < 1 || mean > 31 || mean % 2 == 0) return fail(bad(fmt::format("--mean {} must be an odd size from 1 to 31", mean)));
  if (given("--mean") || !paper) p.preprocess.mean_size = mean;
  if (z_mean < 1 || z_mean > 15 || z_mean % 2 == 0) return fail(bad(fmt::format("--z-mean {} must be an odd number of slices from 1 to 15", z_mean)));
  p.z_mean = z_mean;
  if (z_mean_max < 1 || z_mean_max > 15 || z_mean_max % 2 == 0) {
    return fail(bad(fmt::format("--z-mean-max {} must be an odd number of slices from 1 to 15 (at most --z-mean keeps the window fixed)", z_mean_max)));
  }
  p.z_mean_max = z_mean_max;
  if (!(z_noise > 0 && z_noise < 1)) return fail(bad(fmt::format("--z-noise {} must be above 0 and below 1", z_noise)));
  p.z_noise = z_noise;
  auto seg = image::parse_segment_method(segment);
  if (!seg) return fail(seg.error());
  p.segment.method = *seg;
  if (given("--threshold")) {
    if (!std::isfinite(threshold)) return fail(bad("--threshold must be a number"));
    p.segment.method = image::SegmentMethod::threshold;
    p.segment.threshold = threshold;
  } else if (p.segment.method == image::SegmentMethod::threshold) {
    return fail(bad("--segment threshold needs --threshold VALUE"));
  }
  if (pores != "bright" && pores != "dark") return fail(bad(fmt::format("--pores {}: allowed: bright, dark", pores)));
  p.segment.pores_bright = pores == "bright";
  if (!(level > 0 && level < 1)) return fail(bad(fmt::format("--level {} must be between 0 and 1", level)));
  p.segment.level = level;
  if (tiles < 2 || tiles > 256) return fail(bad(fmt::format("--tiles {} is out of range (2 to 256)", tiles)));
  p.segment.tiles = tiles;
  p.segment.matrix_window = matrix_window;
  p.segment.min_separation = min_separation;
  p.segment.min_coherence = min_coherence;
  p.segment.carry = std::clamp(carry, 0.0, 0.95);
  if (smoothing != "box" && smoothing != "gaussian") return fail(bad(fmt::format("--smoothing {}: allowed: box, gaussian", smoothing)));
  p.segment.smoothing = smoothing == "gaussian" ? image::SegmentParams::Smoothing::gaussian : image::SegmentParams::Smoothing::box;
  if (!(max_noise >= 0 && max_noise < 1)) return fail(bad(fmt::format("--max-noise {} must be at least 0 and below 1 (0 = never smooth)", max_noise)));
  p.segment.max_noise = max_noise;
  p.boost = boost;
  p.boost_radius_um = boost_radius;
  p.boost_radius_z_um = boost_radius_z;
  if (!(boost_min_peak > 0 && boost_min_peak < p.boost_params.thin_peak)) {
    return fail(bad(fmt::format("--boost-min-peak {} must be between 0 and {}", boost_min_peak, p.boost_params.thin_peak)));
  }
  p.boost_params.min_peak = boost_min_peak;
  if (given("--method") || !paper) {
    auto m = confocal::parse_surface_method(method);
    if (!m) return fail(m.error());
    p.method = *m;
  }
  p.gp3.search_radius_um = gp3_radius;
  p.gp3.mu = gp3_mu;
  p.gp3.max_neighbours = gp3_neighbours;
  p.gp3.max_surface_angle_deg = gp3_surface_angle;
  if (min_component_faces < 0) return fail(bad("--min-component-faces must not be negative"));
  p.min_component_faces = static_cast<std::size_t>(min_component_faces);
  p.hole_fill = !no_holefill;
  if (hole_max_edges < 3) return fail(bad(fmt::format("--hole-max-edges {} must be at least 3", hole_max_edges)));
  p.holes.max_boundary_edges = static_cast<std::size_t>(hole_max_edges);
  p.hole_max_diameter_voxels = hole_max_diameter;
  if (given("--hole-weights") || !paper) {
    if (hole_weights != "cgal" && hole_weights != "paper") return fail(bad(fmt::format("--hole-weights {}: allowed: cgal, paper", hole_weights)));
    p.holes.weights = hole_weights == "paper" ? mesh::HoleWeights::paper : mesh::HoleWeights::cgal;
  }
  p.subdivide = !no_subdivide;
  if (subdivide_iterations < 0 || subdivide_iterations > 4) return fail(bad(fmt::format("--subdivide-iterations {} is out of range (0 to 4)", subdivide_iterations)));
  p.subdivide_iterations = subdivide_iterations;
  if (subdivide_scope != "patches" && subdivide_scope != "whole") return fail(bad(fmt::format("--subdivide-scope {}: allowed: patches, whole", subdivide_scope)));
  p.subdivide_scope = subdivide_scope == "whole" ? confocal::SubdivideScope::whole : confocal::SubdivideScope::patches;
  p.optimize = !no_optimize;
  if (optimizer != "energy" && optimizer != "remesh") return fail(bad(fmt::format("--optimizer {}: allowed: energy, remesh", optimizer)));
  p.optimizer = optimizer == "remesh" ? confocal::Optimizer::remesh : confocal::Optimizer::energy;
  p.optimize_params.alpha = alpha;
  p.optimize_params.beta = beta;
  p.optimize_params.gamma = gamma;
  p.optimize_params.delta = delta;
  p.optimize_params.max_iterations = opt_iterations;
  p.optimize_params.tolerance = opt_tolerance;
  if (opt_scope == "bad") {
    p.optimize_params.scope = mesh::OptimizeScope::bad;
  } else if (opt_scope == "bad-ring") {
    p.optimize_params.scope = mesh::OptimizeScope::bad_ring;
  } else if (opt_scope == "all") {
    p.optimize_params.scope = mesh::OptimizeScope::all;
  } else {
    return fail(bad(fmt::format("--opt-scope {}: allowed: bad, bad-ring, all", opt_scope)));
  }
  p.optimize_params.bad_angle_deg = bad_angle;
  p.remesh_edge_um = remesh_edge;
  p.remesh_iterations = remesh_iterations;
  if (full_resolution && given("--tolerance")) {
    return fail(bad(fmt::format("--full-resolution and --tolerance {} exclude each other (--tolerance sets the decimation, which --full-resolution turns off)", tolerance)));
  }
  if (!(tolerance > 0 && tolerance <= 2)) return fail(bad(fmt::format("--tolerance {} is out of range (above 0, at most 2 voxels)", tolerance)));
  // Decimation is asked for with --tolerance: it runs after the whole mesh is built (blocks side by side,
  // about 70 s of CPU on the default phantom's 11 M faces, and 2.4x the memory of the full resolution),
  // so it is not the default: issue 23's 10 s and 2 GB are not met (docs/processing-confocal.md).
  p.decimate = given("--tolerance") && !full_resolution;
  p.decimate_tolerance_voxels = tolerance;
  p.texture = !no_texture;
  p.texture_offset_voxels = texture_offset;
  p.preview = !no_preview;
  if (preview_every < 0 || preview_every > 100000) return fail(bad(fmt::format("--preview-every {} is out of range (0 = none, up to 100000 slices)", preview_every)));
  if (!(preview_every_s >= 0 && preview_every_s <= 3600)) return fail(bad(fmt::format("--preview-every-s {} is out of range (0 to 3600 s)", preview_every_s)));
  if (preview_max_triangles < 1000 || preview_max_triangles > 2000000) {
    return fail(bad(fmt::format("--preview-max-triangles {} is out of range (1000 to 2000000)", preview_max_triangles)));
  }
  p.live_preview.every_slices = static_cast<std::uint32_t>(preview_every);
  p.live_preview.every_s = preview_every_s;
  p.live_preview.max_triangles = static_cast<std::size_t>(preview_max_triangles);
  if (!(tau > 0)) return fail(bad(fmt::format("--tau {} must be positive", tau)));
  p.metrics.tau_um = tau;
  p.error_clouds = error_clouds;
  return p;
}

}  // namespace lithoscan::processing
