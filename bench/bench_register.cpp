// SPDX-License-Identifier: GPL-3.0-or-later
// Pairwise registration of simulated tunnel stations (issue 22): ours (processing/register:
// icp_point_to_plane, voxel reduction and normals included) beside PCL's IterativeClosestPoint and
// GeneralizedIterativeClosestPoint on the same pairs, the same voxel (pcl::VoxelGrid at the same leaf,
// included in PCL's time), the same initial errors (0.2 m and 2 deg) and the same schedule of
// correspondence distances (1.0, 0.5, 0.25, 0.16 m; 30 iterations a stage). Three scenes: the
// constrained one (over-break, blocks, scaffolding, the face), over-break without the face and
// clutter, and the smooth straight tunnel (the hard case: it slides along its axis). Prints one line
// per scene and method: median time per pair, the largest translation and rotation error of the
// relative pose against the truth, and the time ratio PCL / ours. PCL lives only in this file.
//   build/release/bench/bench_register [pairs per scene, default 2]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>
#include <pcl/registration/icp.h>

#include "lithoscan/core/config.hpp"
#include "lithoscan/models/station_poses.hpp"
#include "lithoscan/processing/register.hpp"
#include "lithoscan/simulators/laser_scanner/stations.hpp"

namespace {

using namespace lithoscan;
using Clock = std::chrono::steady_clock;

struct BenchScene {
  std::string name;
  sim::StationScenePreset preset;
  double first, range;
};

std::vector<BenchScene> bench_scenes() {
  return {
      {"constrained (over-break, blocks, scaffolding, face)", sim::StationScenePreset::constrained, 16.0, 25.0},
      {"over-break only (no face, no clutter)", sim::StationScenePreset::overbreak, 8.0, 14.0},
      {"smooth straight tunnel (slides along its axis)", sim::StationScenePreset::smooth, 8.0, 14.0},
  };
}

pcl::PointCloud<pcl::PointXYZ>::Ptr to_pcl(const std::vector<Eigen::Vector3d>& pts, double leaf) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr raw(new pcl::PointCloud<pcl::PointXYZ>);
  raw->reserve(pts.size());
  for (const auto& p : pts) raw->push_back(pcl::PointXYZ(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z())));
  pcl::PointCloud<pcl::PointXYZ>::Ptr out(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::VoxelGrid<pcl::PointXYZ> vg;
  vg.setInputCloud(raw);
  const auto l = static_cast<float>(leaf);
  vg.setLeafSize(l, l, l);
  vg.filter(*out);
  return out;
}

template <class Reg>
Eigen::Isometry3d run_pcl(const std::vector<Eigen::Vector3d>& target, const std::vector<Eigen::Vector3d>& source, const Eigen::Isometry3d& init,
                          double leaf) {
  auto t = to_pcl(target, leaf);
  auto s = to_pcl(source, leaf);
  Eigen::Matrix4f guess = init.matrix().cast<float>();
  for (const double d : {1.0, 0.5, 0.25, 0.16}) {
    Reg reg;
    reg.setInputTarget(t);
    reg.setInputSource(s);
    reg.setMaxCorrespondenceDistance(d);
    reg.setMaximumIterations(30);
    reg.setTransformationEpsilon(1e-10);
    reg.setEuclideanFitnessEpsilon(1e-12);
    pcl::PointCloud<pcl::PointXYZ> aligned;
    reg.align(aligned, guess);
    guess = reg.getFinalTransformation();
  }
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.matrix() = guess.cast<double>();
  return out;
}

struct Row {
  std::vector<double> seconds;
  double max_t = 0, max_r = 0;
  void add(double s, const Eigen::Isometry3d& est, const Eigen::Isometry3d& truth) {
    seconds.push_back(s);
    const auto d = pose_difference(est, truth);
    max_t = std::max(max_t, d.translation_m);
    max_r = std::max(max_r, d.rotation_deg);
  }
  std::string unconstrained;  // ours: what the report names
  [[nodiscard]] double median() {
    std::sort(seconds.begin(), seconds.end());
    return seconds.empty() ? 0.0 : seconds[seconds.size() / 2];
  }
};

}  // namespace

