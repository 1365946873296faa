// SPDX-License-Identifier: GPL-3.0-or-later
// The sets analysis's pieces on synthetic data with known answers: pole clustering and Fisher statistics
// against slow, obviously correct references (a brute-force search of the density, the textbook
// formulas), the stereonet's projection at known pixels, DSE spacing and Palmstrom's block volume.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/sets/stereonet.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::sets;

namespace {


// A Fisher-distributed unit vector around `mean` (Wood 1994: w = 1 + log(u + (1 - u) e^-2k) / k).
Eigen::Vector3d fisher_sample(std::mt19937_64& rng, const Eigen::Vector3d& mean, double kappa) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double u = u01(rng);
  const double w = 1.0 + std::log(u + (1.0 - u) * std::exp(-2.0 * kappa)) / kappa;
  const double phi = 2.0 * std::numbers::pi * u01(rng);
  const Eigen::Vector3d a = mean.unitOrthogonal(), b = mean.cross(a);
  const double s = std::sqrt(std::max(0.0, 1.0 - w * w));
  return (w * mean + s * (std::cos(phi) * a + std::sin(phi) * b)).normalized();
}

struct Population {
  Eigen::Vector3d mean;
  double kappa;
  int n;
};

std::vector<Pole> sample(const std::vector<Population>& pops, std::uint64_t seed, std::vector<int>* truth = nullptr) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> area(0.1, 2.0);
  std::bernoulli_distribution flip(0.5);
  std::vector<Pole> poles;
  for (std::size_t k = 0; k < pops.size(); ++k) {
    for (int i = 0; i < pops[k].n; ++i) {
      Eigen::Vector3d n = fisher_sample(rng, pops[k].mean, pops[k].kappa);
      if (flip(rng)) n = -n;  // poles are axes: the sign must not matter
      poles.push_back({n, area(rng)});
      if (truth) truth->push_back(static_cast<int>(k));
    }
  }
  return poles;
}

// The slow reference: the density's local maxima by brute force, a 1.5 deg grid over the upper
// hemisphere, then a 0.05 deg grid around each maximum.
std::vector<Eigen::Vector3d> brute_force_peaks(const std::vector<Pole>& poles, double kappa, double min_density) {
  auto dir = [](double dip, double dd) { return normal_of(dip, dd); };
  const double step = 1.5;
  const int nd = static_cast<int>(90.0 / step) + 1, na = static_cast<int>(360.0 / step);
  std::vector<double> f(static_cast<std::size_t>(nd * na));
  for (int i = 0; i < nd; ++i)
    for (int j = 0; j < na; ++j) f[static_cast<std::size_t>(i * na + j)] = pole_density(poles, dir(i * step, j * step), kappa);
  std::vector<Eigen::Vector3d> peaks;
  for (int i = 0; i < nd; ++i) {
    for (int j = 0; j < na; ++j) {
      const double v = f[static_cast<std::size_t>(i * na + j)];
      if (v < min_density) continue;
      bool max = true;
      for (int di = -1; di <= 1 && max; ++di)
        for (int dj = -1; dj <= 1; ++dj) {
          int ii = i + di, jj = (j + dj + na) % na;
          if (ii < 0 || ii >= nd || (di == 0 && dj == 0)) continue;
          if (f[static_cast<std::size_t>(ii * na + jj)] > v) max = false;
        }
      if (!max) continue;
      Eigen::Vector3d best = dir(i * step, j * step);
      double bv = v;
      for (double a = -2 * step; a <= 2 * step; a += 0.05)
        for (double b = -2 * step; b <= 2 * step; b += 0.05) {
          const Eigen::Vector3d x = dir(std::clamp(i * step + a, 0.0, 90.0), j * step + b);
          const double fx = pole_density(poles, x, kappa);
          if (fx > bv) bv = fx, best = x;
        }
      bool dup = false;
      for (const auto& p : peaks) dup = dup || axial_angle_deg(p, best) < 3.0;
      if (!dup) peaks.push_back(best);
    }
  }
  return peaks;
}

}  // namespace

