// SPDX-License-Identifier: GPL-3.0-or-later
// bench_traces_slope: the trace pipeline on simulated rock slopes, scored against the scene's ground truth.
// Sweeps a SlopeScene from one station, runs extract_traces() with texture + normal maps and the
// geometry-only variant beside it, and prints (or writes as JSON) recall per trace kind within the
// tolerance, precision, control-point errors, per-stage times and peak memory. BENCHMARKS.md quotes it.
//
//   bench_traces_slope --width 20 --height 10 --step 0.03 --seeds 1,2,3 [--out DIR] [--json FILE]
#include <cstdio>
#include <fstream>
#include <sstream>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/log.hpp"
#include "lithoscan/core/memory.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/png.hpp"
#include "lithoscan/processing/traces/traces.hpp"
#include "slope_scene.hpp"

using namespace lithoscan;
namespace tr = lithoscan::processing::traces;

namespace {

// The detected chains (red: normal, blue: texture) with the ground truth drawn over them in green
// (planar unwraps only): a picture of what recall and precision count.
void write_overlay(const tr::TraceResult& r, const sim::SlopeScene& s, const std::filesystem::path& file) {
  const int W = r.raster.width, H = r.raster.height;
  std::vector<std::uint8_t> rgb(static_cast<std::size_t>(W) * H * 3, 0);
  auto put = [&](int x, int y, std::uint8_t cr, std::uint8_t cg, std::uint8_t cb) {
    if (x < 0 || y < 0 || x >= W || y >= H) return;
    auto* p = &rgb[(static_cast<std::size_t>(y) * W + x) * 3];
    p[0] = cr, p[1] = cg, p[2] = cb;
  };
  for (const auto& c : r.fusion.normal)
    for (const auto& p : c) put(p[0], p[1], 230, 30, 30);
  for (const auto& c : r.fusion.texture_kept)
    for (const auto& p : c) put(p[0], p[1], 30, 120, 255);
  // Detected pixels dilated by the tolerance: truth inside is drawn green, outside magenta.
  const int rad = static_cast<int>(std::ceil(0.03 / r.raster.pixel_m));
  std::vector<std::uint8_t> near(static_cast<std::size_t>(W) * H, 0);
  for (const auto* set : {&r.fusion.normal, &r.fusion.texture_kept})
    for (const auto& c : *set)
      for (const auto& p : c)
        for (int j = -rad; j <= rad; ++j)
          for (int i = -rad; i <= rad; ++i) {
            const int x = p[0] + i, y = p[1] + j;
            if (x >= 0 && y >= 0 && x < W && y < H && i * i + j * j <= rad * rad) near[static_cast<std::size_t>(y) * W + x] = 1;
          }
  const auto& f = r.mesh.frame;
  for (const auto& t : s.truth_traces()) {
    for (std::size_t i = 1; i < t.points.size(); ++i) {
      const Eigen::Vector3d a = t.points[i - 1] - f.origin, b = t.points[i] - f.origin;
      const int n = static_cast<int>((b - a).norm() / (0.5 * r.raster.pixel_m)) + 1;
      for (int k = 0; k <= n; ++k) {
        const Eigen::Vector3d q = a + (b - a) * (static_cast<double>(k) / n);
        const Eigen::Vector2d px = tr::uv_to_pixel(r.raster, Eigen::Vector2d(q.dot(f.e1), q.dot(f.e2)));
        const int x = static_cast<int>(px.x()), y = static_cast<int>(px.y());
        if (x < 0 || y < 0 || x >= W || y >= H) continue;
        if (near[static_cast<std::size_t>(y) * W + x]) put(x, y, 40, 220, 60);
        else put(x, y, 255, 0, 255);
      }
    }
  }
  (void)formats::write_png(file, rgb, static_cast<std::uint32_t>(W), static_cast<std::uint32_t>(H), 3);
}

std::vector<std::vector<Eigen::Vector3d>> truth_of(const sim::SlopeScene& s, bool creases) {
  std::vector<std::vector<Eigen::Vector3d>> out;
  for (const auto& t : s.truth_traces()) {
    const bool crease = t.kind != sim::TruthTrace::Kind::colour;
    if (crease == creases) out.push_back(t.points);
  }
  return out;
}

nlohmann::json score(const tr::TraceResult& r, const sim::SlopeScene& s, double tol) {
  std::vector<std::vector<Eigen::Vector3d>> det;
  for (const auto& t : r.traces) det.push_back(t.points);
  auto all = truth_of(s, true);
  const auto colour = truth_of(s, false);
  const auto crease = tr::compare_traces(det, all, tol);
  const auto col = tr::compare_traces(det, colour, tol);
  all.insert(all.end(), colour.begin(), colour.end());
  const auto prec = tr::compare_traces(det, all, tol);
  nlohmann::json j;
  j["recall_crease"] = crease.recall();
  j["recall_colour"] = col.recall();
  j["precision"] = prec.precision();
  j["detected_length_m"] = prec.detected_length_m;
  j["truth_crease_m"] = crease.reference_length_m;
  j["truth_colour_m"] = col.reference_length_m;
  j["traces"] = r.traces.size();
  j["f_per_m"] = r.density.f_per_m;
  double worst = 0, sum2 = 0;
  int n = 0;
  for (const auto& c : r.control) {
    if (!std::isfinite(c.error_m)) continue;
    worst = std::max(worst, c.error_m);
    sum2 += c.error_m * c.error_m;
    ++n;
  }
  j["control_rms_m"] = n ? std::sqrt(sum2 / n) : 0.0;
  j["control_worst_m"] = worst;
  nlohmann::json t = nlohmann::json::object();
  double total = 0;
  for (const auto& [k, v] : r.timings_s) {
    t[k] = v;
    total += v;
  }
  t["total"] = total;
  j["timings_s"] = t;
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  log::init_from_environment();
  CLI::App app{"trace extraction on simulated rock slopes, scored against the ground truth"};
  double width = 20, height = 10, step = 0.03, range = 20, noise = 0.002, tol = 0.03, block = 3.0, trace_width = 0.02;
  std::string seeds_text = "1";
  std::string out_dir, json_file;
  int image_size = 4096;
  bool no_geometry_only = false, detail = false;
  tr::TraceParams params;
  app.add_option("--width", width, "face width (m)")->capture_default_str();
  app.add_option("--height", height, "face height (m)")->capture_default_str();
  app.add_option("--block", block, "block size (m)")->capture_default_str();
  app.add_option("--trace-width", trace_width, "colour trace width (m)")->capture_default_str();
  app.add_option("--step", step, "angular step of the sweep (deg)")->capture_default_str();
  app.add_option("--range", range, "station distance from the face (m)")->capture_default_str();
  app.add_option("--noise", noise, "range noise (m, 1 sigma)")->capture_default_str();
  app.add_option("--tolerance", tol, "match tolerance (m)")->capture_default_str();
  app.add_option("--seeds", seeds_text, "scene seeds, comma separated")->capture_default_str();
  app.add_option("--image-size", image_size)->capture_default_str();
  app.add_option("--canny-low", params.texture_edges.low)->capture_default_str();
  app.add_option("--normal-low", params.normal_edges.low)->capture_default_str();
  app.add_option("--min-trace-length", params.min_trace_length_m)->capture_default_str();
  app.add_option("--rgf-iterations", params.rgf.iterations)->capture_default_str();
  app.add_option("--border", params.texture_edges.border_px)->capture_default_str();
  bool smooth = false;
  app.add_flag("--smooth-normals", smooth);
  app.add_option("--close", params.texture_edges.close_px)->capture_default_str();
  app.add_option("--out", out_dir, "write the outputs of the first seed here");
  app.add_option("--json", json_file, "write the scores as JSON");
  app.add_flag("--no-geometry-only", no_geometry_only, "skip the geometry-only variant");
  app.add_flag("--detail", detail, "print the recall of every truth trace");
  CLI11_PARSE(app, argc, argv);
  params.texture_edges.high = 2 * params.texture_edges.low;
  params.normal_edges.high = 2 * params.normal_edges.low;
  params.raster.image_size = image_size;
  params.raster.flat_normals = !smooth;
  params.normal_edges.border_px = params.texture_edges.border_px;
  params.normal_edges.close_px = params.texture_edges.close_px;

  std::vector<std::uint64_t> seeds;
  {
    std::stringstream ss(seeds_text);
    for (std::string s; std::getline(ss, s, ',');) seeds.push_back(std::stoull(s));
  }
  nlohmann::json runs = nlohmann::json::array();
  for (std::size_t si = 0; si < seeds.size(); ++si) {
    sim::SlopeParams sp;
    sp.seed = seeds[si];
    sp.width_m = width;
    sp.height_m = height;
    sp.block_size_m = block;
    sp.trace_width_m = trace_width;
    sp.centre = Eigen::Vector3d(662610.0, 5103320.0, 520.0);  // georeferenced, like real surveys
    auto scene = sim::SlopeScene::create(sp);
    if (!scene) {
      fmt::print(stderr, "{}\n", scene.error().describe());
      return 1;
    }
    sim::SweepParams sw;
    sw.station = sp.centre + range * (*scene)->face_normal();
    sw.station.z() += 1.5;
    sw.step_deg = step;
    sw.range_noise_m = noise;
    sw.seed = seeds[si];
    const PointCloud cloud = (*scene)->sweep(sw);
    // Control points: six surface points spread over the face.
    tr::TraceParams p = params;
    for (int k = 0; k < 6; ++k) {
      const double u = (-0.4 + 0.16 * k) * width, v = ((k % 2) ? 0.25 : -0.25) * height;
      p.control_points.push_back({fmt::format("Pt{}", k + 1), (*scene)->surface_at(u, v).position});
    }
    nlohmann::json run;
    run["seed"] = seeds[si];
    run["points"] = cloud.size();
    auto full = tr::extract_traces(cloud, p);
    if (!full) {
      fmt::print(stderr, "{}\n", full.error().describe());
      return 1;
    }
    run["texture+normal"] = score(*full, **scene, tol);
    if (detail) {
      std::vector<std::vector<Eigen::Vector3d>> det;
      for (const auto& t : full->traces) det.push_back(t.points);
      for (std::size_t i = 0; i < (*scene)->truth_traces().size(); ++i) {
        const auto& t = (*scene)->truth_traces()[i];
        const auto a = tr::compare_traces(det, {t.points}, tol);
        const auto& fr = full->mesh.frame;
        auto pix = [&](const Eigen::Vector3d& q) {
          const Eigen::Vector3d l = q - fr.origin;
          return tr::uv_to_pixel(full->raster, Eigen::Vector2d(l.dot(fr.e1), l.dot(fr.e2)));
        };
        const auto pa = pix(t.points.front()), pb = pix(t.points.back());
        fmt::print("truth {:3d} {:6s} dihedral {:5.1f} length {:5.2f} recall {:.2f} px ({:.0f},{:.0f})-({:.0f},{:.0f})\n", i,
                   sim::kind_name(t.kind), t.dihedral_deg, t.length(), a.recall(), pa.x(), pa.y(), pb.x(), pb.y());
      }
    }
    run["peak_rss_mb"] = static_cast<double>(lithoscan::peak_rss_bytes()) / 1048576.0;
    if (si == 0 && !out_dir.empty()) {
      auto f = tr::write_trace_outputs(*full, cloud, out_dir);
      if (!f) fmt::print(stderr, "{}\n", f.error().describe());
      (void)(*scene)->export_truth(out_dir);
      (void)formats::write_ply(std::filesystem::path(out_dir) / "cloud.ply", cloud);
      for (const auto& [name, m] : {std::pair{"debug-texture-fused.png", &full->texture_msedge.fused},
                                    std::pair{"debug-texture-thinned.png", &full->texture_msedge.thinned},
                                    std::pair{"debug-normal-fused.png", &full->normal_msedge.fused}}) {
        if (!m->empty()) (void)formats::write_png(std::filesystem::path(out_dir) / name, m->data, static_cast<std::uint32_t>(m->width),
                                                  static_cast<std::uint32_t>(m->height), 1);
      }
      if (full->uv.method == "planar") write_overlay(*full, **scene, std::filesystem::path(out_dir) / "truth-overlay.png");
    }
    if (!no_geometry_only) {
      p.geometry_only = true;
      auto geo = tr::extract_traces(cloud, p);
      if (!geo) {
        fmt::print(stderr, "{}\n", geo.error().describe());
        return 1;
      }
      run["geometry-only"] = score(*geo, **scene, tol);
    }
    fmt::print("{}\n", run.dump());
    std::fflush(stdout);
    runs.push_back(run);
  }
  if (!json_file.empty()) std::ofstream(json_file) << runs.dump(2) << "\n";
  return 0;
}
