// SPDX-License-Identifier: GPL-3.0-or-later
// Accuracy metrics (processing/metrics) against brute-force distances and known shapes.
#include <numbers>
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include <Eigen/Geometry>

#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/processing/metrics.hpp"

using namespace lithoscan;

namespace {


Ellipsoid random_ellipsoid(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Ellipsoid e;
  e.center = Eigen::Vector3d(u(rng), u(rng), u(rng)) * 10.0;
  e.semi_axes = Eigen::Vector3d(1.0 + 9.0 * u(rng), 1.0 + 9.0 * u(rng), 0.3 + 5.0 * u(rng));
  e.axes = Eigen::Quaterniond::UnitRandom().toRotationMatrix();
  return e;
}

PoreModel sphere_truth(const Eigen::Vector3d& c, double r, double extent) {
  PoreModel m;
  Ellipsoid e;
  e.center = c;
  e.semi_axes = Eigen::Vector3d::Constant(r);
  e.component = 0;
  m.ellipsoids.push_back(e);
  m.components.push_back({0, 4.0 / 3.0 * std::numbers::pi * r * r * r, r});
  m.extent_um = {extent, extent, extent};
  m.build_index();
  return m;
}

TriangleMesh sphere_mesh(const Eigen::Vector3d& c, double r, std::uint32_t n, double vox) {
  std::vector<float> v(std::size_t{n} * n * n);
  for (std::uint32_t z = 0; z < n; ++z)
    for (std::uint32_t y = 0; y < n; ++y)
      for (std::uint32_t x = 0; x < n; ++x) v[(std::size_t{z} * n + y) * n + x] = static_cast<float>(r - (Eigen::Vector3d(x, y, z) * vox - c).norm());
  return processing::mesh::marching_cubes(v, n, n, n, {vox, vox, vox}, 0.0f);
}

}  // namespace

TEST(Metrics, DistanceToAnEllipsoidMatchesADenseSurfaceSearch) {
  std::mt19937_64 rng(42);
  std::normal_distribution<double> g(0.0, 6.0);
  for (int k = 0; k < 20; ++k) {
    const Ellipsoid e = random_ellipsoid(rng);
    for (int j = 0; j < 10; ++j) {
      const Eigen::Vector3d p = e.center + Eigen::Vector3d(g(rng), g(rng), g(rng));
      Eigen::Vector3d q;
      const double d = processing::metrics::distance_to_ellipsoid(e, p, &q);
      EXPECT_NEAR(e.implicit(q), 0.0, 1e-9);
      // Brute force over a fine angle grid: never nearer than the exact answer, and close to it.
      double best = 1e300;
      for (int i = 0; i <= 400; ++i) {
        for (int m = 0; m < 800; ++m) best = std::min(best, (e.surface_point(std::numbers::pi * i / 400.0, 2.0 * std::numbers::pi * m / 800.0) - p).norm());
      }
      EXPECT_LE(d, best + 1e-9);
      EXPECT_NEAR(d, best, 0.02 * e.semi_axes.maxCoeff());
    }
  }
}

TEST(Metrics, ClosestPointOnATriangleMatchesBarycentricSearch) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> g(0.0, 1.0);
  for (int k = 0; k < 200; ++k) {
    const Eigen::Vector3d a(g(rng), g(rng), g(rng)), b(g(rng), g(rng), g(rng)), c(g(rng), g(rng), g(rng)), p(2 * g(rng), 2 * g(rng), 2 * g(rng));
    const double d = (processing::metrics::closest_point_on_triangle(p, a, b, c) - p).norm();
    double best = 1e300;
    for (int i = 0; i <= 200; ++i)
      for (int j = 0; i + j <= 200; ++j) best = std::min(best, (a + (b - a) * (i / 200.0) + (c - a) * (j / 200.0) - p).norm());
    EXPECT_LE(d, best + 1e-12);
    EXPECT_NEAR(d, best, 0.02);
  }
}

TEST(Metrics, TruthSamplesCoverTheAreaOfTheSurfaceOnceInsideTheVolume) {
  // Two overlapping spheres of radius 5, centres 6 apart: union area = 2 * (4 pi 25 - cap), cap height 2.
  PoreModel m;
  for (double x : {10.0, 16.0}) {
    Ellipsoid e;
    e.center = {x, 10.0, 10.0};
    e.semi_axes = Eigen::Vector3d::Constant(5.0);
    m.ellipsoids.push_back(e);
  }
  m.extent_um = {30, 30, 30};
  m.build_index();
  const auto s = processing::metrics::sample_truth_surface(m, 0.2);
  const double expected = 2.0 * (4.0 * std::numbers::pi * 25.0 - 2.0 * std::numbers::pi * 5.0 * 2.0);
  EXPECT_NEAR(s.area(), expected, 0.01 * expected);
  // Cut by the volume: a sphere centred on the z = 0 face keeps half its area.
  auto half = sphere_truth({15, 15, 0}, 5.0, 30);
  // (within half a ring of samples, which the cut may keep or drop)
  EXPECT_NEAR(processing::metrics::sample_truth_surface(half, 0.2).area(), 2.0 * std::numbers::pi * 25.0, 0.03 * 2.0 * std::numbers::pi * 25.0);
}