TEST(SetsOrientation, DipAndDipDirectionRoundTrip) {
  for (double dip : {0.0, 10.0, 45.0, 80.0, 90.0}) {
    for (double dd : {0.0, 45.0, 135.0, 200.0, 359.0}) {
      const auto o = orientation_of(normal_of(dip, dd));
      EXPECT_NEAR(o.dip_deg, dip, 1e-9);
      if (dip > 0 && dip < 90) {
        EXPECT_NEAR(o.dip_direction_deg, dd, 1e-9);
      }
      EXPECT_NEAR(orientation_of(-normal_of(dip, dd)).dip_deg, dip, 1e-9);  // either sign
    }
  }
  // A plane dipping 30 deg to the east has its upward normal leaning east.
  const Eigen::Vector3d n = normal_of(30, 90);
  EXPECT_GT(n.x(), 0.4);
  EXPECT_NEAR(n.y(), 0.0, 1e-12);
}

TEST(SetsClustering, FindsThreeKnownSetsAtTheBruteForceDensityPeaks) {
  const std::vector<Population> pops{{normal_of(75, 150), 80, 120}, {normal_of(70, 235), 60, 90}, {normal_of(35, 185), 120, 150}};
  std::vector<int> truth;
  const auto poles = sample(pops, 7, &truth);
  ClusterParams cp;
  auto c = cluster_poles(poles, cp);
  ASSERT_TRUE(c) << c.error().message;
  ASSERT_EQ(c->means.size(), 3u);
  const double kappa = 1.0 / std::pow(cp.bandwidth_deg * kDeg, 2);
  double top = 0.0;
  for (const auto& p : c->peak_density) top = std::max(top, p);
  const auto reference = brute_force_peaks(poles, kappa, 0.2 * top);
  ASSERT_EQ(reference.size(), 3u);
  // Each density peak agrees with the brute-force maximum within the reference's resolution.
  for (const auto& r : reference) {
    double best = 90.0;
    for (const auto& p : c->peaks) best = std::min(best, axial_angle_deg(p, r));
    EXPECT_LT(best, 0.2);
  }
  // Each set's mean is the area-weighted mean of its population's samples (the reference, from the known
  // membership), and that is within its sampling error (3 x alpha95 = 140 / sqrt(kappa n)) of the mean.
  for (std::size_t k = 0; k < pops.size(); ++k) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < poles.size(); ++i) {
      if (truth[i] != static_cast<int>(k)) continue;
      sum += poles[i].weight * (poles[i].normal.dot(pops[k].mean) < 0 ? Eigen::Vector3d(-poles[i].normal) : poles[i].normal);
    }
    double best = 90.0;
    for (const auto& m : c->means) best = std::min(best, axial_angle_deg(m, sum));
    EXPECT_LT(best, 0.3);
    EXPECT_LT(axial_angle_deg(sum, pops[k].mean), 3.0 * 140.0 / std::sqrt(pops[k].kappa * pops[k].n));
  }
  // Assignment: every pole within 3 / sqrt(kappa) of its population lands in that population's set.
  std::vector<int> set_of(3, -1);
  for (std::size_t k = 0; k < 3; ++k) {
    double best = 90.0;
    for (std::size_t s = 0; s < 3; ++s) {
      const double a = axial_angle_deg(c->means[s], pops[k].mean);
      if (a < best) best = a, set_of[k] = static_cast<int>(s);
    }
  }
  std::size_t right = 0;
  for (std::size_t i = 0; i < poles.size(); ++i) right += c->assignment[i] == set_of[static_cast<std::size_t>(truth[i])] ? 1 : 0;
  EXPECT_GT(static_cast<double>(right) / static_cast<double>(poles.size()), 0.97);
}

TEST(SetsClustering, ForcedCountIsObeyedAndTooManyIsRefused) {
  const auto poles = sample({{normal_of(60, 100), 100, 60}, {normal_of(20, 300), 100, 60}}, 3);
  ClusterParams cp;
  cp.sets = 3;
  auto c = cluster_poles(poles, cp);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->means.size(), 3u);
  for (int a : c->assignment) EXPECT_GE(a, 0);  // a forced count takes every pole
  cp.sets = 1;
  c = cluster_poles(poles, cp);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->means.size(), 1u);
  cp.sets = 200;
  const auto refused = cluster_poles(poles, cp);
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, Errc::invalid_argument);
  EXPECT_NE(refused.error().message.find("more than the 120 facets"), std::string::npos) << refused.error().message;
  // No poles, no sets (and no crash).
  cp.sets = 0;
  c = cluster_poles(std::vector<Pole>{}, cp);
  ASSERT_TRUE(c);
  EXPECT_TRUE(c->means.empty());
}

