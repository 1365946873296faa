// SPDX-License-Identifier: GPL-3.0-or-later
// The mesh toolkit's shared pieces (used by the confocal, tunnel and traces back ends alike): the kd-tree
// against brute force, the manifold check, fan splitting, face components, normals and the quality
// distribution against slow, obviously correct references.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <set>

#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/kdtree.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::mesh;

TEST(KdTree, NearestNeighboursMatchBruteForce) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-10, 10);
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < 3000; ++i) pts.emplace_back(u(rng) + 5e5, u(rng) + 4e6, u(rng));
  const KdTree tree(pts);
  for (int q = 0; q < 200; ++q) {
    const Eigen::Vector3d x(u(rng) + 5e5, u(rng) + 4e6, u(rng));
    for (std::size_t k : {1u, 3u, 8u}) {
      std::uint32_t idx[16];
      float d2[16];
      ASSERT_EQ(tree.knn(x, k, idx, d2), k);
      std::vector<std::pair<double, std::uint32_t>> all;
      for (std::uint32_t i = 0; i < pts.size(); ++i) all.emplace_back((pts[i] - x).squaredNorm(), i);
      std::partial_sort(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(k), all.end());
      for (std::size_t j = 0; j < k; ++j) EXPECT_NEAR(d2[j], all[j].first, 1e-3 * (1 + all[j].first)) << j;
      EXPECT_EQ(idx[0], all[0].second);
    }
  }
}

TEST(Manifold, TheCheckFindsTheDefectsOfAlphaComplexes) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {-1, 0, 0}, {-1, -1, 0}};
  m.faces = {{0, 1, 2}, {1, 0, 3}};
  EXPECT_TRUE(check_manifold(m).manifold());
  m.faces.push_back({0, 1, 4});  // a third face on edge 0-1
  EXPECT_EQ(check_manifold(m).non_manifold_edges, 1u);
  m.faces = {{0, 1, 2}, {0, 1, 3}};  // both faces run 0 -> 1
  EXPECT_EQ(check_manifold(m).inconsistent_edges, 1u);
  m.faces = {{0, 1, 2}, {0, 5, 6}};  // two fans touching at vertex 0
  EXPECT_EQ(check_manifold(m).non_manifold_vertices, 1u);
  m.faces = {{0, 1, 2}, {2, 0, 1}};
  EXPECT_EQ(check_manifold(m).duplicate_faces, 1u);
}

TEST(Manifold, FacesWithARepeatedVertexAreCountedAndLeftOut) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 1, 0}};
  m.faces = {{0, 1, 2}, {2, 1, 3}, {1, 1, 3}};
  const auto r = check_manifold(m);
  EXPECT_EQ(r.degenerate_faces, 1u);
  EXPECT_EQ(r.faces, 3u);
  EXPECT_EQ(r.vertices_used, 4u);
  EXPECT_EQ(r.boundary_edges, 4u);
  EXPECT_EQ(r.interior_edges, 1u);
  EXPECT_TRUE(r.manifold());
}

TEST(SplitFans, ABowTieVertexGetsOneCopyPerFanAndSeamsCutToo) {
  // Two triangles touching at vertex 0 only.
  std::vector<Face> faces = {{0, 1, 2}, {0, 3, 4}};
  auto copies = split_fans(5, faces, std::vector<std::uint32_t>{0, 1, 2, 3, 4});
  ASSERT_EQ(copies, std::vector<std::uint32_t>{0});
  EXPECT_EQ(faces[0], (Face{0, 1, 2}));
  EXPECT_EQ(faces[1], (Face{5, 3, 4}));
  TriangleMesh m;
  m.vertices.resize(6);
  m.faces = faces;
  EXPECT_EQ(check_manifold(m).non_manifold_vertices, 0u);
  // A fan of two faces joined by edge 0-2: no split without seams, one with the edge as a seam.
  faces = {{0, 1, 2}, {0, 2, 3}};
  EXPECT_TRUE(split_fans(4, faces, std::vector<std::uint32_t>{0, 1, 2, 3}).empty());
  const std::vector<std::uint64_t> seam{edge_key(2, 0)};
  copies = split_fans(4, faces, {}, seam);
  EXPECT_EQ(copies, (std::vector<std::uint32_t>{0, 2}));  // both ends of the seam
  EXPECT_EQ(faces[0], (Face{0, 1, 2}));
  EXPECT_EQ(faces[1], (Face{4, 5, 3}));
}

