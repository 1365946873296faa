// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan tunnel CLOUD --design DESIGN.yaml --out DIR: over/under-excavation of a tunnel scan against
// its design (paper 001). The cloud is read once and fed to the same TunnelConsumer a live scan uses, in
// chunks, as if it were arriving sector by sector. Outputs and options: docs/processing-tunnel.md.
#include <fmt/format.h>

#include "common.hpp"
#include "surface_input.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/tunnel/tiler.hpp"
#include "lithoscan/processing/tunnel/sections_dxf.hpp"
#include "lithoscan/processing/tunnel/georef.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::cli {
namespace {

namespace tun = lithoscan::processing::tunnel;

int print_tunnel_summary(const processing::Outputs& outputs, bool json, double wall);

struct TunnelOptions {
  std::vector<std::string> clouds;  // several only with --max-memory / --tile-length (tiler.hpp)
  std::string cloud, out, truth;
  std::string max_memory;  // long tunnels by chainage tiles (tiler.hpp)
  double tile_length = 0.0;
  bool keep_tiles = false;
  std::string stage = "all";  // a tiled run's stage in this process: all, or prepare | tile | merge (batch tasks)
  long tile = -1;             // --stage tile: which
  std::string format = "ply";  // of the per-point output: ply, or las / e57 / all as well (deviation as extra bytes in LAS)
  std::string control, control_model = "rigid", crs;  // georeferencing (docs/processing-tunnel.md)
  processing::TunnelOptions step;  // the tunnel step's parameters (the same keys as in a plan), --design among them
  bool quiet = false, json = false;
};

int run_tunnel(const TunnelOptions& o) {
  auto params = o.step.params();
  if (!params) return report(params.error());
  params->truth_file = o.truth;
  std::error_code ec;
  if (std::filesystem::exists(o.out, ec) && !std::filesystem::is_directory(o.out, ec)) {
    return report(Error{Errc::invalid_argument, fmt::format("--out {}: exists and is not a folder", o.out)});
  }
  if (!o.truth.empty() && !std::filesystem::exists(o.truth, ec)) {
    return report(Error{Errc::not_found, fmt::format("--truth {}: no such file", o.truth)});
  }
  if (o.format != "ply" && o.format != "las" && o.format != "e57" && o.format != "all") {
    return report(Error{Errc::invalid_argument, fmt::format("--format {}: expected ply, las, e57 or all", o.format)});
  }
  // --sections-dxf FILE: a relative file is taken from here, not from the output folder (as in a plan).
  if (!params->sections_dxf.empty()) params->sections_dxf = std::filesystem::absolute(params->sections_dxf, ec);
  if (!params->sections_dxf.empty()) {
    const auto parent = params->sections_dxf.parent_path();
    if (!std::filesystem::is_directory(parent, ec)) {
      return report(Error{Errc::invalid_argument, fmt::format("--sections-dxf {}: the folder {} does not exist", o.step.sections_dxf, parent.string())});
    }
  }
  auto design = load_tunnel_design(o.step.design);
  if (!design) return report(design.error());
  // Georeferencing: the CRS (--crs, else the design's crs:) and the control points' transform.
  std::string crs_wkt;
  const std::string crs_spec = o.crs.empty() ? design->crs : o.crs;
  if (!crs_spec.empty()) {
    auto wkt = tun::resolve_crs(crs_spec);
    if (!wkt) return report(Error{wkt.error().code, o.crs.empty() ? fmt::format("{}: crs: {}", o.step.design, wkt.error().message) : wkt.error().message});
    crs_wkt = *wkt;
  }
  std::optional<tun::Georeference> georef;
  if (!o.control.empty()) {
    auto g = tun::georeference_from_file(o.control, o.control_model);
    if (!g) return report(g.error());
    georef = std::move(*g);
  }
  if (o.stage != "all" && o.stage != "prepare" && o.stage != "tile" && o.stage != "merge" && o.stage != "count") {
    return report(Error{Errc::invalid_argument, fmt::format("--stage {}: expected all, prepare, tile, merge or count", o.stage)});
  }
  if (o.stage == "count") {  // the tiles of a fixed --tile-length, from the design alone (a Slurm array's size)
    if (!(o.tile_length > 0)) return report(Error{Errc::invalid_argument, "--stage count needs --tile-length"});
    const auto tiles = tun::planned_tile_count(*design, *params, o.tile_length);
    if (o.json) fmt::print("{}\n", nlohmann::json{{"stage", "count"}, {"tiles", tiles}}.dump());
    else fmt::print("{} tiles\n", tiles);
    return kExitOk;
  }
  if (o.stage != "all" && o.max_memory.empty() && o.tile_length == 0.0) {
    return report(Error{Errc::invalid_argument, fmt::format("--stage {} is a stage of a tiled run: give --tile-length or --max-memory", o.stage)});
  }
  if (o.tile >= 0 && o.stage != "tile") return report(Error{Errc::invalid_argument, "--tile K goes with --stage tile"});
  if ((o.stage == "all" || o.stage == "prepare") && o.clouds.empty()) {
    return report(Error{Errc::invalid_argument, "the cloud is required (only --stage tile and --stage merge do without it)"});
  }
  if (!o.max_memory.empty() || o.tile_length != 0.0 || o.clouds.size() > 1) {
    tun::TileOptions to;
    if (!o.max_memory.empty()) {
      auto bytes = tun::parse_memory_size(o.max_memory);
      if (!bytes) return report(bytes.error());
      to.max_memory_bytes = *bytes;
    }
    if (o.tile_length < 0.0 || (o.max_memory.empty() && !(o.tile_length > 0.0))) {
      return report(Error{Errc::invalid_argument, o.tile_length < 0.0 ? "--tile-length must be positive"
                                                                       : "several clouds need --max-memory or --tile-length (a tiled run)"});
    }
    if (o.format != "ply") return report(Error{Errc::invalid_argument, fmt::format("--format {} is not available in a tiled run (--max-memory, --tile-length)", o.format)});
    if (georef) return report(Error{Errc::invalid_argument, "--control is not available in a tiled run (--max-memory, --tile-length) yet"});
    to.tile_length_m = o.tile_length;
    to.keep_scratch = o.keep_tiles;
    const auto t0 = std::chrono::steady_clock::now();
    ProgressBar bar("tunnel", 100, !o.quiet && !o.json);
    const std::vector<std::filesystem::path> files(o.clouds.begin(), o.clouds.end());
    auto on_progress = [&](const processing::StageProgress& p) { bar.update(static_cast<std::size_t>(100 * p.fraction), p.stage); };
    // One stage of the run in this process (lithoscan batch runs them as separate tasks: docs/scale-out.md).
    if (o.stage == "prepare") {
      auto tiles = tun::tiled_prepare(*design, *params, files, o.out, to, on_progress);
      if (!tiles) return report(tiles.error());
      bar.finish();
      if (o.json) fmt::print("{}\n", nlohmann::json{{"stage", "prepare"}, {"tiles", *tiles}}.dump());
      else if (!o.quiet) fmt::print("prepared {} tiles in {}: run --stage tile --tile K for K = 0 to {}, then --stage merge\n", *tiles, o.out, *tiles - 1);
      return kExitOk;
    }
    if (o.stage == "tile") {
      if (o.tile < 0) return report(Error{Errc::invalid_argument, "--stage tile needs --tile K"});
      auto done = tun::tiled_tile(*design, *params, o.out, static_cast<std::size_t>(o.tile), on_progress);
      if (!done) return report(done.error());
      bar.finish();
      if (o.json) fmt::print("{}\n", nlohmann::json{{"stage", "tile"}, {"tile", o.tile}}.dump());
      else if (!o.quiet) fmt::print("tile {} done\n", o.tile);
      return kExitOk;
    }
    auto outputs = o.stage == "merge" ? tun::tiled_merge(*design, *params, o.out, to, on_progress)
                                      : tun::run_tiled(*design, *params, files, o.out, to, on_progress);
    if (!outputs) return report(outputs.error());
    bar.finish();
    if (!params->sections_dxf.empty()) {
      // (reads DIR/deviation.ply whole: for the longest tunnels, write the DXF on a machine with the memory)
      auto dxf = tun::write_sections_dxf(params->sections_dxf, *design, params->section_step_m, o.out);
      if (!dxf) return report(dxf.error());
      outputs->files.push_back(params->sections_dxf);
    }
    return print_tunnel_summary(*outputs, o.json, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  auto loaded = formats::read_point_cloud(o.cloud);
  if (!loaded) return report(loaded.error());
  if (loaded->cloud.empty()) {
    return report(Error{Errc::invalid_argument, loaded->points_in_file == 0
                                                    ? fmt::format("{}: the cloud has no points", o.cloud)
                                                    : fmt::format("{}: all {} points are NaN or infinite", o.cloud, loaded->points_in_file)});
  }
  if (loaded->dropped_non_finite > 0 && !o.quiet && !o.json) {
    fmt::print(stderr, "lithoscan: {} of {} points with NaN or infinite coordinates dropped\n", loaded->dropped_non_finite, loaded->points_in_file);
  }
  if (georef) georef->apply(loaded->cloud.points, params->workers);
  params->input = {{"file", o.cloud},
                   {"format", loaded->format},
                   {"points_in_file", loaded->points_in_file},
                   {"dropped_non_finite", loaded->dropped_non_finite},
                   {"unit", loaded->cloud.unit}};
  // Refuse what can be refused before the work starts: a truth file that does not belong to this
  // cloud, a cloud away from the design.
  if (!o.truth.empty()) {
    auto truth = tun::read_truth(o.truth);
    if (!truth) return report(truth.error());
    if (truth->label.size() != loaded->points_in_file || loaded->dropped_non_finite > 0) {
      return report(Error{Errc::invalid_argument, fmt::format("{}: the truth has {} points, the cloud {}: --truth must be the truth.ply of the "
                                                              "same scan", o.truth, truth->label.size(), loaded->points_in_file)});
    }
  }
  if (auto r = tun::check_on_design(*design, *params, loaded->cloud.points); !r) return report(r.error());
  const auto t0 = std::chrono::steady_clock::now();
  tun::TunnelConsumer consumer(std::move(*design), *params);
  // Feed the cloud in chunks, as sectors.
  const auto& cloud = loaded->cloud;
  ProgressBar bar("tunnel", cloud.size(), !o.quiet && !o.json);
  if (auto r = feed_cloud(consumer, cloud, std::size_t{1} << 17, [&](std::size_t fed) { bar.update(fed, "model filter"); }); !r) return report(r.error());
  auto outputs = consumer.finish(o.out, [&](const processing::StageProgress& p) { bar.update(cloud.size(), p.stage); });
  if (!outputs) return report(outputs.error());
  if (o.format != "ply") {
    // deviation.ply as LAS 1.4 (deviation, chainage_m and angle_deg as float extra bytes) and/or E57,
    // with the CRS.
    const auto ply_file = std::filesystem::path(o.out) / "deviation.ply";
    auto dev = formats::read_ply(ply_file);
    if (!dev) return report(dev.error());
    if (o.format == "las" || o.format == "all") {
      formats::LasWriteOptions lo;
      lo.comments = dev->comments;
      lo.crs_wkt = crs_wkt;
      const auto las_file = std::filesystem::path(o.out) / "deviation.las";
      if (auto w = formats::write_las(las_file, dev->vertices, lo); !w) return report(w.error());
      outputs->files.push_back(las_file);
    }
    if (o.format == "e57" || o.format == "all") {
      formats::E57WriteOptions eo;
      eo.name = "deviation";
      eo.coordinate_metadata = crs_wkt;
      const auto e57_file = std::filesystem::path(o.out) / "deviation.e57";
      if (auto w = formats::write_e57(e57_file, dev->vertices, eo); !w) return report(w.error());
      outputs->files.push_back(e57_file);
    }
  }
  if (georef || !crs_wkt.empty()) {
    // report.json with the georeference (transform, residuals per control point) and the CRS.
    if (georef) outputs->report["georeference"] = georef->to_json();
    outputs->report["crs"] = crs_wkt.empty() ? nlohmann::json(nullptr) : nlohmann::json{{"given", crs_spec}, {"wkt", crs_wkt}};
    if (auto w = write_file_atomic(std::filesystem::path(o.out) / "report.json", outputs->report.dump(2) + "\n"); !w) return report(w.error());
  }
  bar.finish();
  return print_tunnel_summary(*outputs, o.json, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
}

int print_tunnel_summary(const processing::Outputs& outputs, bool json, double wall) {
  const auto& r = outputs.report;
  if (json) {
    fmt::print("{}\n", r.dump(2));
    return kExitOk;
  }
  fmt::print("Tunnel: {} points, {} kept by the model filter, {} after the voxel filter", r["counts"]["input"].get<std::uint64_t>(),
             r["counts"]["model_filter_kept"].get<std::uint64_t>(), r["counts"]["voxel_filter_kept"].get<std::uint64_t>());
  if (r.contains("mesh")) fmt::print(", mesh of {} faces", r["mesh"]["faces"].get<std::uint64_t>());
  fmt::print(" ({:.1f} s)\n", wall);
  if (r.contains("deviation") && r["deviation"].contains("min_m")) {
    fmt::print("  deviation {:+.3f} to {:+.3f} m, mean {:+.3f} m; {} points beyond +{:.3f} m, {} beyond -{:.3f} m\n", r["deviation"]["min_m"].get<double>(),
               r["deviation"]["max_m"].get<double>(), r["deviation"]["mean_m"].get<double>(),
               r["deviation"]["beyond_allowable_over"].get<std::uint64_t>(), r["parameters"]["allowable_error_m"].get<double>(),
               r["deviation"]["beyond_allowable_under"].get<std::uint64_t>(), r["parameters"]["allowable_error_m"].get<double>());
    fmt::print("  volumes: over-break {:.2f} m3, under-break {:.2f} m3\n", r["volumes_m3"]["overbreak"].get<double>(),
               r["volumes_m3"]["underbreak"].get<double>());
  }
  if (r.contains("georeference")) {
    const auto& g = r["georeference"];
    fmt::print("  georeference: {} transform from {} control points, residual RMS {:.4f} m, max {:.4f} m\n", g.value("model", ""),
               g.value("points", std::size_t{0}), g.value("residual_rms_m", 0.0), g.value("residual_max_m", 0.0));
  }
  if (r.contains("truth")) {
    const auto& t = r["truth"];
    fmt::print("  truth: clutter removed {:.2f} %, wall kept {:.2f} %, deviation error RMS {:.4f} m\n", t["clutter_recall_pct"].get<double>(),
               t["wall_retention_pct"].get<double>(), t["deviation_error"]["rms_m"].get<double>());
  }
  print_files(outputs.files);
  return kExitOk;
}

const RegisterCommand registered_tunnel([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<TunnelOptions>();
  auto* cmd = app.add_subcommand("tunnel", "Over/under-excavation of a tunnel scan against its design: map, sections, coloured mesh");
  cmd->add_option("cloud", o->clouds, "The scan: PLY, PCD, LAS, LAZ, E57, XYZ, PTS or TXT (metres); several files with --max-memory");
  cmd->add_option("--out", o->out, "Output folder (created if missing)")->required();
  cmd->add_option("--truth", o->truth, "truth.ply of a simulated scan: adds clutter recall, wall retention and deviation error");
  // The step's own parameters: the same as a plan's {tunnel: {...}} (processing/runner/step_options.hpp).
  o->step.add_to(*cmd);
  cmd->get_option("--design")->required();
  cmd->add_option("--format", o->format,
                  "Per-point output: ply (deviation.ply), or las (deviation.las too, the deviation as extra bytes), e57 (deviation.e57), all")
      ->capture_default_str();
  cmd->add_option("--max-memory", o->max_memory, "Process by chainage tiles within this much memory (2G, 512M): any length of tunnel");
  cmd->add_option("--tile-length", o->tile_length, "Tiles of this owned chainage length (m) instead of a length from --max-memory");
  cmd->add_flag("--keep-tiles", o->keep_tiles, "Keep the tiles' spill files (DIR/.tiles)");
  cmd->add_option("--stage", o->stage, "A tiled run's stage in this process: all, or prepare, tile (with --tile K), merge (batch tasks); count prints the tiles of --tile-length")
      ->capture_default_str();
  cmd->add_option("--tile", o->tile, "--stage tile: the tile (0 to the count that prepare printed, minus 1)");
  cmd->add_option("--control", o->control, "Control points CSV (id,scan_x,scan_y,scan_z,x,y,z): the scan into the design's (survey) frame");
  cmd->add_option("--control-model", o->control_model, "Transform of the control points: rigid or similarity")->capture_default_str();
  cmd->add_option("--crs", o->crs, "Coordinate reference system of the outputs: EPSG:n or WKT (default: the design's crs:)");
  cmd->add_flag("--quiet", o->quiet, "No progress output");
  cmd->add_flag("--json", o->json, "Print report.json to stdout");
  cmd->callback([o, &exit_code] {
    if (!o->clouds.empty()) o->cloud = o->clouds.front();
    exit_code = run_tunnel(*o);
  });
});

}  // namespace
}  // namespace lithoscan::cli
