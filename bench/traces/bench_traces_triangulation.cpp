// SPDX-License-Identifier: GPL-3.0-or-later
// bench_traces_triangulation: stage 1 of trace extraction, ours (2.5D Delaunay on the best-fit plane,
// CGAL) beside the alternative, PCL's greedy projection triangulation (with the normals it
// needs), on the same simulated slope cloud in the same run: time, faces, points left out, boundary
// edges (holes and outline), non-manifold edges. Prints one JSON line per method.
//
//   bench_traces_triangulation --width 20 --height 10 --step 0.04 --reps 3
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <map>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <pcl/common/io.h>
#include <pcl/features/normal_3d_omp.h>
#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_types.h>
#include <pcl/surface/gp3.h>

#include "lithoscan/processing/traces/stages.hpp"
#include "slope_scene.hpp"

using namespace lithoscan;
namespace tr = lithoscan::processing::traces;

namespace {

struct MeshStats {
  std::size_t faces = 0, vertices_used = 0, boundary_edges = 0, nonmanifold_edges = 0;
};

MeshStats stats(const std::vector<std::array<std::uint32_t, 3>>& faces, std::size_t points) {
  MeshStats s;
  s.faces = faces.size();
  std::map<std::pair<std::uint32_t, std::uint32_t>, int> edges;
  std::vector<char> used(points, 0);
  for (const auto& f : faces) {
    for (int k = 0; k < 3; ++k) {
      std::uint32_t a = f[static_cast<std::size_t>(k)], b = f[static_cast<std::size_t>((k + 1) % 3)];
      used[a] = 1;
      if (a > b) std::swap(a, b);
      ++edges[{a, b}];
    }
  }
  s.vertices_used = static_cast<std::size_t>(std::count(used.begin(), used.end(), 1));
  for (const auto& [e, n] : edges) {
    if (n == 1) ++s.boundary_edges;
    if (n > 2) ++s.nonmanifold_edges;
  }
  return s;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"2.5D Delaunay (ours) beside PCL greedy projection triangulation on a simulated slope"};
  double width = 20, height = 10, step = 0.04, range = 22;
  int reps = 3;
  app.add_option("--width", width)->capture_default_str();
  app.add_option("--height", height)->capture_default_str();
  app.add_option("--step", step, "sweep step (deg)")->capture_default_str();
  app.add_option("--range", range)->capture_default_str();
  app.add_option("--reps", reps)->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  sim::SlopeParams sp;
  sp.width_m = width;
  sp.height_m = height;
  sp.trace_width_m = 0.03;
  sp.centre = Eigen::Vector3d(662610.0, 5103320.0, 520.0);
  auto scene = sim::SlopeScene::create(sp);
  if (!scene) return 1;
  sim::SweepParams sw;
  sw.station = sp.centre + range * (*scene)->face_normal() + Eigen::Vector3d(0, 0, 1.5);
  sw.step_deg = step;
  sw.range_noise_m = 0.002;
  const PointCloud cloud = (*scene)->sweep(sw);

  // Ours.
  std::vector<double> t_ours;
  tr::WorkMesh mesh;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    auto m = tr::triangulate_cloud(cloud, {});
    t_ours.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    if (!m) return 1;
    mesh = std::move(*m);
  }
  const MeshStats ours = stats(mesh.faces, cloud.size());
  std::printf("%s\n", nlohmann::json{{"method", "ours: 2.5D Delaunay on the best-fit plane (CGAL), edge limit 6 x median"},
                                     {"points", cloud.size()},
                                     {"median_s", median(t_ours)},
                                     {"faces", ours.faces},
                                     {"points_used", ours.vertices_used},
                                     {"boundary_edges", ours.boundary_edges},
                                     {"nonmanifold_edges", ours.nonmanifold_edges}}
                          .dump()
                          .c_str());
  std::fflush(stdout);

  // PCL: normals (k = 20, the same local frame origin), then greedy projection with the usual settings
  // (mu 2.5, search radius 6 x the median edge so that it sees as far as our edge limit).
  pcl::PointCloud<pcl::PointXYZ>::Ptr xyz(new pcl::PointCloud<pcl::PointXYZ>);
  for (const auto& p : cloud.points) {
    const Eigen::Vector3d q = p - mesh.frame.origin;
    xyz->push_back(pcl::PointXYZ(static_cast<float>(q.x()), static_cast<float>(q.y()), static_cast<float>(q.z())));
  }
  std::vector<double> t_pcl, t_normals;
  pcl::PolygonMesh triangles;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    pcl::NormalEstimationOMP<pcl::PointXYZ, pcl::Normal> ne;
    pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
    ne.setInputCloud(xyz);
    ne.setSearchMethod(tree);
    ne.setKSearch(20);
    pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
    ne.compute(*normals);
    pcl::PointCloud<pcl::PointNormal>::Ptr with(new pcl::PointCloud<pcl::PointNormal>);
    pcl::concatenateFields(*xyz, *normals, *with);
    const auto t1 = std::chrono::steady_clock::now();
    pcl::search::KdTree<pcl::PointNormal>::Ptr tree2(new pcl::search::KdTree<pcl::PointNormal>);
    tree2->setInputCloud(with);
    pcl::GreedyProjectionTriangulation<pcl::PointNormal> gp3;
    gp3.setSearchRadius(mesh.max_edge_m);
    gp3.setMu(2.5);
    gp3.setMaximumNearestNeighbors(100);
    gp3.setMaximumSurfaceAngle(M_PI / 4);
    gp3.setMinimumAngle(M_PI / 18);
    gp3.setMaximumAngle(2 * M_PI / 3);
    gp3.setNormalConsistency(false);
    gp3.setInputCloud(with);
    gp3.setSearchMethod(tree2);
    gp3.reconstruct(triangles);
    const auto t2 = std::chrono::steady_clock::now();
    t_normals.push_back(std::chrono::duration<double>(t1 - t0).count());
    t_pcl.push_back(std::chrono::duration<double>(t2 - t0).count());
  }
  std::vector<std::array<std::uint32_t, 3>> faces;
  for (const auto& poly : triangles.polygons) {
    if (poly.vertices.size() == 3) {
      faces.push_back({static_cast<std::uint32_t>(poly.vertices[0]), static_cast<std::uint32_t>(poly.vertices[1]), static_cast<std::uint32_t>(poly.vertices[2])});
    }
  }
  const MeshStats pcl = stats(faces, cloud.size());
  std::printf("%s\n", nlohmann::json{{"method", "pcl::GreedyProjectionTriangulation (+ NormalEstimationOMP k 20)"},
                                     {"points", cloud.size()},
                                     {"median_s", median(t_pcl)},
                                     {"of_which_normals_s", median(t_normals)},
                                     {"faces", pcl.faces},
                                     {"points_used", pcl.vertices_used},
                                     {"boundary_edges", pcl.boundary_edges},
                                     {"nonmanifold_edges", pcl.nonmanifold_edges}}
                          .dump()
                          .c_str());
  return 0;
}
