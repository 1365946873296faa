// SPDX-License-Identifier: GPL-3.0-or-later
// The tunnel stages on synthetic clouds with known answers, and against slow references.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <set>
#include <numbers>
#include <random>

#include <png.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/tunnel/sections.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"
#include "lithoscan/processing/tunnel/surface.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::tunnel;

namespace {

// A straight 20 m tunnel along +x, circle of radius 5 cut 3 m below the axis, open bottom.
TunnelDesign circle_design(double allowable = 0.15, bool open = true) {
  auto node = parse_config(fmt::format("units: m\nallowable_error_m: {}\naxis: {{type: straight, start: [0, 0, 0], end: [20, 0, 0]}}\n"
                                       "profile: {{type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: {}}}\n",
                                       allowable, open ? "true" : "false"),
                           "design.yaml");
  return *parse_tunnel_design(*node);
}

// Point at chainage s, profile angle a (radians), deviation d, for the design above (l = -y, v = z).
Eigen::Vector3d wall_point(double s, double a, double d) { return {s, -(5.0 + d) * std::cos(a), (5.0 + d) * std::sin(a)}; }

std::vector<std::uint8_t> decode_png(const std::string& bytes, int& w, int& h) {
  png_image img{};
  img.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&img, bytes.data(), bytes.size())) return {};
  img.format = PNG_FORMAT_RGB;
  std::vector<std::uint8_t> px(PNG_IMAGE_SIZE(img));
  if (!png_image_finish_read(&img, nullptr, px.data(), 0, nullptr)) return {};
  w = static_cast<int>(img.width);
  h = static_cast<int>(img.height);
  return px;
}

}  // namespace

TEST(ModelFilter, KeepsTheBandAroundTheDesignAndSaysWhyOthersGo) {
  const auto d = circle_design();
  const double a = 1.0;  // about 57 degrees from the right springline
  std::vector<Eigen::Vector3d> pts{wall_point(5, a, 0.10), wall_point(5, a, -0.20), wall_point(5, a, 0.30), wall_point(5, a, -1.5),
                                   wall_point(-1, a, 0.0), wall_point(21, a, 0.0), Eigen::Vector3d(8, 0.5, -3.0)};
  std::vector<LocatedPoint> loc;
  std::vector<FilterReason> why;
  const auto c = model_filter(d, pts, 1.5 * 0.15, loc, why, 2);
  EXPECT_EQ(why[0], FilterReason::kept);
  EXPECT_NEAR(loc[0].deviation, 0.10, 1e-6);
  EXPECT_NEAR(loc[0].angle_deg, a * 180 / std::numbers::pi, 1e-3);
  EXPECT_NEAR(loc[0].u, 5.0 * (a - std::asin(-0.6)), 1e-4);  // developed length from the right end of the cut
  EXPECT_EQ(why[1], FilterReason::kept);
  EXPECT_EQ(why[2], FilterReason::too_far_outside);
  EXPECT_EQ(why[3], FilterReason::too_far_inside);
  EXPECT_EQ(why[4], FilterReason::outside_span);
  EXPECT_EQ(why[5], FilterReason::outside_span);
  EXPECT_EQ(why[6], FilterReason::open_bottom);
  EXPECT_EQ(c.kept, 2u);
  EXPECT_EQ(c.input, 7u);
  EXPECT_EQ(c.outside_span, 2u);
}

TEST(ImprovedVoxelFilter, KeepsPerVoxelTheOriginalPointNearestTheCentroid) {
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> u(0.0, 3.0);
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < 5000; ++i) pts.emplace_back(u(rng) + 1000.0, u(rng) - 50.0, u(rng));
  const double leaf = 0.37;
  const auto r = improved_voxel_filter(pts, leaf, VoxelAnchor::bounding_box);
  // Slow reference: group with a map keyed by the paper's (hx, hy, hz) from the bounding-box minimum.
  Eigen::Vector3d lo = pts[0];
  for (const auto& p : pts) lo = lo.cwiseMin(p);
  std::map<std::array<long, 3>, std::vector<std::uint32_t>> voxels;
  for (std::uint32_t i = 0; i < pts.size(); ++i) {
    const Eigen::Vector3d h = ((pts[i] - lo) / leaf).array().floor();
    voxels[{static_cast<long>(h.x()), static_cast<long>(h.y()), static_cast<long>(h.z())}].push_back(i);
  }
  // One kept point per voxel, a member of it, and none of its members nearer the centroid (two members
  // of a voxel are equally near their midpoint: either is right).
  EXPECT_EQ(r.voxels, voxels.size());
  ASSERT_EQ(r.kept.size(), voxels.size());
  std::set<std::array<long, 3>> seen;
  for (auto k : r.kept) {
    const Eigen::Vector3d h = ((pts[k] - lo) / leaf).array().floor();
    const std::array<long, 3> key{static_cast<long>(h.x()), static_cast<long>(h.y()), static_cast<long>(h.z())};
    EXPECT_TRUE(seen.insert(key).second);
    const auto& members = voxels.at(key);
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (auto i : members) c += pts[i];
    c /= static_cast<double>(members.size());
    double best = 1e300;
    for (auto i : members) best = std::min(best, (pts[i] - c).norm());
    EXPECT_NEAR((pts[k] - c).norm(), best, 1e-9);
  }
}

