// SPDX-License-Identifier: GPL-3.0-or-later
// The peers that bench_tunnel measures beside our stages, behind plain types so that PCL and CGAL stay
// in peers_pcl.cpp and peers_cgal.cpp. Points are passed relative to an origin (PCL works in floats).
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace lithoscan::bench {

struct PeerMesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<std::array<std::uint32_t, 3>> faces;
  std::vector<std::uint32_t> source;  // input index of each vertex
  double seconds = 0;
  std::uint64_t interior_facets = 0;  // CGAL: facets inside the alpha solid (not part of its boundary)
  // CGAL: every facet of the alpha complex (interior, regular, singular) as sorted input-index triples.
  std::vector<std::array<std::uint32_t, 3>> complex_facets;
};

// pcl::ConcaveHull (dimension 3) with the alpha radius.
PeerMesh pcl_concave_hull(const std::vector<Eigen::Vector3d>& points, double alpha);
// pcl::VoxelGrid: voxel centroids.
std::vector<Eigen::Vector3d> pcl_voxel_grid(const std::vector<Eigen::Vector3d>& points, double leaf, double& seconds);
// pcl::UniformSampling with the search radius: per voxel of that size, the point nearest its centre.
std::vector<Eigen::Vector3d> pcl_uniform_sampling(const std::vector<Eigen::Vector3d>& points, double radius, double& seconds);
// CGAL::Fixed_alpha_shape_3 at squared radius alpha^2: boundary facets (regular and singular).
PeerMesh cgal_fixed_alpha_shape(const std::vector<Eigen::Vector3d>& points, double alpha, bool collect_complex);

}  // namespace lithoscan::bench
