// SPDX-License-Identifier: GPL-3.0-or-later
// The one translation unit of the confocal back end that includes PCL: greedy projection triangulation.
#include <cmath>

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/gp3.h>

#include "lithoscan/processing/confocal.hpp"

namespace lithoscan::processing::confocal {

nlohmann::json Gp3Params::to_json() const {
  return {{"search_radius_um", search_radius_um}, {"mu", mu}, {"max_neighbours", max_neighbours},
          {"max_surface_angle_deg", max_surface_angle_deg}, {"min_angle_deg", min_angle_deg},
          {"max_angle_deg", max_angle_deg}, {"normal_consistency", normal_consistency}};
}

Result<TriangleMesh> greedy_projection(const PointCloud& points, const Gp3Params& p) {
  TriangleMesh out;
  out.unit = points.unit;
  out.vertices = points.points;
  if (points.size() < 3) return out;
  if (!points.has_normals()) return fail(Errc::invalid_argument, "greedy projection needs a normal per point");
  if (!(p.search_radius_um > 0)) return fail(Errc::invalid_argument, "greedy projection: search radius must be positive");
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& q : points.points) centre += q;
  centre /= static_cast<double>(points.size());
  pcl::PointCloud<pcl::PointNormal>::Ptr cloud(new pcl::PointCloud<pcl::PointNormal>);
  cloud->resize(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    auto& c = (*cloud)[i];
    const Eigen::Vector3f q = (points.points[i] - centre).cast<float>();
    c.x = q.x();
    c.y = q.y();
    c.z = q.z();
    c.normal_x = points.normals[i].x();
    c.normal_y = points.normals[i].y();
    c.normal_z = points.normals[i].z();
    c.curvature = 0.0f;
  }
  pcl::search::KdTree<pcl::PointNormal>::Ptr tree(new pcl::search::KdTree<pcl::PointNormal>);
  tree->setInputCloud(cloud);
  constexpr double kDeg = 3.14159265358979323846 / 180.0;
  pcl::GreedyProjectionTriangulation<pcl::PointNormal> gp3;
  gp3.setSearchRadius(p.search_radius_um);
  gp3.setMu(p.mu);
  gp3.setMaximumNearestNeighbors(p.max_neighbours);
  gp3.setMaximumSurfaceAngle(p.max_surface_angle_deg * kDeg);
  gp3.setMinimumAngle(p.min_angle_deg * kDeg);
  gp3.setMaximumAngle(p.max_angle_deg * kDeg);
  gp3.setNormalConsistency(p.normal_consistency);
  gp3.setInputCloud(cloud);
  gp3.setSearchMethod(tree);
  std::vector<pcl::Vertices> polygons;
  gp3.reconstruct(polygons);
  out.faces.reserve(polygons.size());
  for (const auto& poly : polygons) {
    if (poly.vertices.size() != 3) continue;
    std::array<std::uint32_t, 3> f{static_cast<std::uint32_t>(poly.vertices[0]), static_cast<std::uint32_t>(poly.vertices[1]),
                                   static_cast<std::uint32_t>(poly.vertices[2])};
    // Wind each triangle to agree with its points' normals.
    const Eigen::Vector3d n = (out.vertices[f[1]] - out.vertices[f[0]]).cross(out.vertices[f[2]] - out.vertices[f[0]]);
    const Eigen::Vector3f avg = points.normals[f[0]] + points.normals[f[1]] + points.normals[f[2]];
    if (n.dot(avg.cast<double>()) < 0.0) std::swap(f[1], f[2]);
    out.faces.push_back(f);
  }
  return out;
}

}  // namespace lithoscan::processing::confocal
