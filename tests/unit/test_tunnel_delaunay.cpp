// SPDX-License-Identifier: GPL-3.0-or-later
// The 2D Delaunay triangulation against the definition (no point inside any triangle's circumcircle),
// on random, clustered and grid-like inputs.
#include <gtest/gtest.h>

#include <map>
#include <random>

#include "lithoscan/processing/tunnel/surface.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::tunnel;

namespace {

void check_delaunay(const std::vector<Eigen::Vector2d>& pts, const Delaunay2D& d, std::size_t expect_skipped = 0) {
  ASSERT_GT(d.size(), 0u);
  EXPECT_EQ(d.skipped, expect_skipped);
  // Every triangle counter-clockwise and empty (slow reference: test every point).
  for (std::size_t t = 0; t < d.size(); ++t) {
    const auto& a = pts[d.triangles[3 * t]];
    const auto& b = pts[d.triangles[3 * t + 1]];
    const auto& c = pts[d.triangles[3 * t + 2]];
    const double o = (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
    ASSERT_GT(o, 0.0) << "triangle " << t;
    const double ax = b.x() - a.x(), ay = b.y() - a.y(), bx = c.x() - a.x(), by = c.y() - a.y();
    const double den = 2 * (ax * by - ay * bx);
    const Eigen::Vector2d cc(a.x() + (by * (ax * ax + ay * ay) - ay * (bx * bx + by * by)) / den,
                             a.y() + (ax * (bx * bx + by * by) - bx * (ax * ax + ay * ay)) / den);
    const double r2 = (a - cc).squaredNorm();
    for (std::size_t i = 0; i < pts.size(); ++i) {
      ASSERT_GE((pts[i] - cc).squaredNorm(), r2 * (1 - 1e-9)) << "point " << i << " inside the circle of triangle " << t;
    }
  }
  // Half-edges are symmetric and join the same two vertices the other way round.
  for (std::size_t e = 0; e < d.halfedges.size(); ++e) {
    const auto tw = d.halfedges[e];
    if (tw < 0) continue;
    ASSERT_EQ(d.halfedges[static_cast<std::size_t>(tw)], static_cast<std::int32_t>(e));
    const auto next = [](std::size_t x) { return x % 3 == 2 ? x - 2 : x + 1; };
    EXPECT_EQ(d.triangles[e], d.triangles[next(static_cast<std::size_t>(tw))]);
  }
  // Euler: a triangulation of n points with h on the hull has 2n - 2 - h triangles.
  const std::size_t n = pts.size() - d.skipped;
  EXPECT_EQ(d.size(), 2 * n - 2 - d.hull.size());
}

}  // namespace

TEST(Delaunay, RandomPointsGiveEmptyCircumcircles) {
  std::mt19937_64 rng(8);
  std::uniform_real_distribution<double> u(-50, 50);
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < 1500; ++i) pts.emplace_back(u(rng), u(rng));
  check_delaunay(pts, delaunay(pts));
}

TEST(Delaunay, AStripLikeATunnelDomainWithLargeOffsetsWorks) {
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> s(1000.0, 1040.0), w(0.0, 3.0);
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < 1200; ++i) pts.emplace_back(s(rng), w(rng));
  check_delaunay(pts, delaunay(pts));
}

TEST(Delaunay, GridsAndDuplicatesDoNotBreakIt) {
  std::vector<Eigen::Vector2d> pts;
  std::mt19937_64 rng(1);
  std::normal_distribution<double> jitter(0.0, 1e-7);
  for (int i = 0; i < 30; ++i) {
    for (int j = 0; j < 30; ++j) pts.emplace_back(i * 0.1 + jitter(rng), j * 0.1 + jitter(rng));
  }
  pts.push_back(pts[17]);  // an exact duplicate
  const auto d = delaunay(pts);
  check_delaunay(pts, d, 1);
  // An exact grid (co-circular quadruples everywhere) still triangulates every point.
  std::vector<Eigen::Vector2d> grid;
  for (int i = 0; i < 20; ++i) {
    for (int j = 0; j < 20; ++j) grid.emplace_back(i, j);
  }
  const auto g = delaunay(grid);
  EXPECT_EQ(g.skipped, 0u);
  EXPECT_EQ(g.size(), 2u * 19u * 19u);
}

TEST(Delaunay, DegenerateInputsGiveNoTriangles) {
  EXPECT_EQ(delaunay(std::vector<Eigen::Vector2d>{}).size(), 0u);
  EXPECT_EQ(delaunay(std::vector<Eigen::Vector2d>{{0, 0}, {1, 1}}).size(), 0u);
  EXPECT_EQ(delaunay(std::vector<Eigen::Vector2d>{{0, 0}, {1, 1}, {2, 2}, {3, 3}}).size(), 0u);
}
