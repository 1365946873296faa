// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan traces CLOUD --out DIR: discontinuity traces of a rock face from a coloured point cloud or a
// mesh (paper 002): texture and normal maps, rolling guidance filter, multi-scale Canny edge chains,
// fusion, back-projection to 3D, area density and control-point accuracy. The same TraceExtractor stages
// a live scan uses. Outputs, options and what bad input gets: docs/processing-traces.md.
#include <algorithm>
#include <chrono>
#include <sstream>

#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/obj.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::cli {
namespace {

namespace tr = lithoscan::processing::traces;

struct TracesOptions {
  std::string input, out, control, truth, unwrap = "auto";
  double truth_tolerance = 0.03;
  int image_size = 4096;
  double sigma_s = 5.0, sigma_r = 0.05;
  int iterations = 10;
  double canny_low = 50.0, canny_high = 0.0, normal_low = 50.0, normal_high = 0.0;
  std::vector<double> scales{1.0, 0.5, 0.25};
  double min_length = 0.2, overlap = 0.5, max_edge = 0.0;
  int fusion_radius = 2, border = 6;
  bool geometry_only = false, smooth_normals = false, quiet = false, json = false;
  CLI::App* cmd = nullptr;
};

std::string lower_extension(const std::string& file) {
  std::string e = std::filesystem::path(file).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

Result<tr::TraceParams> params_from(const TracesOptions& o) {
  tr::TraceParams p;
  auto positive = [](double v, const char* flag) -> Result<void> {
    if (!(v > 0) || !std::isfinite(v)) return fail(Errc::invalid_argument, "{} {} must be a positive number", flag, v);
    return {};
  };
  LITHOSCAN_TRY(positive(o.sigma_s, "--rgf-sigma-s"));
  LITHOSCAN_TRY(positive(o.sigma_r, "--rgf-sigma-r"));
  LITHOSCAN_TRY(positive(o.canny_low, "--canny-low"));
  LITHOSCAN_TRY(positive(o.normal_low, "--normal-low"));
  if (o.iterations < 1 || o.iterations > 100) return fail(Errc::invalid_argument, "--rgf-iterations {} is out of range (1 to 100)", o.iterations);
  if (o.sigma_s > 100) return fail(Errc::invalid_argument, "--rgf-sigma-s {} is out of range (at most 100 pixels)", o.sigma_s);
  if (!(o.overlap >= 0 && o.overlap <= 1)) return fail(Errc::invalid_argument, "--overlap {} is out of range (0 to 1)", o.overlap);
  if (!(o.min_length >= 0)) return fail(Errc::invalid_argument, "--min-trace-length {} must not be negative", o.min_length);
  if (o.fusion_radius < 0 || o.fusion_radius > 50) return fail(Errc::invalid_argument, "--fusion-radius {} is out of range (0 to 50)", o.fusion_radius);
  if (o.border < 0 || o.border > 1000) return fail(Errc::invalid_argument, "--border {} is out of range (0 to 1000)", o.border);
  if (o.scales.empty()) return fail(Errc::invalid_argument, "--scales needs at least one scale");
  for (double s : o.scales) {
    if (!(s > 0 && s <= 1)) return fail(Errc::invalid_argument, "--scales: {} is not in (0, 1]", s);
  }
  const double chigh = o.cmd->count("--canny-high") ? o.canny_high : 2 * o.canny_low;
  const double nhigh = o.cmd->count("--normal-high") ? o.normal_high : 2 * o.normal_low;
  if (chigh < o.canny_low) return fail(Errc::invalid_argument, "--canny-high {} is below --canny-low {}", chigh, o.canny_low);
  if (nhigh < o.normal_low) return fail(Errc::invalid_argument, "--normal-high {} is below --normal-low {}", nhigh, o.normal_low);
  if (o.unwrap == "auto") p.unwrap.method = tr::UnwrapMethod::automatic;
  else if (o.unwrap == "planar") p.unwrap.method = tr::UnwrapMethod::planar;
  else if (o.unwrap == "lscm") p.unwrap.method = tr::UnwrapMethod::lscm;
  else return fail(Errc::invalid_argument, "--unwrap {}: expected auto, planar or lscm", o.unwrap);
  p.raster.image_size = o.image_size;
  p.rgf.sigma_s = o.sigma_s;
  p.rgf.sigma_r = o.sigma_r;
  p.rgf.iterations = o.iterations;
  p.texture_edges.low = o.canny_low;
  p.texture_edges.high = chigh;
  p.normal_edges.low = o.normal_low;
  p.normal_edges.high = nhigh;
  p.texture_edges.scales = p.normal_edges.scales = o.scales;
  p.texture_edges.border_px = p.normal_edges.border_px = o.border;
  p.min_trace_length_m = o.min_length;
  p.overlap = o.overlap;
  p.fusion_radius_px = o.fusion_radius;
  p.geometry_only = o.geometry_only;
  p.raster.flat_normals = !o.smooth_normals;
  p.triangulation.max_edge_m = o.max_edge;
  return p;
}

int run_traces(const TracesOptions& o) {
  auto params = params_from(o);
  if (!params) return report(params.error());
  // Refuse an impossible --image-size before reading or allocating anything.
  if (auto r = tr::check_image_size(params->raster.image_size, 0); !r) return report(r.error());
  std::error_code ec;
  if (std::filesystem::exists(o.out, ec) && !std::filesystem::is_directory(o.out, ec)) {
    return report(Error{Errc::invalid_argument, fmt::format("--out {}: exists and is not a folder", o.out)});
  }
  if (!o.control.empty()) {
    auto cps = tr::read_control_points(o.control);
    if (!cps) return report(cps.error());
    params->control_points = std::move(*cps);
  }
  std::optional<Polylines> truth;
  if (!o.truth.empty()) {
    if (!(o.truth_tolerance > 0)) return report(Error{Errc::invalid_argument, fmt::format("--truth-tolerance {} must be positive", o.truth_tolerance)});
    auto t = tr::read_trace_csv(o.truth);
    if (!t) return report(t.error());
    truth = std::move(*t);
  }
  if (!std::filesystem::exists(o.input, ec)) return report(Error{Errc::not_found, fmt::format("{}: no such file", o.input)});
  const bool verbose = !o.quiet && !o.json;
  const std::string ext = lower_extension(o.input);
  const auto t0 = std::chrono::steady_clock::now();
  PointCloud cloud;
  std::optional<TriangleMesh> mesh;
  std::string format;
  if (ext == ".obj") {
    auto m = formats::read_obj(o.input);
    if (!m) return report(m.error());
    format = "obj";
    mesh = std::move(*m);
  } else if (ext == ".ply") {
    auto d = formats::read_ply(o.input);
    if (!d) return report(d.error());
    format = "ply/" + d->format;
    if (!d->faces.empty()) {
      auto m = formats::to_mesh(std::move(*d));
      if (!m) return report(m.error());
      mesh = std::move(*m);
    } else {
      cloud = std::move(d->vertices);
    }
  } else {
    auto loaded = formats::read_point_cloud(o.input);
    if (!loaded) return report(loaded.error());
    format = loaded->format;
    if (loaded->dropped_non_finite > 0 && verbose) {
      fmt::print(stderr, "lithoscan: {} of {} points with NaN or infinite coordinates dropped\n", loaded->dropped_non_finite, loaded->points_in_file);
    }
    cloud = std::move(loaded->cloud);
  }
  if (mesh) {
    if (mesh->faces.empty()) return report(Error{Errc::invalid_argument, fmt::format("{}: the mesh has no faces", o.input)});
    cloud.unit = mesh->unit;
    cloud.points = mesh->vertices;
    cloud.colors = mesh->colors;
  } else if (cloud.empty()) {
    return report(Error{Errc::invalid_argument, fmt::format("{}: the cloud has no points", o.input)});
  }
  if (!mesh) {
    const auto usable = std::count_if(cloud.points.begin(), cloud.points.end(), [](const Eigen::Vector3d& q) { return q.allFinite(); });
    if (usable < 3) {
      return report(Error{Errc::invalid_argument,
                          fmt::format("{}: the cloud has {} usable points (at least 3 are needed to triangulate)", o.input, usable)});
    }
  }
  if (cloud.unit != "m" && verbose) fmt::print(stderr, "lithoscan: {} says its unit is '{}'; traces are computed as if it were metres\n", o.input, cloud.unit);
  if (!cloud.has_colors() && !o.geometry_only && verbose) {
    fmt::print(stderr, "lithoscan: {} has no colour: geometry-only traces (normal map only, no texture map)\n", o.input);
  }
  ProgressBar bar("traces", 9, verbose);
  int stage = 0;
  auto progress = [&](const processing::StageProgress& p) {
    if (p.fraction >= 1.0) ++stage;
    bar.update(static_cast<std::uint64_t>(stage), p.stage);
  };
  auto result = mesh ? tr::extract_traces(*mesh, *params, progress) : tr::extract_traces(cloud, *params, progress);
  if (!result) return report(result.error().with_context(o.input));
  result->report["input"]["file"] = o.input;
  result->report["input"]["format"] = format;
  if (truth) {
    result->report["truth"] = tr::score_against(result->traces, *truth, o.truth_tolerance);
    result->report["truth"]["file"] = o.truth;
  }
  auto files = tr::write_trace_outputs(*result, cloud, o.out);
  if (!files) return report(files.error());
  bar.finish();
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (o.json) {
    auto text = read_file(std::filesystem::path(o.out) / "report.json");
    if (!text) return report(text.error());
    fmt::print("{}", *text);
    return kExitOk;
  }
  const auto& r = result->report;
  fmt::print("Traces: {} ({} from the normal map, {} from the texture map; {} texture chains dropped as overlapping), {:.2f} m in total\n",
             result->traces.size(), result->fusion.normal.size(), result->fusion.texture_kept.size(), result->fusion.texture_dropped.size(),
             r["traces"]["total_length_m"].get<double>());
  fmt::print("  {} {} on {} points, {} unwrap, {} x {} maps at {:.2f} mm/pixel ({:.1f} s)\n", result->input_kind,
             result->geometry_only ? "geometry-only" : "texture + normal", result->input_points, result->uv.method,
             result->raster.width, result->raster.height, result->raster.pixel_m * 1000.0, wall);
  fmt::print("  area density f = L / S = {:.3f} m / {:.3f} m2 = {:.3f} /m\n", result->density.projected_length_m,
             result->density.projected_area_m2, result->density.f_per_m);
  if (!result->control.empty()) {
    fmt::print("  control points: RMS error {:.4f} m (eq. 8), worst {:.4f} m\n", r["control_points"]["rms_eq8_m"].get<double>(),
               r["control_points"]["worst_eq8_m"].get<double>());
  }
  if (truth) {
    const auto& t = r["truth"];
    fmt::print("  against {}: recall", o.truth);
    for (const auto& [kind, v] : t["recall"].items()) fmt::print(" {} {:.1f} %", kind, 100 * v["recall"].get<double>());
    fmt::print(", precision {:.1f} % (within {:.3f} m)\n", 100 * t["precision"].get<double>(), o.truth_tolerance);
  }
  fmt::print("Wrote:\n");
  for (const auto& f : *files) fmt::print("  {}\n", f.string());
  return kExitOk;
}

const RegisterCommand registered([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<TracesOptions>();
  auto* cmd = app.add_subcommand("traces", "Discontinuity traces of a rock face from a coloured point cloud or a mesh");
  o->cmd = cmd;
  cmd->add_option("input", o->input, "Cloud (PLY, PCD, XYZ, PTS, TXT, CSV, ASC; metres; RGB optional) or mesh (PLY with faces, OBJ)")->required();
  cmd->add_option("--out", o->out, "Output folder (created if missing)")->required();
  cmd->add_option("--image-size", o->image_size, "Pixels along the longer side of the unwrapped maps")->capture_default_str();
  cmd->add_option("--rgf-sigma-s", o->sigma_s, "Rolling guidance filter: spatial sigma (pixels)")->capture_default_str();
  cmd->add_option("--rgf-sigma-r", o->sigma_r, "Rolling guidance filter: range sigma (image values in 0..1)")->capture_default_str();
  cmd->add_option("--rgf-iterations", o->iterations, "Rolling guidance filter: iterations, the Gaussian first")->capture_default_str();
  cmd->add_option("--canny-low", o->canny_low, "Texture map Canny low threshold (Sobel magnitude of the eq. 1 grey)")->capture_default_str();
  cmd->add_option("--canny-high", o->canny_high, "Texture map Canny high threshold (default: 2 x low)");
  cmd->add_option("--normal-low", o->normal_low, "Normal map Canny low threshold (eqs. 4-6 angle gradient, degrees)")->capture_default_str();
  cmd->add_option("--normal-high", o->normal_high, "Normal map Canny high threshold (default: 2 x low)");
  cmd->add_option("--scales", o->scales, "MSEdge pyramid levels as factors of the full size")->delimiter(',')->capture_default_str();
  cmd->add_option("--min-trace-length", o->min_length, "Drop chains shorter than this in 3D (m)")->capture_default_str();
  cmd->add_option("--overlap", o->overlap, "Drop a texture chain when more than this share of it lies next to normal chains")->capture_default_str();
  cmd->add_option("--fusion-radius", o->fusion_radius, "What 'next to' means in the fusion (pixels)")->capture_default_str();
  cmd->add_option("--border", o->border, "Ignore edges this close to the edge of the map (pixels)")->capture_default_str();
  cmd->add_option("--control", o->control, "Control points (x y z or name x y z per line): eq. 8 accuracy in report.json");
  cmd->add_option("--truth", o->truth, "Reference traces (a simulator's truth-traces.csv, or traces.csv): recall and precision in report.json");
  cmd->add_option("--truth-tolerance", o->truth_tolerance, "Distance within which a trace matches the reference (m)")->capture_default_str();
  cmd->add_option("--unwrap", o->unwrap, "auto (planar when near-planar, else LSCM), planar or lscm")->capture_default_str();
  cmd->add_option("--max-edge", o->max_edge, "Longest triangle edge of the cloud triangulation (m; 0 = 6 x the median edge)")->capture_default_str();
  cmd->add_flag("--geometry-only", o->geometry_only, "Use the normal map only, even when the input has colour");
  cmd->add_flag("--smooth-normals", o->smooth_normals, "Normal map from interpolated vertex normals instead of each face's normal");
  cmd->add_flag("--quiet", o->quiet, "No progress output");
  cmd->add_flag("--json", o->json, "Print report.json to stdout");
  cmd->callback([o, &exit_code] { exit_code = run_traces(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
