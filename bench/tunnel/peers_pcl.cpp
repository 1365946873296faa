// SPDX-License-Identifier: GPL-3.0-or-later
// PCL peers (the only PCL translation unit of the tunnel benchmark).
#include <chrono>

#include <pcl/filters/uniform_sampling.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/surface/concave_hull.h>

#include "peers.hpp"

namespace lithoscan::bench {
namespace {

using Clock = std::chrono::steady_clock;

pcl::PointCloud<pcl::PointXYZ>::Ptr to_pcl(const std::vector<Eigen::Vector3d>& points, Eigen::Vector3d& origin) {
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  origin = points.empty() ? Eigen::Vector3d::Zero() : points.front();
  cloud->points.reserve(points.size());
  for (const auto& p : points) {
    const Eigen::Vector3d q = p - origin;
    cloud->points.emplace_back(static_cast<float>(q.x()), static_cast<float>(q.y()), static_cast<float>(q.z()));
  }
  cloud->width = static_cast<std::uint32_t>(cloud->points.size());
  cloud->height = 1;
  return cloud;
}

std::vector<Eigen::Vector3d> from_pcl(const pcl::PointCloud<pcl::PointXYZ>& c, const Eigen::Vector3d& origin) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(c.size());
  for (const auto& p : c.points) out.push_back(origin + Eigen::Vector3d(p.x, p.y, p.z));
  return out;
}

}  // namespace

PeerMesh pcl_concave_hull(const std::vector<Eigen::Vector3d>& points, double alpha) {
  Eigen::Vector3d origin;
  auto cloud = to_pcl(points, origin);
  const auto t0 = Clock::now();
  pcl::ConcaveHull<pcl::PointXYZ> hull;
  hull.setInputCloud(cloud);
  hull.setAlpha(alpha);
  hull.setDimension(3);
  hull.setKeepInformation(true);
  pcl::PointCloud<pcl::PointXYZ> out;
  std::vector<pcl::Vertices> polygons;
  hull.reconstruct(out, polygons);
  PeerMesh m;
  m.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  m.vertices = from_pcl(out, origin);
  pcl::PointIndices idx;
  hull.getHullPointIndices(idx);
  for (auto i : idx.indices) m.source.push_back(static_cast<std::uint32_t>(i));
  for (const auto& poly : polygons) {
    for (std::size_t k = 1; k + 1 < poly.vertices.size(); ++k) {
      m.faces.push_back({static_cast<std::uint32_t>(poly.vertices[0]), static_cast<std::uint32_t>(poly.vertices[k]),
                         static_cast<std::uint32_t>(poly.vertices[k + 1])});
    }
  }
  return m;
}

std::vector<Eigen::Vector3d> pcl_voxel_grid(const std::vector<Eigen::Vector3d>& points, double leaf, double& seconds) {
  Eigen::Vector3d origin;
  auto cloud = to_pcl(points, origin);
  const auto t0 = Clock::now();
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(cloud);
  const auto l = static_cast<float>(leaf);
  grid.setLeafSize(l, l, l);
  pcl::PointCloud<pcl::PointXYZ> out;
  grid.filter(out);
  seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return from_pcl(out, origin);
}

std::vector<Eigen::Vector3d> pcl_uniform_sampling(const std::vector<Eigen::Vector3d>& points, double radius, double& seconds) {
  Eigen::Vector3d origin;
  auto cloud = to_pcl(points, origin);
  const auto t0 = Clock::now();
  pcl::UniformSampling<pcl::PointXYZ> us;
  us.setInputCloud(cloud);
  us.setRadiusSearch(radius);
  pcl::PointCloud<pcl::PointXYZ> out;
  us.filter(out);
  seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return from_pcl(out, origin);
}

}  // namespace lithoscan::bench