TEST(Metrics, TheDistanceToTheTruthIsToTheUnionsBoundaryInsideOverlappingPoresToo) {
  // Two overlapping spheres and, far off, a tilted disk whose bounding box still holds the point p
  // between the spheres' centres. Each sphere's closest point to p lies inside the other sphere, so it
  // is not on the union's boundary; the boundary nearest p is the circle where the spheres meet
  // (radius sqrt(25 - 4)). The disk's closest point is on the boundary but 42 um away, and it used to be
  // taken as the answer.
  PoreModel m;
  Ellipsoid a, b, disk;
  a.semi_axes = b.semi_axes = Eigen::Vector3d::Constant(5.0);
  a.center = Eigen::Vector3d(20, 20, 20);
  b.center = Eigen::Vector3d(24, 20, 20);
  a.component = b.component = 0;
  disk.center = Eigen::Vector3d(20, 20, 80);
  disk.semi_axes = Eigen::Vector3d(100, 100, 1);
  disk.axes = Eigen::AngleAxisd(std::numbers::pi / 4, Eigen::Vector3d::UnitX()).toRotationMatrix();
  disk.kind = PoreKind::fracture;
  disk.component = 1;
  m.ellipsoids = {a, b, disk};
  m.extent_um = {200, 200, 200};
  m.build_index(3.0);
  const Eigen::Vector3d p(22, 20, 20);
  ASSERT_EQ(m.candidates(p).size(), 3u);  // the disk's box holds p
  const auto samples = processing::metrics::sample_truth_surface(m, 0.25);
  const processing::metrics::TruthDistance to_truth(m, samples);
  const auto hit = to_truth.query(p);
  EXPECT_NEAR(hit.distance, std::sqrt(21.0), 0.2);
  EXPECT_NE(hit.ellipsoid, 2);
  // Where a candidate's closest point is on the boundary and near, the answer stays exact.
  const Eigen::Vector3d outside(12, 20, 20);
  EXPECT_NEAR(to_truth.query(outside).distance, 3.0, 1e-9);
}

TEST(Metrics, AFaithfulSphereScoresNearlyPerfectAndAShiftedOneDoesNot) {
  const Eigen::Vector3d c(16.2, 15.7, 16.4);
  const auto truth = sphere_truth(c, 10.0, 40.0);
  const auto mesh = sphere_mesh(c, 10.0, 34, 1.0);
  const auto good = processing::metrics::evaluate(mesh, truth, {});
  EXPECT_GT(good.precision, 0.999);
  EXPECT_GT(good.recall, 0.999);
  EXPECT_GT(good.f_score, 0.999);
  EXPECT_LT(good.ge_um, 0.05);
  EXPECT_GT(good.ra, 0.995);
  EXPECT_NEAR(good.model_area_um2, 4.0 * std::numbers::pi * 100.0, 0.02 * 4.0 * std::numbers::pi * 100.0);

  // Shift by s = 1.5 um along x: a point at polar angle theta (from x) is about s |cos theta| from the other
  // sphere, so the share within tau = 1 um is tau / s = 2/3 (uniform in cos theta) and the mean is s / 2.
  auto shifted = mesh;
  for (auto& v : shifted.vertices) v.x() += 1.5;
  const auto bad = processing::metrics::evaluate(shifted, truth, {});
  EXPECT_NEAR(bad.precision, 2.0 / 3.0, 0.03);
  EXPECT_NEAR(bad.recall, 2.0 / 3.0, 0.03);
  EXPECT_NEAR(bad.mean_abs_um, 0.75, 0.1);
  EXPECT_NEAR(bad.ra, 1.0 - bad.mean_abs_um / 10.0, 0.01);
}

TEST(Metrics, AMissingHalfHalvesRecallButNotPrecision) {
  const Eigen::Vector3d c(16.2, 15.7, 16.4);
  const auto truth = sphere_truth(c, 10.0, 40.0);
  auto mesh = sphere_mesh(c, 10.0, 34, 1.0);
  std::erase_if(mesh.faces, [&](const std::array<std::uint32_t, 3>& f) { return mesh.vertices[f[0]].z() > c.z(); });
  const auto m = processing::metrics::evaluate(mesh, truth, {});
  EXPECT_GT(m.precision, 0.999);
  // Half the sphere, plus the band within tau of the cut: 1/2 + tau / (2 R).
  EXPECT_NEAR(m.recall, 0.55, 0.02);
  EXPECT_NEAR(m.mc, m.recall, 1e-12);
}
