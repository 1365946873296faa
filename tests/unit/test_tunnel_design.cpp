// SPDX-License-Identifier: GPL-3.0-or-later
// The tunnel design: the issue's frame and deviation definitions, checked on hand-computed points and
// against a slow reference (dense sampling of the profile) on random points.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "lithoscan/models/tunnel_design.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

const char* kIssueDesign = R"(units: m
allowable_error_m: 0.150
axis:
  type: straight
  start: [16.2366, -11.5335, 56.5541]
  end: [31.6181, 25.6433, 56.0357]
  up: [0.0, 0.0, 1.0]
profile:
  type: circular          # circle x^2 + y^2 = radius_m^2, only where y >= bottom_y_m
  radius_m: 5.0
  bottom_y_m: -3.0
  open_bottom: true
)";

TunnelDesign parse(const std::string& text) {
  auto node = parse_config(text, "design.yaml");
  EXPECT_TRUE(node) << node.error().message;
  auto d = parse_tunnel_design(*node);
  EXPECT_TRUE(d) << d.error().message;
  return *d;
}

// Slow reference: points sampled densely along the curve (spacing under 1 mm).
std::vector<Eigen::Vector2d> dense(const ProfileCurve& c, int n) {
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i <= n; ++i) pts.push_back(c.at(c.length() * i / n).first);
  return pts;
}

double brute_distance(const std::vector<Eigen::Vector2d>& pts, const Eigen::Vector2d& q) {
  double best = 1e300;
  for (const auto& p : pts) best = std::min(best, (p - q).squaredNorm());
  return std::sqrt(best);
}

}  // namespace

TEST(TunnelDesign, TheIssuesExampleIsReadAsWritten) {
  const auto d = parse(kIssueDesign);
  EXPECT_DOUBLE_EQ(d.allowable_error_m, 0.15);
  EXPECT_EQ(d.profile.type(), TunnelProfile::Type::circular);
  EXPECT_TRUE(d.profile.open_bottom());
  const Eigen::Vector3d start(16.2366, -11.5335, 56.5541), end(31.6181, 25.6433, 56.0357);
  EXPECT_NEAR(d.length(), (end - start).norm(), 1e-12);
  // The frame of the issue: t = unit(end - start); v = unit(up - (up.t) t); l = t x v.
  const Eigen::Vector3d t = (end - start).normalized();
  const Eigen::Vector3d up(0, 0, 1);
  const Eigen::Vector3d v = (up - up.dot(t) * t).normalized();
  const Eigen::Vector3d l = t.cross(v);
  const Eigen::Vector3d p = start + 12.0 * t + 3.0 * l + 4.1 * v;  // r = 5.0658
  const auto dp = d.locate(p);
  EXPECT_NEAR(dp.s, 12.0, 1e-9);
  EXPECT_NEAR(dp.x, 3.0, 1e-9);
  EXPECT_NEAR(dp.y, 4.1, 1e-9);
  EXPECT_NEAR(dp.deviation, std::hypot(3.0, 4.1) - 5.0, 1e-9);  // radial on the arc, positive outside
  EXPECT_NEAR(dp.angle_deg, std::atan2(4.1, 3.0) * 180 / std::numbers::pi, 1e-9);
  EXPECT_TRUE(dp.measurable());
  // Inside: negative (under-excavation).
  EXPECT_LT(d.locate(start + 5.0 * t + 4.8 * v).deviation, 0.0);
  // Beyond the chainage span, or nearest the open bottom: not measurable.
  EXPECT_FALSE(d.locate(start - 1.0 * t + 4.9 * v).in_span);
  EXPECT_FALSE(d.locate(start + 5.0 * t + 0.5 * l - 2.95 * v).on_surface);  // a floor point
}

TEST(TunnelDesign, HorseshoeDeviationIsLateralOnTheWallsAndRadialOnTheArch) {
  const auto d = parse(R"(units: m
allowable_error_m: 0.1
axis: {type: straight, start: [0, 0, 0], end: [50, 0, 0]}
profile: {type: horseshoe, arch_radius_m: 5.0, wall_height_m: 2.5, bottom_y_m: -2.5, open_bottom: true}
)");
  // Axis along +x with up +z: l = t x v = x x z = -y.
  const auto wall = d.locate({10.0, -5.12, -1.0});  // right wall, 0.12 m outside
  EXPECT_NEAR(wall.deviation, 0.12, 1e-12);
  EXPECT_NEAR(wall.x, 5.12, 1e-12);
  const auto arch = d.locate({10.0, 0.0, 4.9});
  EXPECT_NEAR(arch.deviation, -0.1, 1e-12);
  EXPECT_NEAR(arch.angle_deg, 90.0, 1e-9);
  const auto left = d.locate({10.0, 4.93, -2.0});
  EXPECT_NEAR(left.deviation, -0.07, 1e-12);
  EXPECT_NEAR(d.profile.surface_length(), std::numbers::pi * 5.0 + 2 * 2.5, 1e-9);
}

