// SPDX-License-Identifier: GPL-3.0-or-later
// bench_tunnel: the tunnel stages of paper 001 beside their peers, on the same points in the same run.
//   voxel filters   ours (improved, the paper's) vs pcl::VoxelGrid (centroids) vs pcl::UniformSampling:
//                   count, time, distance of the output to the true excavated surface (the simulator's)
//   reconstruction  ours (alpha surface) vs pcl::ConcaveHull vs CGAL::Fixed_alpha_shape_3, same alpha,
//                   same points: time, faces, manifold checks, agreement with the exact alpha complex
//   optimisation    time and face quality before and after
// Input: a run folder of `lithoscan scan --profile P` and P itself (to rebuild the scene's truth).
// Prints a Markdown table and writes JSON (--json). Times are medians of --reps runs.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"
#include "lithoscan/processing/tunnel/surface.hpp"
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"
#include "peers.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::tunnel;
using Clock = std::chrono::steady_clock;

namespace {

double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

struct Fidelity {
  double rms = 0, p99 = 0;
};

// Distance of points to the true excavated surface (the scene's wall), clutter left out.
Fidelity fidelity(const sim::TunnelScene& scene, const std::vector<Eigen::Vector3d>& pts) {
  std::vector<float> a;
  double sum2 = 0;
  for (const auto& p : pts) {
    const double d = scene.wall_offset(p);
    if (std::fabs(d) > 0.1) continue;  // residual clutter or the floor corners
    sum2 += d * d;
    a.push_back(static_cast<float>(std::fabs(d)));
  }
  return {a.empty() ? 0.0 : std::sqrt(sum2 / static_cast<double>(a.size())), percentile(a, 99.0)};
}

TriangleMesh to_mesh(const bench::PeerMesh& m) {
  TriangleMesh t;
  t.vertices = m.vertices;
  t.faces = m.faces;
  return t;
}

int usage() {
  std::fprintf(stderr, "usage: bench_tunnel --scan RUN_FOLDER --profile PROFILE.yaml [--reps N] [--alpha A] [--voxel M] [--json FILE] "
                       "[--skip-pcl-hull]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::string scan_dir, profile_file, json_file;
  int reps = 3;
  double alpha = 0.2, voxel = 0.1;
  bool skip_pcl_hull = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string { return i + 1 < argc ? argv[++i] : ""; };
    if (a == "--scan") scan_dir = next();
    else if (a == "--profile") profile_file = next();
    else if (a == "--json") json_file = next();
    else if (a == "--reps") reps = std::max(1, std::atoi(next().c_str()));
    else if (a == "--alpha") alpha = std::atof(next().c_str());
    else if (a == "--voxel") voxel = std::atof(next().c_str());
    else if (a == "--skip-pcl-hull") skip_pcl_hull = true;
    else return usage();
  }
  if (scan_dir.empty() || profile_file.empty()) return usage();
  const std::filesystem::path dir(scan_dir);
  auto design = load_tunnel_design(dir / "design.yaml");
  auto scan = formats::read_point_cloud(dir / "scan.ply");
  auto profile = load_config_file(profile_file);
  if (!design || !scan || !profile) {
    std::fprintf(stderr, "bench_tunnel: cannot read the scan folder or the profile\n");
    return 1;
  }
  auto section = profile->child("backends")->child("sim-laser-scanner");
  auto seed = section->get<std::int64_t>("seed");
  auto params = sim::parse_tunnel_scene(*section->child("scene"), static_cast<std::uint64_t>(*seed));
  if (!params) {
    std::fprintf(stderr, "bench_tunnel: %s\n", params.error().message.c_str());
    return 1;
  }
  const sim::TunnelScene scene(*params);
  nlohmann::json out;
  out["input"] = {{"scan", scan_dir}, {"points", scan->cloud.size()}, {"reps", reps}, {"alpha_m", alpha}, {"voxel_m", voxel}};

  // Model filter: the points every later stage sees.
  std::vector<LocatedPoint> loc;
  std::vector<FilterReason> why;
  std::vector<double> t_filter;
  ModelFilterCounts counts;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = Clock::now();
    counts = model_filter(*design, scan->cloud.points, 1.5 * design->allowable_error_m, loc, why);
    t_filter.push_back(since(t0));
  }
  std::vector<Eigen::Vector3d> kept;
  std::vector<LocatedPoint> kept_loc;
  for (std::size_t i = 0; i < why.size(); ++i) {
    if (why[i] == FilterReason::kept) {
      kept.push_back(scan->cloud.points[i]);
      kept_loc.push_back(loc[i]);
    }
  }
  out["model_filter"] = {{"input", counts.input}, {"kept", counts.kept}, {"median_s", median(t_filter)}};
  fmt::print("model filter: {} -> {} points, {:.3f} s (median of {})\n", counts.input, counts.kept, median(t_filter), reps);
  const auto raw = fidelity(scene, kept);