TEST(SetsFisher, StatisticsMatchTheTextbookFormulasAndTheKnownKappa) {
  for (double kappa : {20.0, 50.0, 200.0}) {
    const Eigen::Vector3d mean = normal_of(40, 120);
    auto poles = sample({{mean, kappa, 3000}}, static_cast<std::uint64_t>(kappa));
    for (auto& p : poles) p.weight = 1.0;
    const auto s = fisher_stats(poles);
    // The reference: flip to the true mean's side, R = |sum|, k = (N - 1) / (N - R).
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (const auto& p : poles) sum += p.normal.dot(mean) < 0 ? Eigen::Vector3d(-p.normal) : p.normal;
    const double N = static_cast<double>(poles.size()), R = sum.norm();
    EXPECT_NEAR(s.resultant, R, 1e-6 * N);
    EXPECT_NEAR(s.k, (N - 1) / (N - R), 1e-6 * s.k);
    EXPECT_NEAR(s.k, kappa, 0.08 * kappa);  // 3000 samples: the estimate's error is ~2 %
    EXPECT_NEAR(s.weighted_k, s.k, 0.02 * s.k);  // equal weights
    EXPECT_LT(axial_angle_deg(s.mean, mean), 3.0 * s.alpha95_deg);
    const double a95 = std::acos(1.0 - (N - R) / R * (std::pow(20.0, 1.0 / (N - 1)) - 1.0)) / kDeg;
    EXPECT_NEAR(s.alpha95_deg, a95, 1e-9);
  }
}

TEST(SetsSpacing, SuccessiveOffsetsAlongTheNormalWithPiecesOfOnePlaneJoined) {
  const Eigen::Vector3d n = normal_of(30, 90);
  const Eigen::Vector3d t = n.unitOrthogonal();
  // Planes at offsets 0, 1, 3, 3.5 along the mean normal, each facet's own normal tilted 3 deg about t'
  // (so its offset changes along it). Offset 1 is one plane seen in two pieces 2 m apart: their
  // offsets differ by 2 sin 3 deg = 0.1 m, yet each lies on the other's plane.
  const Eigen::Vector3d axis = n.cross(t).normalized();
  const Eigen::Vector3d tilted = Eigen::AngleAxisd(3.0 * kDeg, axis) * n;
  const Eigen::Vector3d along = tilted.cross(axis).normalized();  // in the tilted plane
  std::vector<Eigen::Vector3d> c, nn;
  for (double d : {3.0, 0.0, 3.5}) {
    c.push_back(d * n + 0.7 * d * axis);
    nn.push_back(tilted);
  }
  c.push_back(1.0 * n);
  nn.push_back(tilted);
  c.push_back(1.0 * n + 2.0 * along);
  nn.push_back(tilted);
  const auto s = normal_spacing(c, nn, n, 0.02, 4);
  EXPECT_EQ(s.planes, 4u);
  ASSERT_EQ(s.values_m.size(), 3u);
  const double piece = n.dot(2.0 * along) / 2.0;  // the joined plane's offset is its pieces' mean
  EXPECT_NEAR(s.values_m[0], 1.0 + piece, 1e-12);
  EXPECT_NEAR(s.values_m[1], 2.0 - piece, 1e-12);
  EXPECT_NEAR(s.values_m[2], 0.5, 1e-12);
  EXPECT_NEAR(s.mean_m, 3.5 / 3.0, 1e-12);  // the mean telescopes: first to last over the gaps
  std::size_t counted = 0;
  for (auto h : s.histogram) counted += h;
  EXPECT_EQ(counted, 3u);
  // Two parallel facets 1 cm apart are one plane at join 2 cm, two at join 5 mm.
  const std::vector<Eigen::Vector3d> close{Eigen::Vector3d::Zero(), 0.01 * n}, normals{n, n};
  EXPECT_EQ(normal_spacing(close, normals, n, 0.02).planes, 1u);
  EXPECT_EQ(normal_spacing(close, normals, n, 0.005).planes, 2u);
  EXPECT_TRUE(normal_spacing(std::vector<Eigen::Vector3d>{n}, std::vector<Eigen::Vector3d>{n}, n, 0.02).values_m.empty());
}