TEST(ImprovedVoxelFilter, AnchoredAtTheOriginItGroupsLikePclVoxelGrid) {
  // PCL's own test (test_filters.cpp): VoxelGrid with a 0.02 m leaf turns bun0.pcd into 103 points.
  auto bunny = formats::read_point_cloud(test::source_dir() / "tests/data/bun0.pcd");
  ASSERT_TRUE(bunny);
  EXPECT_EQ(improved_voxel_filter(bunny->cloud.points, 0.02, VoxelAnchor::origin).kept.size(), 103u);
}

TEST(ColourRamp, FollowsThePapersAnchorsAndRobustLimitsIgnoreOutliers) {
  const ColourRamp r{-0.2, 0.4};
  EXPECT_EQ(r(-0.2), (Rgb{0, 0, 255}));      // blue at the minimum
  EXPECT_EQ(r(-1e-9), (Rgb{0, 255, 255}));   // light blue just below zero
  EXPECT_EQ(r(0.0), (Rgb{255, 255, 0}));     // zero is yellow
  EXPECT_EQ(r(0.4), (Rgb{255, 0, 0}));       // red at the maximum
  EXPECT_EQ(r(0.2), (Rgb{255, 128, 0}));     // halfway: orange
  EXPECT_EQ(r(-0.1), (Rgb{0, 128, 255}));
  EXPECT_EQ(r(9.0), (Rgb{255, 0, 0}));       // beyond the limits: the end colours
  std::vector<float> v;
  for (int i = 0; i < 1000; ++i) v.push_back(static_cast<float>(i % 200 - 100) * 0.001f);
  v.push_back(5.0f);  // a construction stage missing from the design
  const auto plain = ramp_limits(v, RampLimits::min_max);
  const auto robust = ramp_limits(v, RampLimits::percentile, 1.0, 99.0);
  EXPECT_NEAR(plain.max, 5.0, 1e-6);
  EXPECT_LT(robust.max, 0.11);
  EXPECT_GT(robust.min, -0.11);
}

namespace {

struct Sheet {
  std::vector<Eigen::Vector3d> pts;
  std::vector<float> s, u, d;
};

// The wall of circle_design() sampled on a jittered grid, deviation a smooth field; points inside
// `hole` (s0, s1, a0, a1 in radians) left out.
Sheet sheet(const TunnelDesign& design, double spacing, std::array<double, 4> hole = {0, 0, 0, 0}) {
  Sheet sh;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> j(-0.3, 0.3);
  const double a_lo = std::asin(-0.6) + 0.02, a_hi = std::numbers::pi - std::asin(-0.6) - 0.02;
  for (double s = 0.05; s < 20.0; s += spacing) {
    for (double a = a_lo; a < a_hi; a += spacing / 5.0) {
      const double ss = s + j(rng) * spacing, aa = a + j(rng) * spacing / 5.0;
      if (ss >= hole[0] && ss <= hole[1] && aa >= hole[2] && aa <= hole[3]) continue;
      const double dev = 0.05 * std::sin(ss) * std::cos(2 * aa);
      const auto p = wall_point(ss, aa, dev);
      const auto loc = design.locate(p);
      sh.pts.push_back(p);
      sh.s.push_back(static_cast<float>(loc.s));
      sh.u.push_back(static_cast<float>(loc.u));
      sh.d.push_back(static_cast<float>(loc.deviation));
    }
  }
  return sh;
}

}  // namespace

