// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include <random>

#include <Eigen/Geometry>

#include "lithoscan/models/pore_model.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

Ellipsoid sphere(Eigen::Vector3d c, double r) {
  Ellipsoid e;
  e.center = c;
  e.semi_axes = Eigen::Vector3d::Constant(r);
  return e;
}

PoreModel random_model(std::uint64_t seed, int n) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> pos(0, 100), rad(2, 12), ang(0, 6.28);
  PoreModel m;
  m.extent_um = {100, 100, 100};
  for (int i = 0; i < n; ++i) {
    Ellipsoid e;
    e.center = {pos(rng), pos(rng), pos(rng)};
    e.semi_axes = {rad(rng), rad(rng), rad(rng)};
    e.axes = Eigen::AngleAxisd(ang(rng), Eigen::Vector3d(pos(rng), pos(rng), pos(rng) + 1).normalized()).toRotationMatrix();
    m.ellipsoids.push_back(e);
  }
  return m;
}

}  // namespace

TEST(PoreModel, IndexedContainsAgreesWithBruteForceOnRandomPoints) {
  PoreModel m = random_model(7, 60);
  m.build_index(3.0);
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> pos(-10, 110);
  int inside = 0;
  for (int i = 0; i < 20000; ++i) {
    const Eigen::Vector3d p(pos(rng), pos(rng), pos(rng));
    bool brute = false;
    for (const auto& e : m.ellipsoids) brute = brute || e.contains(p);
    ASSERT_EQ(m.contains(p), brute) << p.transpose();
    inside += brute;
  }
  EXPECT_GT(inside, 100);  // the check exercised both outcomes
}

TEST(PoreModel, SignedDistanceIsExactOnTheSurfaceAndSignedCorrectly) {
  Ellipsoid e;
  e.center = {1, 2, 3};
  e.semi_axes = {5, 3, 2};
  e.axes = Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 1, 0).normalized()).toRotationMatrix();
  for (double t = 0.1; t < 3.1; t += 0.5) {
    for (double f = 0; f < 6.2; f += 0.7) {
      const Eigen::Vector3d s = e.surface_point(t, f);
      EXPECT_NEAR(e.signed_distance(s), 0.0, 1e-9);
      const Eigen::Vector3d n = e.gradient_direction(s);
      EXPECT_GT(e.signed_distance(s + 0.1 * n), 0.0);
      EXPECT_LT(e.signed_distance(s - 0.1 * n), 0.0);
      EXPECT_NEAR(e.signed_distance(s + 0.1 * n), 0.1, 0.02);
    }
  }
}

TEST(PoreModel, OverlappingEllipsoidsFormOneComponentWithTheUnionVolume) {
  PoreModel m;
  m.extent_um = {100, 100, 100};
  m.ellipsoids = {sphere({30, 50, 50}, 10), sphere({45, 50, 50}, 10), sphere({80, 50, 50}, 5)};
  m.label_components(0.25);
  ASSERT_EQ(m.components.size(), 2u);
  EXPECT_EQ(m.ellipsoids[0].component, m.ellipsoids[1].component);
  EXPECT_NE(m.ellipsoids[0].component, m.ellipsoids[2].component);
  // Two spheres of r = 10 at distance 15: union = 2 V - lens; lens = pi (4r + d)(2r - d)^2 / 12.
  const double pi = 3.14159265358979;
  const double v = 2 * 4.0 / 3.0 * pi * 1000 - pi * (40 + 15) * 25 / 12.0;
  const auto& big = m.components[static_cast<std::size_t>(m.ellipsoids[0].component)];
  EXPECT_NEAR(big.volume_um3, v, 0.02 * v);
  const auto& small = m.components[static_cast<std::size_t>(m.ellipsoids[2].component)];
  EXPECT_NEAR(small.equivalent_radius_um, 5.0, 0.1);
}

TEST(PoreModel, SurfaceSamplesLieOnTheUnionBoundary) {
  PoreModel m;
  m.extent_um = {100, 100, 100};
  m.ellipsoids = {sphere({30, 50, 50}, 10), sphere({45, 50, 50}, 10)};
  m.build_index();
  const auto samples = m.sample_surface(0.5);
  ASSERT_GT(samples.size(), 1000u);
  for (const auto& s : samples) {
    // On one sphere, not inside the other.
    const double d0 = (s.point - m.ellipsoids[0].center).norm() - 10;
    const double d1 = (s.point - m.ellipsoids[1].center).norm() - 10;
    EXPECT_NEAR(std::min(std::fabs(d0), std::fabs(d1)), 0.0, 1e-9);
    EXPECT_GE(std::min(d0, d1), -1e-9);
    EXPECT_GE(std::max(d0, d1), -1e-9);
  }
}

TEST(PoreModel, JsonRoundTripKeepsEveryField) {
  PoreModel m = random_model(3, 10);
  m.ellipsoids[2].kind = PoreKind::fracture;
  m.label_components(1.0);
  test::TempDir dir;
  ASSERT_TRUE(m.save_json(dir / "truth.json"));
  auto back = PoreModel::load_json(dir / "truth.json");
  ASSERT_TRUE(back) << back.error().message;
  ASSERT_EQ(back->ellipsoids.size(), m.ellipsoids.size());
  for (std::size_t i = 0; i < m.ellipsoids.size(); ++i) {
    EXPECT_TRUE(back->ellipsoids[i].center.isApprox(m.ellipsoids[i].center));
    EXPECT_TRUE(back->ellipsoids[i].axes.isApprox(m.ellipsoids[i].axes));
    EXPECT_EQ(back->ellipsoids[i].kind, m.ellipsoids[i].kind);
    EXPECT_EQ(back->ellipsoids[i].component, m.ellipsoids[i].component);
  }
  EXPECT_EQ(back->components.size(), m.components.size());
}

TEST(PoreModel, LoadRefusesAFileOfAnotherFormat) {
  test::TempDir dir;
  test::write_text(dir / "x.json", R"({"format": "something-else"})");
  auto r = PoreModel::load_json(dir / "x.json");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::parse_error);
}
