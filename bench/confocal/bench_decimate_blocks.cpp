// SPDX-License-Identifier: GPL-3.0-or-later
// The decimation (processing/mesh/decimate.hpp) on one full-resolution mesh.ply with chosen blocks and
// refusal limit (issue 23): where its time goes (the report's pass logs), its faces, the symmetric
// vertex Hausdorff distance to the full resolution, the manifold check and the peak memory of the
// process. Prints one JSON object; bench/confocal/run.sh (section `decimate`) compares the settings.
//
// Usage: bench_decimate_blocks --mesh DIR/mesh.ply --tolerance-um T [--blocks N] [--max-refusals K]
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/formats/ply.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/decimate.hpp"

using namespace lithoscan;
namespace pm = lithoscan::processing::mesh;

int main(int argc, char** argv) {
  std::string mesh_file;
  pm::DecimateParams p;
  p.tolerance = 0.0;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--mesh") mesh_file = v;
    else if (k == "--tolerance-um") p.tolerance = std::atof(v.c_str());
    else if (k == "--blocks") p.blocks = std::atoi(v.c_str());
    else if (k == "--max-refusals") p.max_refusals = std::atoi(v.c_str());
    else {
      fmt::print(stderr, "bench_decimate_blocks: unknown option {}\n", k);
      return 2;
    }
  }
  if (mesh_file.empty() || !(p.tolerance > 0)) {
    fmt::print(stderr, "usage: bench_decimate_blocks --mesh mesh.ply --tolerance-um T [--blocks N] [--max-refusals K]\n");
    return 2;
  }
  auto data = formats::read_ply(mesh_file);
  if (!data) {
    fmt::print(stderr, "bench_decimate_blocks: {}\n", data.error().message);
    return 2;
  }
  auto mesh_r = formats::to_mesh(std::move(*data));
  if (!mesh_r) {
    fmt::print(stderr, "bench_decimate_blocks: {}\n", mesh_r.error().message);
    return 2;
  }
  TriangleMesh m = std::move(*mesh_r);
  m.normals.clear();
  m.colors.clear();
  m.scalars.clear();
  rusage before{};
  getrusage(RUSAGE_SELF, &before);
  TriangleMesh full;
  const auto rep = pm::decimate(m, p, &full);
  rusage after{};
  getrusage(RUSAGE_SELF, &after);
  auto cpu = [](const rusage& r) { return static_cast<double>(r.ru_utime.tv_sec + r.ru_stime.tv_sec) + 1e-6 * static_cast<double>(r.ru_utime.tv_usec + r.ru_stime.tv_usec); };
  nlohmann::json out;
  out["mesh"] = mesh_file;
  out["blocks_asked"] = p.blocks;
  out["max_refusals"] = p.max_refusals;
  out["report"] = rep.to_json();
  out["cpu_seconds"] = cpu(after) - cpu(before);
  out["faces_full"] = full.faces.size();
  out["faces"] = m.faces.size();
  out["face_ratio"] = static_cast<double>(m.faces.size()) / static_cast<double>(std::max<std::size_t>(1, full.faces.size()));
  out["manifold"] = pm::check_manifold(m).to_json();
  out["boundary_edges_full"] = pm::measure_quality(full).edges.boundary;
  out["boundary_edges"] = pm::measure_quality(m).edges.boundary;
  out["hausdorff"] = pm::hausdorff(full, m).to_json();
  out["peak_rss_mb"] = static_cast<double>(after.ru_maxrss) / 1024.0;
  fmt::print("{}\n", out.dump(2));
  return 0;
}
