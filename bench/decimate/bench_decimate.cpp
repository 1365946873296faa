// SPDX-License-Identifier: GPL-3.0-or-later
// The bounded quadric edge collapse (processing/mesh/decimate.hpp) beside CGAL's edge collapse with
// Lindstrom-Turk cost and placement, on the same full-resolution mesh (a `lithoscan reconstruct
// --full-resolution` mesh.ply): time (median of --reps), faces kept (CGAL stops at ours), the symmetric
// vertex Hausdorff distance to the full resolution, the manifold check, and GE (paper 000 eq. 15) with the
// other metrics against the simulator's truth.json. Prints one JSON object (BENCHMARKS.md, "Decimation").
//
// Usage: bench_decimate --mesh DIR/mesh.ply --truth STACK/truth.json --tolerance-um T [--reps N] [--cgal-reps N]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/formats/ply.hpp"
#include "lithoscan/models/pore_model.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/decimate.hpp"
#include "lithoscan/processing/metrics.hpp"
#include "peer_cgal.hpp"

using namespace lithoscan;
namespace pm = lithoscan::processing::mesh;
using Clock = std::chrono::steady_clock;

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : (v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]));
}

nlohmann::json describe(const TriangleMesh& full, const TriangleMesh& m, const PoreModel* truth) {
  nlohmann::json j;
  j["faces"] = m.faces.size();
  j["vertices"] = m.vertices.size();
  j["hausdorff"] = pm::hausdorff(full, m).to_json();
  j["manifold"] = pm::check_manifold(m).to_json();
  const auto q = pm::measure_quality(m);
  j["boundary_edges"] = q.edges.boundary;
  j["min_angle_deg"] = q.min_angle_deg;
  j["mean_min_angle_deg"] = q.mean_min_angle_deg;
  if (truth) {
    const auto mt = processing::metrics::evaluate(m, *truth);
    j["GE_um"] = mt.ge_um;
    j["metrics"] = mt.to_json();
  }
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  std::string mesh_file, truth_file;
  double tol = 0.0;
  int reps = 3, cgal_reps = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--mesh") mesh_file = v;
    else if (k == "--truth") truth_file = v;
    else if (k == "--tolerance-um") tol = std::atof(v.c_str());
    else if (k == "--reps") reps = std::max(1, std::atoi(v.c_str()));
    else if (k == "--cgal-reps") cgal_reps = std::max(1, std::atoi(v.c_str()));
    else {
      fmt::print(stderr, "bench_decimate: unknown option {}\n", k);
      return 2;
    }
  }
  if (mesh_file.empty() || !(tol > 0)) {
    fmt::print(stderr, "usage: bench_decimate --mesh mesh.ply --tolerance-um T [--truth truth.json] [--reps N] [--cgal-reps N]\n");
    return 2;
  }
  auto data = formats::read_ply(mesh_file);
  if (!data) {
    fmt::print(stderr, "bench_decimate: {}\n", data.error().message);
    return 2;
  }
  auto full_r = formats::to_mesh(std::move(*data));
  if (!full_r) {
    fmt::print(stderr, "bench_decimate: {}\n", full_r.error().message);
    return 2;
  }
  TriangleMesh full = std::move(*full_r);
  full.normals.clear();
  full.colors.clear();
  full.scalars.clear();
  std::optional<PoreModel> truth;
  if (!truth_file.empty()) {
    auto t = PoreModel::load_json(truth_file);
    if (!t) {
      fmt::print(stderr, "bench_decimate: {}\n", t.error().message);
      return 2;
    }
    truth = std::move(*t);
  }
  nlohmann::json out;
  out["mesh"] = mesh_file;
  out["tolerance_um"] = tol;
  out["full"] = {{"faces", full.faces.size()}, {"vertices", full.vertices.size()}};
  if (truth) out["full"]["GE_um"] = processing::metrics::evaluate(full, *truth).ge_um;

  // Ours.
  std::vector<double> times;
  TriangleMesh ours;
  pm::DecimateReport rep;
  for (int r = 0; r < reps; ++r) {
    TriangleMesh m = full;
    const auto t0 = Clock::now();
    rep = pm::decimate(m, {.tolerance = tol});
    times.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
    ours = std::move(m);
  }
  out["ours"] = describe(full, ours, truth ? &*truth : nullptr);
  out["ours"]["seconds_median"] = median(times);
  out["ours"]["seconds"] = times;
  out["ours"]["report"] = rep.to_json();

  // CGAL, stopped at the same face count.
  times.clear();
  bench::CgalDecimation cg;
  for (int r = 0; r < cgal_reps; ++r) {
    cg = bench::cgal_edge_collapse(full, ours.faces.size());
    times.push_back(cg.seconds);
  }
  out["cgal"] = describe(full, cg.mesh, truth ? &*truth : nullptr);
  out["cgal"]["method"] = "CGAL Surface_mesh_simplification::edge_collapse, LindstromTurk_cost + LindstromTurk_placement, Count_stop_predicate, border edges constrained";
  out["cgal"]["seconds_median"] = median(times);
  out["cgal"]["seconds"] = times;
  out["cgal"]["convert_seconds"] = cg.convert_seconds;
  out["speed_ratio_cgal_over_ours"] = out["cgal"]["seconds_median"].get<double>() / std::max(1e-9, out["ours"]["seconds_median"].get<double>());
  fmt::print("{}\n", out.dump(2));
  return 0;
}