TEST(TunnelDesign, ClosedBottomMakesTheInvertPartOfTheDesign) {
  const auto d = parse(R"(units: m
allowable_error_m: 0.1
axis: {type: straight, start: [0, 0, 0], end: [20, 0, 0]}
profile: {type: circular, radius_m: 4.0, bottom_y_m: -2.0, open_bottom: false}
)");
  const auto floor = d.locate({5.0, 0.3, -2.05});
  EXPECT_TRUE(floor.measurable());
  EXPECT_NEAR(floor.deviation, 0.05, 1e-12);  // below the invert: outside
}

TEST(TunnelDesign, ProfileDistancesAgreeWithDenseSamplingOnRandomPoints) {
  const auto horseshoe = TunnelProfile::horseshoe(5.0, 2.0, -2.0, true);
  ASSERT_TRUE(horseshoe);
  std::vector<Eigen::Vector2d> poly;
  for (int i = 0; i < 300; ++i) {  // a wobbly closed outline
    const double a = 2 * std::numbers::pi * i / 300;
    const double r = 5.0 + 0.3 * std::sin(5 * a) + 0.1 * std::cos(13 * a);
    poly.emplace_back(r * std::cos(a), r * std::sin(a));
  }
  const auto wobbly = TunnelProfile::polyline(poly, -3.0, true);
  ASSERT_TRUE(wobbly);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-7.0, 7.0);
  for (const auto* prof : {&*horseshoe, &*wobbly}) {
    const auto& curve = prof->design();
    const auto fine = dense(curve, 60000);
    const auto coarse = dense(curve, 4000);
    for (int i = 0; i < 200; ++i) {
      const Eigen::Vector2d q(u(rng), u(rng));
      const auto hit = curve.nearest(q);
      EXPECT_NEAR(std::fabs(hit.distance), brute_distance(fine, q), 5e-4) << q.transpose();
      EXPECT_LE(curve.distance_lower_bound(q), std::fabs(hit.distance) + 1e-9);
      // Sign: inside the closed curve (winding test on the dense sampling) is negative.
      int winding = 0;
      for (std::size_t k = 0; k + 1 < coarse.size(); ++k) {
        const Eigen::Vector2d a = coarse[k] - q;
        const Eigen::Vector2d b = coarse[k + 1] - q;
        if (a.y() <= 0 && b.y() > 0 && a.x() * b.y() - a.y() * b.x() > 0) ++winding;
        if (a.y() > 0 && b.y() <= 0 && a.x() * b.y() - a.y() * b.x() < 0) --winding;
      }
      if (std::fabs(hit.distance) > 1e-3) {
        EXPECT_EQ(hit.distance < 0, winding != 0) << q.transpose();
      }
    }
  }
}

TEST(TunnelDesign, CurvedAxisRoundTripsChainageAndProfileCoordinates) {
  const auto d = parse(R"(units: m
allowable_error_m: 0.15
axis: {type: curved, start: [100, 200, 50], heading_deg: 30, radius_m: -250, length_m: 80, grade: 0.03}
profile: {type: circular, radius_m: 5.5, bottom_y_m: -3, open_bottom: true}
)");
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> s(0.0, 80.0), xy(-5.0, 5.0);
  for (int i = 0; i < 200; ++i) {
    const double s0 = s(rng), x0 = xy(rng), y0 = xy(rng);
    const auto loc = d.axis.local(d.axis.point(s0, x0, y0));
    EXPECT_NEAR(loc.s, s0, 1e-8);
    EXPECT_NEAR(loc.x, x0, 1e-8);
    EXPECT_NEAR(loc.y, y0, 1e-8);
  }
  const auto f0 = d.axis.frame(0.0);
  EXPECT_NEAR(f0.t.dot(Eigen::Vector3d(std::cos(std::numbers::pi / 6), std::sin(std::numbers::pi / 6), 0).normalized()),
              1.0 / std::sqrt(1 + 0.03 * 0.03), 1e-9);
  EXPECT_NEAR(f0.v.dot(f0.t), 0.0, 1e-12);
  EXPECT_NEAR(f0.l.norm(), 1.0, 1e-12);
  // The end rises by the grade over the horizontal length; a right-hand curve turns clockwise.
  const auto f1 = d.axis.frame(80.0);
  EXPECT_NEAR(f1.origin.z() - 50.0, 0.03 * 80.0 / std::sqrt(1 + 0.03 * 0.03), 1e-9);
  EXPECT_LT(f0.t.cross(f1.t).z(), 0.0);
}