  // Voxel filters.
  std::vector<double> t_ours, t_origin, t_grid, t_us;
  VoxelResult ours, ours_origin;
  std::vector<Eigen::Vector3d> grid, us;
  for (int r = 0; r < reps; ++r) {
    auto t0 = Clock::now();
    ours = improved_voxel_filter(kept, voxel, VoxelAnchor::bounding_box);
    t_ours.push_back(since(t0));
    t0 = Clock::now();
    ours_origin = improved_voxel_filter(kept, voxel, VoxelAnchor::origin);
    t_origin.push_back(since(t0));
    double s = 0;
    grid = bench::pcl_voxel_grid(kept, voxel, s);
    t_grid.push_back(s);
    us = bench::pcl_uniform_sampling(kept, voxel, s);
    t_us.push_back(s);
  }
  std::vector<Eigen::Vector3d> ours_pts;
  for (auto i : ours.kept) ours_pts.push_back(kept[i]);
  std::vector<Eigen::Vector3d> origin_pts;
  for (auto i : ours_origin.kept) origin_pts.push_back(kept[i]);
  struct VRow {
    const char* name;
    std::size_t count;
    double seconds;
    Fidelity f;
    bool originals;
  };
  const VRow vrows[] = {{"input (model filter output)", kept.size(), 0.0, raw, true},
                        {"ours: improved voxel (paper, bbox anchor)", ours_pts.size(), median(t_ours), fidelity(scene, ours_pts), true},
                        {"ours: improved voxel (origin anchor)", origin_pts.size(), median(t_origin), fidelity(scene, origin_pts), true},
                        {"pcl::VoxelGrid (centroids)", grid.size(), median(t_grid), fidelity(scene, grid), false},
                        {"pcl::UniformSampling", us.size(), median(t_us), fidelity(scene, us), true}};
  fmt::print("\n| voxel filter ({:g} m) | points | median s | RMS to true surface mm | p99 mm | original points |\n|---|---|---|---|---|---|\n", voxel);
  nlohmann::json vj = nlohmann::json::array();
  for (const auto& v : vrows) {
    fmt::print("| {} | {} | {:.3f} | {:.2f} | {:.2f} | {} |\n", v.name, v.count, v.seconds, 1000 * v.f.rms, 1000 * v.f.p99, v.originals ? "yes" : "no");
    vj.push_back({{"filter", v.name}, {"points", v.count}, {"median_s", v.seconds}, {"rms_to_surface_m", v.f.rms}, {"p99_to_surface_m", v.f.p99},
                  {"original_points", v.originals}});
  }
  out["voxel"] = vj;
  fmt::print("ours / pcl::VoxelGrid time: {:.2f}\n", median(t_ours) / std::max(1e-9, median(t_grid)));

