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
#include "surface_input.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::cli {
namespace {

namespace tr = lithoscan::processing::traces;

struct TracesOptions {
  std::string input, out, truth;
  double truth_tolerance = 0.03;
  std::string format = "ply";  // per-point output: ply, or las as well
  processing::TracesOptions step;  // the traces step's parameters (the same keys as in a plan)
  bool quiet = false, json = false;
};

int run_traces(const TracesOptions& o) {
  auto params = o.step.params();  // (reads the --control points when given)
  if (!params) return report(params.error());
  // Refuse an impossible --image-size before reading or allocating anything.
  if (auto r = tr::check_image_size(params->raster.image_size, 0); !r) return report(r.error());
  if (auto ok = check_out_folder(o.out); !ok) return report(ok.error());
  std::optional<Polylines> truth;
  if (!o.truth.empty()) {
    if (!(o.truth_tolerance > 0)) return report(Error{Errc::invalid_argument, fmt::format("--truth-tolerance {} must be positive", o.truth_tolerance)});
    auto t = tr::read_trace_csv(o.truth);
    if (!t) return report(t.error());
    truth = std::move(*t);
  }
  if (o.format != "ply" && o.format != "las") return report(Error{Errc::invalid_argument, fmt::format("--format {}: expected ply or las", o.format)});
  const bool verbose = !o.quiet && !o.json;
  const auto t0 = std::chrono::steady_clock::now();
  auto input = read_surface_input(o.input, verbose);
  if (!input) return report(input.error());
  PointCloud& cloud = input->cloud;
  const std::optional<TriangleMesh>& mesh = input->mesh;
  const std::string& format = input->format;
  if (cloud.unit != "m" && verbose) fmt::print(stderr, "lithoscan: {} says its unit is '{}'; traces are computed as if it were metres\n", o.input, cloud.unit);
  if (!cloud.has_colors() && !o.step.geometry_only && verbose) {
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
  const auto on_cloud = std::filesystem::path(o.out) / "traces-on-cloud.ply";
  std::error_code ec;
  if (o.format == "las" && std::filesystem::exists(on_cloud, ec)) {
    // traces-on-cloud.ply as LAS 1.4, its 'trace' scalar (0 none, 1 texture, 2 normal) as float extra bytes.
    auto marked = formats::read_ply(on_cloud);
    if (!marked) return report(marked.error());
    formats::LasWriteOptions lo;
    lo.comments = marked->comments;
    const auto las_file = std::filesystem::path(o.out) / "traces-on-cloud.las";
    if (auto w = formats::write_las(las_file, marked->vertices, lo); !w) return report(w.error());
    files->push_back(las_file);
  }
  bar.finish();
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (o.json) return print_report_json(o.out);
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

const RegisterCommand registered_traces([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<TracesOptions>();
  auto* cmd = app.add_subcommand("traces", "Discontinuity traces of a rock face from a coloured point cloud or a mesh");
  cmd->add_option("input", o->input, "Cloud (PLY, PCD, LAS, LAZ, E57, XYZ, PTS, TXT, CSV, ASC; metres; RGB optional) or mesh (PLY with faces, OBJ)")->required();
  cmd->add_option("--out", o->out, "Output folder (created if missing)")->required();
  cmd->add_option("--truth", o->truth, "Reference traces (a simulator's truth-traces.csv, or traces.csv): recall and precision in report.json");
  cmd->add_option("--truth-tolerance", o->truth_tolerance, "Distance within which a trace matches the reference (m)")->capture_default_str();
  // The step's own parameters: the same as a plan's {traces: {...}} (processing/runner/step_options.hpp).
  o->step.add_to(*cmd);
  cmd->add_option("--format", o->format, "Per-point output: ply (traces-on-cloud.ply), or las (traces-on-cloud.las too)")->capture_default_str();
  cmd->add_flag("--quiet", o->quiet, "No progress output");
  cmd->add_flag("--json", o->json, "Print report.json to stdout");
  cmd->callback([o, &exit_code] { exit_code = run_traces(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