TEST(Surface, AlphaSurfaceOfAScannedWallIsAManifoldFacingTheAxisOnTheSurface) {
  const auto design = circle_design();
  const auto sh = sheet(design, 0.1);
  SurfaceInput in{sh.pts, sh.s, sh.u, sh.d, &design, nullptr};
  SurfaceParams prm;
  prm.alpha_m = 0.12;
  prm.optimize = false;
  const auto r = reconstruct_surface(in, prm);
  ASSERT_GT(r.mesh.faces.size(), sh.pts.size());
  const auto m = processing::mesh::check_manifold(r.mesh);
  EXPECT_TRUE(m.manifold()) << m.to_json().dump();
  EXPECT_EQ(m.boundary_edges > 0, true);
  // Normals face the axis; face centres lie on the sampled surface (within the chord error).
  std::size_t inward = 0;
  for (const auto& f : r.mesh.faces) {
    const Eigen::Vector3d a = r.mesh.vertices[f[0]], b = r.mesh.vertices[f[1]], c = r.mesh.vertices[f[2]];
    const Eigen::Vector3d n = (b - a).cross(c - a);
    const Eigen::Vector3d centre = (a + b + c) / 3.0;
    const Eigen::Vector3d to_axis(0.0, -centre.y(), -centre.z());
    inward += n.dot(to_axis) > 0 ? 1 : 0;
    const double dev = 0.05 * std::sin(centre.x());  // bound of the field
    EXPECT_LT(std::fabs(design.locate(centre).deviation), std::fabs(dev) + 0.06);
  }
  EXPECT_EQ(inward, r.mesh.faces.size());
  // The area is the developed area of the sampled band (about 20 m x the arc length).
  const double arc = 5.0 * (std::numbers::pi - 2 * std::asin(-0.6) - 0.04);
  EXPECT_NEAR(processing::mesh::measure_quality(r.mesh).area, 20.0 * arc, 0.03 * 20.0 * arc);
}

TEST(Surface, OptimisationFillsScanShadowsAndLeavesOpeningsOpen) {
  const auto design = circle_design();
  const auto sh = sheet(design, 0.1, {9.0, 9.8, 1.2, 1.35});  // a 0.8 m x 0.75 m gap in the data
  SurfaceInput in{sh.pts, sh.s, sh.u, sh.d, &design, nullptr};
  SurfaceParams prm;
  prm.alpha_m = 0.12;
  auto plain = prm;
  plain.optimize = false;
  const auto before = reconstruct_surface(in, plain);
  const auto filled = reconstruct_surface(in, prm);
  EXPECT_EQ(filled.holes_filled, 1u);
  EXPECT_GT(filled.inserted_points, 20u);
  const double area_before = processing::mesh::measure_quality(before.mesh).area;
  const double area_after = processing::mesh::measure_quality(filled.mesh).area;
  // The gap is 0.8 m x 0.75 m; the hole reaches to the nearest samples around it (spacing 0.1 m).
  EXPECT_NEAR(area_after - area_before, 0.9 * 0.8, 0.12);
  EXPECT_TRUE(processing::mesh::check_manifold(filled.mesh).manifold());
  EXPECT_LT(processing::mesh::check_manifold(filled.mesh).boundary_edges, processing::mesh::check_manifold(before.mesh).boundary_edges);
  // With points seen beyond the design in the gap (a niche), the hole stays open.
  EvidenceGrid ev;
  ev.s0 = 0, ev.u0 = 0, ev.cell = 0.25, ev.ns = 80, ev.nu = 100;
  ev.outside.assign(static_cast<std::size_t>(ev.ns * ev.nu), 0);
  const double u0 = 5.0 * (1.2 - std::asin(-0.6)), u1 = 5.0 * (1.35 - std::asin(-0.6));
  for (double s = 9.0; s <= 9.8; s += 0.1) {
    for (double u = u0; u <= u1; u += 0.1) ev.mark(s, u);
  }
  in.evidence = &ev;
  const auto open = reconstruct_surface(in, prm);
  EXPECT_EQ(open.holes_filled, 0u);
  EXPECT_EQ(open.holes_open_openings, 1u);
  EXPECT_NEAR(processing::mesh::measure_quality(open.mesh).area, area_before, 1e-6);
}

