// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan thickness BEFORE AFTER --design DESIGN.yaml --out DIR: the lining thickness between two
// stages of a tunnel along the design normal (issue 22), optionally georeferenced by control points
// (--control) and tagged with a coordinate reference system (--crs or the design's crs:). AFTER is
// fed to the ThicknessConsumer in chunks, as a live scan's sectors would be. Outputs and options:
// docs/processing-thickness.md.
#include <optional>

#include <fmt/format.h>

#include "common.hpp"
#include "surface_input.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/tunnel/georef.hpp"
#include "lithoscan/processing/tunnel/thickness.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::cli {
namespace {

namespace tun = lithoscan::processing::tunnel;

struct ThicknessCliOptions {
  std::string before, after, design, out, truth, control, control_after, control_model = "rigid", crs;
  std::string format = "ply";
  processing::ThicknessOptions step;  // the parameters the `thickness` step shares (step_options.hpp)
  bool quiet = false, json = false;
};

Result<formats::LoadedCloud> thickness_read(const std::string& role, const std::string& file, bool quiet) {
  auto loaded = formats::read_point_cloud(file);
  if (!loaded) return fail(loaded.error());
  if (loaded->cloud.empty()) {
    return fail(Errc::invalid_argument, "{} {}: {}", role, file,
                loaded->points_in_file == 0 ? std::string("the cloud has no points")
                                            : fmt::format("all {} points are NaN or infinite", loaded->points_in_file));
  }
  if (loaded->dropped_non_finite > 0 && !quiet) {
    fmt::print(stderr, "lithoscan: {} {}: {} of {} points with NaN or infinite coordinates dropped\n", role, file, loaded->dropped_non_finite,
               loaded->points_in_file);
  }
  return loaded;
}

int run_thickness(ThicknessCliOptions& o) {
  auto params = o.step.params();
  if (!params) return report(params.error());
  auto& prm = *params;
  std::error_code ec;
  if (std::filesystem::exists(o.out, ec) && !std::filesystem::is_directory(o.out, ec)) {
    return report(Error{Errc::invalid_argument, fmt::format("--out {}: exists and is not a folder", o.out)});
  }
  for (const auto& f : std::vector<std::string>{o.format}) {
    if (f != "ply" && f != "las" && f != "e57" && f != "all") {
      return report(Error{Errc::invalid_argument, fmt::format("--format {}: expected ply, las, e57 or all", f)});
    }
  }
  prm.write_las = o.format == "las" || o.format == "all";
  prm.write_e57 = o.format == "e57" || o.format == "all";
  if (!o.truth.empty() && !std::filesystem::exists(o.truth, ec)) {
    return report(Error{Errc::not_found, fmt::format("--truth {}: no such file", o.truth)});
  }
  prm.truth_file = o.truth;
  if (!std::filesystem::exists(o.design, ec)) return report(Error{Errc::not_found, fmt::format("--design {}: no such file", o.design)});
  auto design = load_tunnel_design(o.design);
  if (!design) return report(design.error());
  // The coordinate reference system: --crs, else the design's.
  prm.crs_spec = o.crs.empty() ? design->crs : o.crs;
  if (!prm.crs_spec.empty()) {
    auto wkt = tun::resolve_crs(prm.crs_spec);
    if (!wkt) return report(Error{wkt.error().code, o.crs.empty() ? fmt::format("{}: crs: {}", o.design, wkt.error().message) : wkt.error().message});
    prm.crs_wkt = *wkt;
  }
  // Control points: --control for both clouds, --control-after for AFTER's own targets.
  std::optional<tun::Georeference> g_before, g_after;
  if (!o.control.empty()) {
    auto g = tun::georeference_from_file(o.control, o.control_model);
    if (!g) return report(g.error());
    g_before = *g;
    g_after = *g;
  }
  if (!o.control_after.empty()) {
    auto g = tun::georeference_from_file(o.control_after, o.control_model);
    if (!g) return report(Error{g.error().code, "--control-after: " + g.error().message});
    g_after = *g;
  }
  auto before = thickness_read("BEFORE", o.before, o.quiet || o.json);
  if (!before) return report(before.error());
  auto after = thickness_read("AFTER", o.after, o.quiet || o.json);
  if (!after) return report(after.error());
  if (g_before) g_before->apply(before->cloud.points, prm.workers);
  if (g_after) g_after->apply(after->cloud.points, prm.workers);
  if (g_before || g_after) {
    prm.georef = nlohmann::json::object();
    if (g_before) prm.georef["before"] = g_before->to_json();
    if (g_after) prm.georef["after"] = g_after->to_json();
  }
  prm.input = {{"before", {{"file", o.before}, {"format", before->format}, {"points_in_file", before->points_in_file}}},
               {"after", {{"file", o.after}, {"format", after->format}, {"points_in_file", after->points_in_file}}}};
  // Refuse a design that misses a cloud before the work starts (a sample of each).
  {
    tun::TunnelParams tp;
    tp.allowable_error_m = prm.before_threshold(*design);
    tp.filter_factor = 1.0;
    if (auto r = tun::check_on_design(*design, tp, before->cloud.points); !r) return report(Error{r.error().code, "BEFORE " + o.before + ": " + r.error().message});
    tp.allowable_error_m = prm.before_threshold(*design) + prm.max_thickness_m;
    if (auto r = tun::check_on_design(*design, tp, after->cloud.points); !r) return report(Error{r.error().code, "AFTER " + o.after + ": " + r.error().message});
  }
  const auto t0 = std::chrono::steady_clock::now();
  auto consumer = tun::ThicknessConsumer::create(std::move(*design), prm, before->cloud.points);
  if (!consumer) return report(consumer.error());
  before->cloud = PointCloud{};  // indexed: the cloud itself is no longer needed
  const auto& cloud = after->cloud;
  ProgressBar bar("thickness", cloud.size(), !o.quiet && !o.json);
  if (auto r = feed_cloud(**consumer, cloud, std::size_t{1} << 18, [&](std::size_t fed) { bar.update(fed, "fit"); }); !r) return report(r.error());
  auto outputs = (*consumer)->finish(o.out, [&](const processing::StageProgress& p) { bar.update(cloud.size(), p.stage); });
  if (!outputs) return report(outputs.error());
  bar.finish();
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto& r = outputs->report;
  if (o.json) {
    fmt::print("{}\n", r.dump(2));
    return kExitOk;
  }
  const auto& t = r["thickness"];
  fmt::print("Thickness: {} of {} AFTER points measured against {} BEFORE points ({:.1f} s)\n", t["points"].get<std::uint64_t>(),
             r["counts"]["after_input"].get<std::uint64_t>(), r["counts"]["before_on_design"].get<std::uint64_t>(), wall);
  fmt::print("  thickness {:.3f} to {:.3f} m, mean {:.3f} m (p01 {:.3f}, p99 {:.3f})\n", t["min_m"].get<double>(), t["max_m"].get<double>(),
             t["mean_m"].get<double>(), t["p01_m"].get<double>(), t["p99_m"].get<double>());
  if (prm.min_thickness_m > 0) {
    fmt::print("  below the minimum {:.3f} m: {:.2f} m2 of {:.2f} m2 covered\n", prm.min_thickness_m, r["areas_m2"]["below_min"].get<double>(),
               r["areas_m2"]["covered"].get<double>());
  }
  if (r.contains("georeference")) {
    for (const char* k : {"before", "after"}) {
      if (!r["georeference"].contains(k)) continue;
      const auto& gj = r["georeference"][k];
      fmt::print("  georeference ({}): {} {} control points, residual RMS {:.4f} m, max {:.4f} m\n", k, gj["model"].get<std::string>(),
                 gj["points"].get<std::size_t>(), gj["residual_rms_m"].get<double>(), gj["residual_max_m"].get<double>());
    }
  }
  if (r.contains("truth")) {
    fmt::print("  truth: thickness error RMS {:.4f} m; area below the minimum {:.2f} m2 (measured {:.2f} m2)\n", r["truth"]["error_rms_m"].get<double>(),
               r["truth"]["area_below_min_m2"].get<double>(), r["truth"]["measured_area_below_min_m2"].get<double>());
  }
  print_files(outputs->files);
  return kExitOk;
}

const RegisterCommand registered_thickness([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<ThicknessCliOptions>();
  auto* cmd = app.add_subcommand("thickness", "Lining thickness between two scans of a tunnel (BEFORE, AFTER) along the design normal");
  cmd->add_option("before", o->before, "The earlier stage (the excavated surface): PLY, PCD, LAS, LAZ, E57, XYZ (metres)")->required();
  cmd->add_option("after", o->after, "The later stage (the lining), same formats")->required();
  cmd->add_option("--design", o->design, "The tunnel design (YAML, docs/processing-tunnel.md)")->required();
  cmd->add_option("--out", o->out, "Output folder (created if missing)")->required();
  o->step.add_to(*cmd);
  cmd->add_option("--format", o->format, "Per-point output besides thickness.ply: las (thickness as extra bytes), e57, or all")->capture_default_str();
  cmd->add_option("--truth", o->truth, "truth.ply of a simulated AFTER scan: adds the thickness error and the true area below the minimum");
  cmd->add_option("--control", o->control, "Control points CSV (id,scan_x,scan_y,scan_z,x,y,z): both clouds into the survey frame");
  cmd->add_option("--control-after", o->control_after, "AFTER's own control points (when its scan frame differs from BEFORE's)");
  cmd->add_option("--control-model", o->control_model, "Transform of the control points: rigid or similarity")->capture_default_str();
  cmd->add_option("--crs", o->crs, "Coordinate reference system of the outputs: EPSG:n or WKT (default: the design's crs:)");
  cmd->add_flag("--quiet", o->quiet, "No progress output");
  cmd->add_flag("--json", o->json, "Print report.json to stdout");
  cmd->callback([o, &exit_code] { exit_code = run_thickness(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