TEST(SetsBlockSize, ThreeSetsUseTheirAnglesFewerUseBeta) {
  const std::vector<Eigen::Vector3d> orth{Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitY(), Eigen::Vector3d::UnitZ()};
  const std::vector<double> s{1.0, 2.0, 3.0};
  auto b = block_size(s, orth);
  EXPECT_EQ(b.method, "three sets");
  EXPECT_NEAR(b.vb_m3, 6.0, 1e-12);
  EXPECT_NEAR(b.jv_per_m3, 1.0 + 0.5 + 1.0 / 3.0, 1e-12);
  // Oblique sets make bigger blocks: 60 deg between the first two.
  const std::vector<Eigen::Vector3d> oblique{Eigen::Vector3d::UnitX(), Eigen::Vector3d(0.5, std::sqrt(3.0) / 2, 0), Eigen::Vector3d::UnitZ()};
  EXPECT_NEAR(block_size(s, oblique).vb_m3, 6.0 / std::sin(60 * kDeg), 1e-9);
  const std::vector<double> two{0.5, 0.25};
  b = block_size(two, std::vector<Eigen::Vector3d>{orth[0], orth[1]});
  EXPECT_EQ(b.method, "beta Jv^-3");
  EXPECT_NEAR(b.beta, 36.0, 0);
  EXPECT_NEAR(b.vb_m3, 36.0 / std::pow(6.0, 3), 1e-12);
  EXPECT_EQ(block_size(std::vector<double>{}, std::vector<Eigen::Vector3d>{}).method, "none");
}

TEST(Stereonet, KnownPolesProjectToKnownPixels) {
  NetGeometry net{400, 400, 300};
  // A horizontal plane: its pole is vertical, at the centre.
  auto p = project_pole(0, 0, net);
  EXPECT_NEAR(p.x(), 400, 1e-9);
  EXPECT_NEAR(p.y(), 400, 1e-9);
  // A vertical plane striking east-west, dipping north: its pole is horizontal, pointing south (bottom).
  p = project_pole(90, 0, net);
  EXPECT_NEAR(p.x(), 400, 1e-9);
  EXPECT_NEAR(p.y(), 700, 1e-9);
  // Dipping east: pole horizontal to the west (left).
  p = project_pole(90, 90, net);
  EXPECT_NEAR(p.x(), 100, 1e-9);
  EXPECT_NEAR(p.y(), 400, 1e-9);
  // Dip 45 towards the south: pole plunges 45 to the north, at R sqrt(2) sin(22.5 deg) above the centre.
  p = project_pole(45, 180, net);
  EXPECT_NEAR(p.x(), 400, 1e-9);
  EXPECT_NEAR(p.y(), 400 - 300 * std::sqrt(2.0) * std::sin(22.5 * kDeg), 1e-9);
  // Equal area: a small circle of 30 deg around the vertical holds 1 - cos 30 of the hemisphere, so its
  // radius is R sqrt(1 - cos 30).
  p = project_line(Eigen::Vector3d(std::sin(30 * kDeg), 0, -std::cos(30 * kDeg)), net);
  EXPECT_NEAR(p.x() - 400, 300 * std::sqrt(1 - std::cos(30 * kDeg)), 1e-9);
  // unproject inverts the projection.
  for (double dip : {5.0, 40.0, 85.0})
    for (double dd : {10.0, 100.0, 250.0}) {
      const Eigen::Vector2d px = project_pole(dip, dd, net);
      const auto d = unproject(px, net);
      ASSERT_TRUE(d);
      EXPECT_LT(axial_angle_deg(*d, normal_of(dip, dd)), 1e-6);
    }
  EXPECT_FALSE(unproject({400, 99}, net));
}

TEST(Stereonet, DrawsEachSetsPoleInItsColourWhereTheProjectionPutsIt) {
  SetsResult r;
  Facet f;
  f.normal = normal_of(60, 210);
  f.area_m2 = 1.0;
  f.set = 0;
  f.orientation = orientation_of(f.normal);
  r.facets.facets.push_back(f);
  SetSummary s;
  s.fisher.mean = f.normal;
  s.orientation = f.orientation;
  s.colour = set_colour(0);
  s.facets = 1;
  r.sets.push_back(s);
  StereonetOptions opt;
  const auto cv = draw_stereonet(r, opt);
  // The net's geometry as draw_stereonet lays it out (documented there): radius (size - 90) / 2.
  NetGeometry net;
  net.radius = (opt.size_px - 90) / 2.0;
  net.cx = 45 + net.radius;
  net.cy = 50 + 20 + net.radius;
  const Eigen::Vector2d p = project_pole(60, 210, net);
  const Rgb at = cv.at(static_cast<int>(p.x()), static_cast<int>(p.y()));
  EXPECT_EQ(at, set_colour(0));
  // The opposite side of the net has no pole there.
  const Rgb away = cv.at(static_cast<int>(2 * net.cx - p.x()), static_cast<int>(2 * net.cy - p.y()));
  EXPECT_NE(away, set_colour(0));
}