TEST(Sections, AConstantOverbreakGivesItsAreaAndVolumePerStep) {
  const auto design = circle_design();
  SectionGrid grid(design, 2.0, 0.1);
  const double d0 = 0.12;
  const auto& curve = design.profile.design();
  const double arc = design.profile.surface_length();
  for (double s = 0.025; s < 20.0; s += 0.05) {
    for (double u = 0.025; u < arc; u += 0.05) {
      LocatedPoint p;
      p.s = static_cast<float>(s);
      p.u = static_cast<float>(u);
      p.deviation = static_cast<float>(d0);
      p.curvature = static_cast<float>(curve.nearest(curve.at(u).first).curvature);
      grid.add(p);
    }
  }
  const auto rows = grid.rows();
  ASSERT_EQ(rows.size(), 10u);
  // Area between the circles of radius 5 and 5 + d0 over the arc's angle: arc (d0 + d0^2 / 10).
  const double area = arc * (d0 + d0 * d0 / 10.0);
  for (const auto& r : rows) {
    EXPECT_NEAR(r.overbreak_area_m2, area, 0.01 * area);
    EXPECT_NEAR(r.overbreak_volume_m3, 2.0 * area, 0.02 * area);
    EXPECT_DOUBLE_EQ(r.underbreak_area_m2, 0.0);
    EXPECT_NEAR(r.max_overbreak_m, d0, 1e-6);
    EXPECT_NEAR(r.mean_deviation_m, d0, 1e-6);
    EXPECT_GT(r.coverage_pct, 99.0);
  }
  test::TempDir dir;
  ASSERT_TRUE(write_sections_csv(dir / "s.csv", rows));
  const auto text = read_file(dir / "s.csv");
  ASSERT_TRUE(text);
  EXPECT_EQ(std::count(text->begin(), text->end(), '\n'), 12);  // a comment, the header and 10 rows
}

TEST(DeviationMap, PixelsCarryTheRampColourOfTheirPointsAndTheImageHasAScaleBar) {
  const auto design = circle_design();
  DeviationMap map(design, 0.1, 1.0);
  // Over-break at chainage 5, under-break at chainage 15, around the crown.
  for (double s = 4.0; s < 6.0; s += 0.02) {
    for (double a = 80; a < 100; a += 0.2) map.add(LocatedPoint{static_cast<float>(s), 0, static_cast<float>(a), 0.2f, 0});
  }
  for (double s = 14.0; s < 16.0; s += 0.02) {
    for (double a = 80; a < 100; a += 0.2) map.add(LocatedPoint{static_cast<float>(s), 0, static_cast<float>(a), -0.2f, 0});
  }
  auto png = map.render_png(ColourRamp{-0.2, 0.2}, "TEST");
  ASSERT_TRUE(png);
  int w = 0, h = 0;
  const auto px = decode_png(*png, w, h);
  ASSERT_FALSE(px.empty());
  EXPECT_EQ(w, 90 + map.width() + 190);
  EXPECT_EQ(h, 44 + map.height() + 60);
  const double a1 = 180.0 - std::asin(-0.6) * 180 / std::numbers::pi;  // top row: the left end of the arc
  auto at = [&](double s, double a) {
    const int x = 90 + static_cast<int>(s / 0.1), y = 44 + static_cast<int>((a1 - a) / 1.0);
    const std::size_t o = (static_cast<std::size_t>(y) * static_cast<std::size_t>(w) + static_cast<std::size_t>(x)) * 3;
    return Rgb{px[o], px[o + 1], px[o + 2]};
  };
  EXPECT_EQ(at(5.0, 90.0), (Rgb{255, 0, 0}));
  EXPECT_EQ(at(15.0, 90.0), (Rgb{0, 0, 255}));
  EXPECT_EQ(at(10.0, 90.0), (Rgb{222, 222, 222}));  // no data
  // The scale bar, right of the map: red at its top, blue at its bottom.
  bool red = false, blue = false;
  for (int y = 0; y < h; ++y) {
    const std::size_t o = (static_cast<std::size_t>(y) * static_cast<std::size_t>(w) + static_cast<std::size_t>(90 + map.width() + 40)) * 3;
    red |= px[o] == 255 && px[o + 1] < 10 && px[o + 2] == 0;
    blue |= px[o] == 0 && px[o + 1] < 10 && px[o + 2] == 255;
  }
  EXPECT_TRUE(red && blue);
}