  // Reconstruction on our voxel sample.
  std::vector<float> s(ours.kept.size()), u(ours.kept.size()), d(ours.kept.size());
  for (std::size_t k = 0; k < ours.kept.size(); ++k) {
    s[k] = kept_loc[ours.kept[k]].s;
    u[k] = kept_loc[ours.kept[k]].u;
    d[k] = kept_loc[ours.kept[k]].deviation;
  }
  SurfaceInput in{ours_pts, s, u, d, &*design, nullptr};
  SurfaceParams plain;
  plain.alpha_m = alpha;
  plain.optimize = false;
  SurfaceParams opt = plain;
  opt.optimize = true;
  std::vector<double> t_alpha, t_opt, t_cgal, t_pcl;
  SurfaceResult alpha_mesh, opt_mesh;
  bench::PeerMesh cgal, pcl;
  for (int r = 0; r < reps; ++r) {
    auto t0 = Clock::now();
    alpha_mesh = reconstruct_surface(in, plain);
    t_alpha.push_back(since(t0));
    opt_mesh = reconstruct_surface(in, opt);
    t_opt.push_back(opt_mesh.optimize_s);
    cgal = bench::cgal_fixed_alpha_shape(ours_pts, alpha, r == 0);
    if (r > 0) cgal.complex_facets.clear();
    t_cgal.push_back(cgal.seconds);
  }
  if (!skip_pcl_hull) {
    for (int r = 0; r < std::min(reps, 3); ++r) {
      pcl = bench::pcl_concave_hull(ours_pts, alpha);
      t_pcl.push_back(pcl.seconds);
    }
  }
  // Agreement: our faces that are facets of CGAL's alpha complex (the exact 3D construction).
  const auto complex = bench::cgal_fixed_alpha_shape(ours_pts, alpha, true).complex_facets;
  std::size_t agree = 0;
  for (const auto& f : alpha_mesh.mesh.faces) {
    std::array<std::uint32_t, 3> t{static_cast<std::uint32_t>(alpha_mesh.source[f[0]]), static_cast<std::uint32_t>(alpha_mesh.source[f[1]]),
                                   static_cast<std::uint32_t>(alpha_mesh.source[f[2]])};
    std::sort(t.begin(), t.end());
    agree += std::binary_search(complex.begin(), complex.end(), t) ? 1 : 0;
  }
  struct MRow {
    std::string name;
    double seconds;
    TriangleMesh mesh;
    std::uint64_t interior = 0;
  };
  std::vector<MRow> mrows;
  mrows.push_back({"ours: alpha surface", median(t_alpha), alpha_mesh.mesh, 0});
  mrows.push_back({"ours: alpha surface + optimisation", median(t_alpha) + median(t_opt), opt_mesh.mesh, 0});
  mrows.push_back({"CGAL::Fixed_alpha_shape_3 (regular + singular facets)", median(t_cgal), to_mesh(cgal), cgal.interior_facets});
  if (!skip_pcl_hull) mrows.push_back({"pcl::ConcaveHull", median(t_pcl), to_mesh(pcl), 0});
  fmt::print("\n| reconstruction (alpha {:g} m, {} points) | median s | faces | non-manifold edges | non-manifold vertices | "
             "inconsistent edges | boundary edges | radius ratio mean | faces < 20 deg % |\n|---|---|---|---|---|---|---|---|---|\n",
             alpha, ours_pts.size());
  nlohmann::json mj = nlohmann::json::array();
  for (const auto& m : mrows) {
    const auto mr = processing::mesh::check_manifold(m.mesh);
    const auto q = processing::mesh::measure_quality(m.mesh, nullptr, {.distribution = true});
    fmt::print("| {} | {:.3f} | {} | {} | {} | {} | {} | {:.3f} | {:.1f} |\n", m.name, m.seconds, m.mesh.faces.size(), mr.non_manifold_edges,
               mr.non_manifold_vertices, mr.inconsistent_edges, mr.boundary_edges, q.radius_ratio_mean, 100.0 * q.share_min_angle_below_20);
    mj.push_back({{"method", m.name}, {"median_s", m.seconds}, {"manifold", mr.to_json()}, {"quality", q.to_json()},
                  {"interior_facets", m.interior}});
  }
  out["reconstruction"] = mj;
  out["agreement"] = {{"our_faces_in_cgal_alpha_complex", agree}, {"our_faces", alpha_mesh.mesh.faces.size()},
                      {"fraction", alpha_mesh.mesh.faces.empty() ? 0.0 : static_cast<double>(agree) / static_cast<double>(alpha_mesh.mesh.faces.size())}};
  out["optimisation"] = {{"median_s", median(t_opt)}, {"holes_filled", opt_mesh.holes_filled}, {"inserted_points", opt_mesh.inserted_points},
                         {"faces_before", alpha_mesh.mesh.faces.size()}, {"faces_after", opt_mesh.mesh.faces.size()}};
  fmt::print("\nour faces that are facets of CGAL's alpha complex: {} of {} ({:.1f} %)\n", agree, alpha_mesh.mesh.faces.size(),
             100.0 * out["agreement"]["fraction"].get<double>());
  fmt::print("CGAL / ours time: {:.1f}x", median(t_cgal) / std::max(1e-9, median(t_alpha)));
  if (!skip_pcl_hull) fmt::print(", pcl::ConcaveHull / ours: {:.1f}x", median(t_pcl) / std::max(1e-9, median(t_alpha)));
  fmt::print("\noptimisation: {:.3f} s, {} holes filled, {} points inserted\n", median(t_opt), opt_mesh.holes_filled, opt_mesh.inserted_points);
  if (!json_file.empty()) {
    if (auto r = write_file_atomic(json_file, out.dump(2) + "\n"); !r) std::fprintf(stderr, "bench_tunnel: %s\n", r.error().message.c_str());
  }
  return 0;
}