TEST(FaceComponents, FacesJoinThroughEdgesNotThroughVertices) {
  const std::vector<Face> faces = {{0, 1, 2}, {0, 3, 4}, {2, 1, 5}, {3, 6, 4}};
  const VertexFaces vf(7, faces);
  const auto c = face_components(faces, vf);
  EXPECT_EQ(c.count, 2u);
  EXPECT_EQ(c.of_face, (std::vector<std::uint32_t>{0, 1, 0, 1}));
}

TEST(Normals, AngleWeightsAreTheCornerAnglesAndAreaWeightsTheCrossProducts) {
  // A unit cube corner: three right triangles around vertex 0 in the planes x = 0, y = 0, z = 0.
  const std::vector<Eigen::Vector3d> v = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  const std::vector<Face> faces = {{0, 2, 1}, {0, 3, 2}, {0, 1, 3}};
  const auto angle = vertex_normal_sums(v, faces, NormalWeights::angle);
  const double q = std::numbers::pi / 2;
  EXPECT_NEAR((angle[0] - q * Eigen::Vector3d(-1, -1, -1)).norm(), 0.0, 1e-12);
  const auto area = vertex_normal_sums(v, faces, NormalWeights::area);
  EXPECT_NEAR((area[0] - Eigen::Vector3d(-1, -1, -1)).norm(), 0.0, 1e-12);
  // Vertex 1 lies on faces 0 (z = 0) and 2 (y = 0), each with a 45-degree corner there.
  EXPECT_NEAR((angle[1] - std::numbers::pi / 4 * Eigen::Vector3d(0, -1, -1)).norm(), 0.0, 1e-12);
}

TEST(Quality, TheDistributionMatchesAPerFaceReference) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  TriangleMesh m;
  for (int i = 0; i < 300; ++i) {
    const auto b = static_cast<std::uint32_t>(m.vertices.size());
    for (int k = 0; k < 3; ++k) m.vertices.emplace_back(u(rng), u(rng), u(rng));
    m.faces.push_back({b, b + 1, b + 2});
  }
  const auto q = measure_quality(m, nullptr, {.distribution = true});
  ASSERT_TRUE(q.distribution);
  std::vector<double> ratio, angle;
  for (const auto& f : m.faces) {
    const Eigen::Vector3d &a = m.vertices[f[0]], &b = m.vertices[f[1]], &c = m.vertices[f[2]];
    const double la = (b - c).norm(), lb = (c - a).norm(), lc = (a - b).norm();
    const double area = 0.5 * (b - a).cross(c - a).norm();
    // 2 r_in / R with r_in = area / s (s the half perimeter) and R = la lb lc / (4 area).
    ratio.push_back(2.0 * (area / (0.5 * (la + lb + lc))) / (la * lb * lc / (4.0 * area)));
    auto corner = [](const Eigen::Vector3d& p, const Eigen::Vector3d& x, const Eigen::Vector3d& y) {
      return std::acos((x - p).normalized().dot((y - p).normalized())) * 180.0 / std::numbers::pi;
    };
    angle.push_back(std::min({corner(a, b, c), corner(b, c, a), corner(c, a, b)}));
  }
  double mean = 0;
  for (double r : ratio) mean += r;
  mean /= static_cast<double>(ratio.size());
  EXPECT_NEAR(q.radius_ratio_mean, mean, 1e-6);
  std::sort(ratio.begin(), ratio.end());
  std::sort(angle.begin(), angle.end());
  EXPECT_NEAR(q.radius_ratio_p05, ratio[ratio.size() / 20], 1e-6);
  EXPECT_NEAR(q.median_min_angle_deg, angle[angle.size() / 2], 1e-4);
  EXPECT_TRUE(q.to_json().contains("radius_ratio_p05"));
  EXPECT_FALSE(measure_quality(m).to_json().contains("radius_ratio_p05"));
}

TEST(Geometry, TheCircumradiusOfARightTriangleIsHalfItsHypotenuse) {
  EXPECT_NEAR(circumradius({0, 0, 0}, {3, 0, 0}, {0, 4, 0}), 2.5, 1e-12);
  EXPECT_TRUE(std::isinf(circumradius({0, 0, 0}, {1, 0, 0}, {2, 0, 0})));
  EXPECT_NEAR(triangle_area({0, 0, 0}, {3, 0, 0}, {0, 4, 0}), 6.0, 1e-12);
}