TEST(TruthMetrics, CountClutterRemovedWallKeptAndDeviationError) {
  TruthInput t;
  t.label_names = {"wall", "floor", "scaffolding", "person", "vehicle", "stray", "face", "outside", "opening"};
  t.label = {0, 0, 0, 0, 1, 1, 2, 7};
  t.true_deviation = {0.01f, 0.02f, 0.03f, 0.04f, 0, 0, 0, 0};
  t.range_noise_m = 0.002;
  const std::vector<std::uint8_t> kept{1, 1, 1, 0, 0, 1, 0, 1};
  const std::vector<std::uint64_t> index{0, 1, 2, 5, 7};
  const std::vector<float> dev{0.012f, 0.018f, 0.03f, 0.5f, 0.0f};
  const auto j = truth_metrics(t, kept, index, dev);
  EXPECT_NEAR(j["wall_retention_pct"].get<double>(), 75.0, 1e-9);
  EXPECT_NEAR(j["clutter_recall_pct"].get<double>(), 100.0 * 2 / 3, 1e-9);  // one floor point kept
  EXPECT_NEAR(j["deviation_error"]["rms_m"].get<double>(), std::sqrt((0.002 * 0.002 + 0.002 * 0.002) / 3), 1e-6);
  EXPECT_EQ(j["labels"]["outside"]["kept"].get<int>(), 1);
  EXPECT_FALSE(j["targets"]["wall_retention_at_least_99_pct"].get<bool>());
  EXPECT_TRUE(j["targets"]["deviation_rms_at_most_1_5_noise"].get<bool>());
}

TEST(TunnelConsumer, RefusesAnEmptyCloudAndACloudAwayFromTheAxis) {
  test::TempDir dir;
  {
    TunnelConsumer c(circle_design(), TunnelParams{});
    auto r = c.finish(dir / "a", {});
    ASSERT_FALSE(r);
    EXPECT_EQ(r.error().code, Errc::invalid_argument);
  }
  TunnelConsumer c(circle_design(), TunnelParams{});
  PointSector s;
  for (int i = 0; i < 1000; ++i) s.points.points.push_back(wall_point(i * 0.02, 1.0, 0.0) + Eigen::Vector3d(0, 1000.0, 0));
  ASSERT_TRUE(c.consume(s));
  auto r = c.finish(dir / "b", {});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("does not lie along the design's axis"), std::string::npos) << r.error().message;
  EXPECT_FALSE(std::filesystem::exists(dir / "b"));
}

TEST(TunnelConsumer, SectorsInGiveEveryOutputAndTheCountsAddUp) {
  const auto design = circle_design();
  const auto sh = sheet(design, 0.05);
  TunnelParams p;
  p.alpha_m = 0.12;
  TunnelConsumer c(design, p);
  for (std::size_t b = 0; b < sh.pts.size(); b += 5000) {
    PointSector s;
    for (std::size_t i = b; i < std::min(sh.pts.size(), b + 5000); ++i) s.points.points.push_back(sh.pts[i]);
    s.points.points.push_back(Eigen::Vector3d(3.0, 0.0, 0.0));  // clutter on the axis
    ASSERT_TRUE(c.consume(s));
  }
  EXPECT_TRUE(c.preview_png());
  test::TempDir dir;
  std::vector<std::string> stages;
  auto r = c.finish(dir.path(), [&](const processing::StageProgress& sp) { stages.push_back(sp.stage); });
  ASSERT_TRUE(r) << r.error().message;
  for (const char* f : {"deviation.ply", "mesh.ply", "sections.csv", "deviation-map.png", "report.json"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / f)) << f;
  }
  const auto& rep = r->report;
  EXPECT_EQ(rep["counts"]["model_filter_kept"].get<std::size_t>(), sh.pts.size());
  EXPECT_EQ(rep["counts"]["model_filter_dropped"]["too_far_inside"].get<std::size_t>(), (sh.pts.size() + 4999) / 5000);
  EXPECT_TRUE(rep["mesh"]["manifold"]["manifold"].get<bool>());
  EXPECT_EQ(rep["unit"], "m");
  auto dev = formats::read_point_cloud(dir / "deviation.ply");
  ASSERT_TRUE(dev);
  ASSERT_EQ(dev->cloud.size(), sh.pts.size());
  const ColourRamp ramp{rep["colour_limits_m"]["min"].get<double>(), rep["colour_limits_m"]["max"].get<double>()};
  for (std::size_t i = 0; i < dev->cloud.size(); i += 101) {
    EXPECT_EQ(dev->cloud.colors[i], ramp(static_cast<double>(dev->cloud.scalars.at("deviation")[i])));
  }
  EXPECT_FALSE(stages.empty());
}