TEST(TunnelDesign, RealDigitisedSectionIsOrderedByAngleAndCutAtTheBottom) {
  const auto dir = test::source_dir() / "tests/data";
  test::TempDir tmp;
  const auto file = tmp / "design.yaml";
  test::write_text(file, "units: m\nallowable_error_m: 0.1\naxis: {type: straight, start: [0,0,0], end: [30,0,0]}\n"
                         "profile:\n  type: polyline\n  file: " + (dir / "rmtsa_design_curve_first_lining.txt").string() +
                         "\n  origin: [10.99, 4.0]\n  order: angle\n  bottom_y_m: -3.0\n  open_bottom: true\n");
  auto d = load_tunnel_design(file);
  ASSERT_TRUE(d) << d.error().message;
  EXPECT_EQ(d->profile.type(), TunnelProfile::Type::polyline);
  EXPECT_GT(d->profile.polygon.size(), 1000u);
  // The section spans x 2.83 .. 19.15 and y 0.5 .. 10.7 in the file: about 16.3 m wide, 6.7 m above the origin.
  EXPECT_NEAR(d->profile.closed().max_x() - d->profile.closed().min_x(), 19.15 - 2.83, 0.02);
  EXPECT_NEAR(d->profile.design().max_y(), 10.7 - 4.0, 0.05);
  EXPECT_NEAR(d->profile.design().min_y(), -3.0, 1e-9);
  // The crown is 6.7 m above the axis: a point 0.1 m below it is 0.1 m inside.
  const auto crown = d->locate({10.0, 0.0, d->profile.design().max_y() - 0.1});
  EXPECT_NEAR(crown.deviation, -0.1, 0.02);
}

TEST(TunnelDesign, MissingKeysNameTheFileLineAndKey) {
  auto node = parse_config("units: m\naxis:\n  type: straight\n  start: [0, 0, 0]\nprofile: {type: circular, radius_m: 5}\n", "bad.yaml");
  ASSERT_TRUE(node);
  auto d = parse_tunnel_design(*node);
  ASSERT_FALSE(d);
  EXPECT_NE(d.error().message.find("allowable_error_m"), std::string::npos) << d.error().message;
  node = parse_config("units: m\nallowable_error_m: 0.1\naxis:\n  type: straight\n  start: [0, 0, 0]\nprofile: {type: circular, radius_m: 5}\n",
                      "bad.yaml");
  d = parse_tunnel_design(*node);
  ASSERT_FALSE(d);
  EXPECT_NE(d.error().message.find("bad.yaml:4"), std::string::npos) << d.error().message;
  EXPECT_NE(d.error().message.find("'end'"), std::string::npos) << d.error().message;
  node = parse_config("units: ft\nallowable_error_m: 0.1\naxis: {type: straight, start: [0,0,0], end: [1,0,0]}\nprofile: {type: circular, radius_m: 5}\n",
                      "ft.yaml");
  EXPECT_FALSE(parse_tunnel_design(*node));
}

TEST(TunnelDesign, ToYamlReadsBackToTheSameDesign) {
  const auto a = parse(R"(units: m
allowable_error_m: 0.12
axis: {type: curved, start: [1, 2, 3], heading_deg: 10, radius_m: 400, length_m: 30, grade: -0.01}
profile: {type: horseshoe, arch_radius_m: 4.5, wall_height_m: 2, bottom_y_m: -1.8, open_bottom: false}
)");
  const auto b = parse(a.to_yaml());
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-5, 5);
  for (int i = 0; i < 50; ++i) {
    const Eigen::Vector3d p(u(rng) + 10, u(rng) + 5, u(rng));
    EXPECT_NEAR(a.locate(p).deviation, b.locate(p).deviation, 1e-5);
    EXPECT_NEAR(a.locate(p).s, b.locate(p).s, 1e-5);
  }
}