int main(int argc, char** argv) {
  const int pairs = argc > 1 ? std::max(1, std::atoi(argv[1])) : 2;
  std::printf("| scene | method | median s/pair | max translation error (m) | max rotation error (deg) | time / ours |\n");
  std::printf("|---|---|---|---|---|---|\n");
  for (const auto& sc : bench_scenes()) {
    auto node = parse_config(sim::station_scene_yaml(sc.preset), "bench scene");
    if (!node) return 1;
    auto params = sim::parse_tunnel_scene(*node, 7);
    if (!params) {
      std::fprintf(stderr, "%s\n", params.error().message.c_str());
      return 1;
    }
    const sim::TunnelScene scene(std::move(*params));
    sim::StationSetParams sp;
    sp.stations = static_cast<std::uint32_t>(pairs + 1);
    sp.first_chainage_m = sc.first;
    sp.spacing_m = 5.0;
    sp.sweep.h_step_deg = 0.5;
    sp.sweep.v_step_deg = 0.5;
    sp.sweep.max_range_m = sc.range;
    sp.seed = 11;
    auto scans = sim::simulate_stations(scene, sp);
    if (!scans) {
      std::fprintf(stderr, "%s\n", scans.error().message.c_str());
      return 1;
    }
    processing::registration::RegisterOptions o;
    Row ours, icp, gicp;
    for (int k = 0; k < pairs; ++k) {
      const auto& a = (*scans)[static_cast<std::size_t>(k)];
      const auto& b = (*scans)[static_cast<std::size_t>(k) + 1];
      const Eigen::Isometry3d init = a.rough.inverse() * b.rough;
      const Eigen::Isometry3d truth = a.truth.inverse() * b.truth;
      auto t0 = Clock::now();
      const auto r = processing::registration::icp_point_to_plane(a.cloud.points, b.cloud.points, init, o);
      ours.add(std::chrono::duration<double>(Clock::now() - t0).count(), r.transform, truth);
      for (const auto& d : r.stats.unconstrained) {
        if (ours.unconstrained.find(d.describe()) == std::string::npos) ours.unconstrained += (ours.unconstrained.empty() ? "" : "; ") + d.describe();
      }
      t0 = Clock::now();
      const auto ti = run_pcl<pcl::IterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ>>(a.cloud.points, b.cloud.points, init, o.voxel_m);
      icp.add(std::chrono::duration<double>(Clock::now() - t0).count(), ti, truth);
      t0 = Clock::now();
      const auto tg = run_pcl<pcl::GeneralizedIterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ>>(a.cloud.points, b.cloud.points, init, o.voxel_m);
      gicp.add(std::chrono::duration<double>(Clock::now() - t0).count(), tg, truth);
    }
    const double base = ours.median();
    std::printf("| %s | ours (point-to-plane, Tukey, degeneracy-aware; reports: %s) | %.3f | %.5f | %.5f | 1.00 |\n", sc.name.c_str(),
                ours.unconstrained.empty() ? "every direction fixed" : ours.unconstrained.c_str(), base, ours.max_t, ours.max_r);
    std::printf("| %s | PCL IterativeClosestPoint | %.3f | %.5f | %.5f | %.2f |\n", sc.name.c_str(), icp.median(), icp.max_t, icp.max_r, icp.median() / base);
    std::printf("| %s | PCL GeneralizedIterativeClosestPoint | %.3f | %.5f | %.5f | %.2f |\n", sc.name.c_str(), gicp.median(), gicp.max_t, gicp.max_r,
                gicp.median() / base);
    std::fflush(stdout);
  }
  return 0;
}
