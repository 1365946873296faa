// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan sets CLOUD --out DIR: discontinuity sets of a rock face from a point cloud or a mesh (issue
// 24): planar facets, sets of their poles with mean orientation and Fisher's K, spacing, persistence of
// the traces given (or traced first with --run-traces), Jv and Vb, a stereonet and a rose diagram. The
// same SetsExtractor stages a laser-scan run's `sets` step uses. Outputs and options: docs/sets.md.
#include <chrono>

#include <fmt/format.h>

#include "common.hpp"
#include "surface_input.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::cli {
namespace {

namespace st = lithoscan::processing::sets;
namespace tr = lithoscan::processing::traces;

struct SetsCliOptions {
  std::string input, out, traces, truth;
  bool run_traces = false;
  int trace_image_size = 2048;
  processing::SetsOptions step;
  bool quiet = false, json = false;
};

int run_sets(const SetsCliOptions& o) {
  auto params = o.step.params();
  if (!params) return report(params.error());
  if (auto ok = check_out_folder(o.out); !ok) return report(ok.error());
  if (!o.traces.empty() && o.run_traces) return report(Error{Errc::invalid_argument, "--traces and --run-traces: give one of them"});
  std::optional<Polylines> traces;
  if (!o.traces.empty()) {
    auto t = tr::read_trace_csv(o.traces);
    if (!t) return report(t.error());
    traces = std::move(*t);
  }
  std::optional<st::Truth> truth;
  if (!o.truth.empty()) {
    auto t = st::read_truth(o.truth);
    if (!t) return report(t.error());
    truth = std::move(*t);
  }
  const bool verbose = !o.quiet && !o.json;
  const auto t0 = std::chrono::steady_clock::now();
  auto input = read_surface_input(o.input, verbose);
  if (!input) return report(input.error());
  const PointCloud& cloud = input->cloud;
  if (cloud.unit != "m" && verbose) fmt::print(stderr, "lithoscan: {} says its unit is '{}'; sets are computed as if it were metres\n", o.input, cloud.unit);
  if (o.run_traces) {
    tr::TraceParams tp;
    tp.raster.image_size = o.trace_image_size;
    if (auto r = tr::check_image_size(tp.raster.image_size, 0); !r) return report(r.error());
    auto traced = input->mesh ? tr::extract_traces(*input->mesh, tp) : tr::extract_traces(cloud, tp);
    if (!traced) return report(traced.error().with_context(o.input));
    Polylines lines;
    for (const auto& t : traced->traces) lines.lines.push_back(t.points);
    traces = std::move(lines);
  }
  auto result = input->mesh ? st::extract_sets(*input->mesh, *params, traces ? &*traces : nullptr)
                            : st::extract_sets(cloud, *params, traces ? &*traces : nullptr);
  if (!result) return report(result.error().with_context(o.input));
  result->report["input"]["file"] = o.input;
  result->report["input"]["format"] = input->format;
  if (traces) result->report["traces"]["file"] = o.run_traces ? std::string("traced first (--run-traces)") : o.traces;
  if (truth) {
    result->report["truth"] = st::score_against(*result, *truth, st::point_truth_sets(cloud, *truth));
    result->report["truth"]["file"] = o.truth;
  }
  auto files = st::write_set_outputs(*result, o.out);
  if (!files) return report(files.error());
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (o.json) return print_report_json(o.out);
  if (!o.quiet) {
    const auto& r = *result;
    fmt::print("Sets: {} ({}); {} facets, {:.2f} of {:.2f} m2 of the surface ({} {} points, {:.1f} s)\n", r.sets.size(), r.status,
               r.facets.facets.size(), r.facets.facet_area_m2, r.facets.surface_area_m2, r.input_kind, r.input_points, wall);
    for (const auto& s : r.sets) {
      fmt::print("  S{}: dip {:.1f} / {:.1f}, K {:.1f}, {} facets, {:.2f} m2, spacing mean {:.3f} m (median {:.3f} m, {} planes)\n", s.id,
                 s.orientation.dip_deg, s.orientation.dip_direction_deg, s.fisher.k, s.facets, s.area_m2, s.spacing.mean_m, s.spacing.median_m,
                 s.spacing.planes);
    }
    if (r.block.method != "none") {
      fmt::print("  Jv {:.3f} /m3, Vb {:.4g} m3 ({}{})\n", r.block.jv_per_m3, r.block.vb_m3, r.block.method,
                 r.block.beta > 0 ? fmt::format(", beta {:g}", r.block.beta) : std::string());
    }
    if (truth) {
      const auto& t = r.report["truth"];
      fmt::print("  against {}: {} of {} true sets found, worst angle {:.2f} deg, worst spacing error {:.1f} %", o.truth,
                 t["sets_found"].get<std::size_t>(), t["true_sets"].get<std::size_t>(), t["worst_angle_deg"].get<double>(),
                 100 * t["worst_spacing_error"].get<double>());
      if (t.contains("facet_area_right_set_share")) fmt::print(", facet area in the right set {:.1f} %", 100 * t["facet_area_right_set_share"].get<double>());
      fmt::print("\n");
    }
    print_files(*files);
  }
  return kExitOk;
}

const RegisterCommand registered_sets([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<SetsCliOptions>();
  auto* cmd = app.add_subcommand("sets", "Discontinuity sets of a rock face (facets, poles, spacing, persistence, stereonet) from a cloud or a mesh");
  cmd->add_option("input", o->input, "Cloud (PLY, PCD, XYZ, PTS, TXT, CSV, ASC; metres) or mesh (PLY with faces, OBJ)")->required();
  cmd->add_option("--out", o->out, "Output folder (created if missing)")->required();
  cmd->add_option("--traces", o->traces, "Traces to assign to the sets (traces.csv of lithoscan traces, or a truth-traces.csv)");
  cmd->add_flag("--run-traces", o->run_traces, "Trace the discontinuities first (the traces pipeline, default parameters)");
  cmd->add_option("--trace-image-size", o->trace_image_size, "With --run-traces: the maps' size (pixels)")->capture_default_str();
  cmd->add_option("--truth", o->truth, "A simulator's truth-sets.json: angle, spacing and area scores in report.json");
  o->step.add_to(*cmd);
  cmd->add_flag("--quiet", o->quiet, "No summary");
  cmd->add_flag("--json", o->json, "Print report.json to stdout");
  cmd->callback([o, &exit_code] { exit_code = run_sets(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
