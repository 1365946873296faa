// SPDX-License-Identifier: GPL-3.0-or-later
// Issue 22's lining thickness and georeferencing parts: the simulator's lined wall against its own
// thickness field, the thickness measurement on analytic BEFORE/AFTER surfaces, control-point
// transforms recovered in closed form, and the CRS through LAS (WKT VLR) and E57 (coordinateMetadata).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <random>

#include <Eigen/Geometry>

#include "lithoscan/core/config.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/processing/tunnel/georef.hpp"
#include "lithoscan/processing/tunnel/thickness.hpp"
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"
#include "test_support.hpp"

using namespace lithoscan;
namespace tun = lithoscan::processing::tunnel;

namespace {

// A 20 m straight tunnel along +x, radius 4.5 m, floor 2.5 m below the axis, no clutter.
std::string lined_scene_yaml(bool lining) {
  std::string y = R"(type: tunnel
design:
  units: m
  allowable_error_m: 0.15
  axis: {type: straight, start: [0, 0, 0], end: [20, 0, 0]}
  profile: {type: circular, radius_m: 4.5, bottom_y_m: -2.5, open_bottom: true}
clutter: {scaffolding: 0, people: 0, vehicles: 0, stray_fraction: 0.0}
)";
  if (lining) {
    y += "lining: {thickness_m: [0.10, 0.30], wavelength_m: 4.0, thin_patches: [{chainage_m: 10, angle_deg: 90, length_m: 1.5, width_m: 1.2, "
         "thickness_m: 0.04}]}\n";
  }
  return y;
}

sim::TunnelScene make_lined_scene(bool lining) {
  auto node = parse_config(lined_scene_yaml(lining), "scene.yaml");
  EXPECT_TRUE(node) << node.error().message;
  auto p = sim::parse_tunnel_scene(*node, 7);
  EXPECT_TRUE(p) << p.error().message;
  return sim::TunnelScene(std::move(*p));
}

TunnelDesign straight_design() {
  auto node = parse_config(R"(units: m
allowable_error_m: 0.15
crs: 25832
axis: {type: straight, start: [0, 0, 0], end: [20, 0, 0]}
profile: {type: circular, radius_m: 4.5, bottom_y_m: -2.5, open_bottom: true}
)",
                           "design.yaml");
  EXPECT_TRUE(node);
  auto d = parse_tunnel_design(*node);
  EXPECT_TRUE(d) << d.error().message;
  return std::move(*d);
}

}  // namespace

TEST(LiningScene, TheLinedWallLiesTheTrueThicknessInsideTheExcavatedOneAlongTheDesignNormal) {
  const auto bare = make_lined_scene(false);
  const auto lined = make_lined_scene(true);
  EXPECT_FALSE(bare.has_thickness_truth());
  EXPECT_TRUE(lined.has_thickness_truth());
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> s_of(2.0, 18.0), a_of(0.0, 180.0);
  double tmin = 1e9, tmax = -1e9;
  for (int k = 0; k < 200; ++k) {
    // A radial ray from the axis is the design normal of a circular profile: the two walls' ranges
    // differ by the thickness itself.
    const double s = s_of(rng), a = a_of(rng) * std::numbers::pi / 180.0;
    if (std::fabs(s - 10.0) < 1.0) continue;  // the thin patch, below
    const Eigen::Vector3d origin(s, 0.0, 0.0), dir(0.0, std::cos(a), std::sin(a));
    const auto h0 = bare.cast(origin, dir, 50.0);
    const auto h1 = lined.cast(origin, dir, 50.0);
    ASSERT_TRUE(h0 && h1);
    ASSERT_EQ(h1->label, sim::kWall);
    ASSERT_TRUE(std::isfinite(h1->thickness));
    EXPECT_TRUE(std::isnan(h0->thickness));
    EXPECT_NEAR(h0->range_m - h1->range_m, static_cast<double>(h1->thickness), 1e-4) << "s " << s << " angle " << a;
    tmin = std::min(tmin, static_cast<double>(h1->thickness));
    tmax = std::max(tmax, static_cast<double>(h1->thickness));
  }
  EXPECT_GE(tmin, 0.10 - 1e-6);
  EXPECT_LE(tmax, 0.30 + 1e-6);
  EXPECT_GT(tmax - tmin, 0.05);  // a field, not a constant
  // The thin patch at the crown of chainage 10.
  const auto h = lined.cast(Eigen::Vector3d(10.0, 0.0, 0.0), Eigen::Vector3d::UnitZ(), 50.0);
  ASSERT_TRUE(h);
  EXPECT_NEAR(static_cast<double>(h->thickness), 0.04, 1e-6);
}

TEST(Thickness, ExactSurfacesGiveTheirThicknessAndTheAreaBelowTheMinimum) {
  // BEFORE: the wall at deviation f(s, u); AFTER: at f - t(s, u) with t = 0.2 m except a 2 m x 1 m
  // patch of 0.05 m. Dense, noise-free samples: thickness within 1 mm, the patch's area within 10 %.
  const TunnelDesign design = straight_design();
  auto f = [](double s, double u) { return 0.03 * std::sin(s / 1.7) * std::cos(u / 2.3); };
  const double us = design.profile.surface_length();
  auto t_of = [&](double s, double u) { return (std::fabs(s - 8.0) < 1.0 && std::fabs(u - 0.5 * us) < 0.5) ? 0.05 : 0.2; };
  std::vector<Eigen::Vector3d> before, after;
  std::vector<double> truth;
  for (double s = 0.5; s < 19.5; s += 0.025) {
    for (double u = 0.3; u < us - 0.3; u += 0.025) {
      before.push_back(design.surface_point(s, u + 0.0125, f(s, u + 0.0125)));
      after.push_back(design.surface_point(s + 0.0125, u, f(s + 0.0125, u) - t_of(s + 0.0125, u)));
      truth.push_back(t_of(s + 0.0125, u));
    }
  }
  tun::ThicknessParams prm;
  prm.min_thickness_m = 0.1;
  prm.fit_radius_m = 0.05;
  auto c = tun::ThicknessConsumer::create(design, prm, before);
  ASSERT_TRUE(c) << c.error().message;
  PointSector sector;
  sector.points.points = after;
  ASSERT_TRUE((*c)->consume(sector));
  test::TempDir dir;
  auto out = (*c)->finish(dir.path(), {});
  ASSERT_TRUE(out) << out.error().message;
  const auto& r = out->report;
  EXPECT_EQ(r["counts"]["thickness_points"].get<std::size_t>(), after.size() - r["counts"]["after_without_before_support"].get<std::size_t>());
  EXPECT_GT(r["counts"]["thickness_points"].get<double>(), 0.98 * static_cast<double>(after.size()));
  // Away from the patch's edges every point has its thickness.
  int checked = 0;
  for (std::size_t i = 0; i < after.size(); i += 97) {
    const auto d = design.locate(after[i]);
    const bool near_edge = std::fabs(std::fabs(d.s - 8.0) - 1.0) < 0.1 && std::fabs(d.u - 0.5 * us) < 0.6;
    const bool near_edge2 = std::fabs(std::fabs(d.u - 0.5 * us) - 0.5) < 0.1 && std::fabs(d.s - 8.0) < 1.1;
    if (near_edge || near_edge2) continue;
    const float t = (*c)->thickness_at(static_cast<float>(d.s), static_cast<float>(d.u), static_cast<float>(d.deviation));
    EXPECT_NEAR(static_cast<double>(t), truth[i], 1e-3) << d.s << " " << d.u;
    ++checked;
  }
  EXPECT_GT(checked, 500);
  EXPECT_NEAR(r["areas_m2"]["below_min"].get<double>(), 2.0, 0.2);
  EXPECT_NEAR(r["thickness"]["p50_m"].get<double>(), 0.2, 1e-3);
  for (const char* file : {"thickness.ply", "thickness-map.png", "sections.csv", "report.json"}) EXPECT_TRUE(std::filesystem::exists(dir.path() / file)) << file;
}

TEST(Thickness, RefusesBeforeOffTheDesignAndAfterThatDoesNotOverlap) {
  const TunnelDesign design = straight_design();
  std::vector<Eigen::Vector3d> far = {Eigen::Vector3d(100, 100, 100), Eigen::Vector3d(101, 100, 100)};
  auto bad = tun::ThicknessConsumer::create(design, {}, far);
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("BEFORE does not lie along"), std::string::npos) << bad.error().message;
  // BEFORE over chainage 0-8, AFTER over 12-20.
  std::vector<Eigen::Vector3d> before, after;
  for (double s = 0.5; s < 8; s += 0.05) {
    for (double u = 1; u < 10; u += 0.05) before.push_back(design.surface_point(s, u, 0.0));
  }
  for (double s = 12; s < 19.5; s += 0.05) {
    for (double u = 1; u < 10; u += 0.05) after.push_back(design.surface_point(s, u, -0.2));
  }
  auto c = tun::ThicknessConsumer::create(design, {}, before);
  ASSERT_TRUE(c) << c.error().message;
  PointSector sector;
  sector.points.points = after;
  ASSERT_TRUE((*c)->consume(sector));
  test::TempDir dir;
  auto out = (*c)->finish(dir.path(), {});
  ASSERT_FALSE(out);
  EXPECT_NE(out.error().message.find("do not overlap"), std::string::npos) << out.error().message;
  EXPECT_EQ(out.error().code, Errc::invalid_argument);
}

TEST(Georeference, RecoversAKnownRigidAndSimilarityTransformWithResiduals) {
  const Eigen::Matrix3d rot = (Eigen::AngleAxisd(0.7, Eigen::Vector3d(0.2, -0.3, 1.0).normalized())).toRotationMatrix();
  const Eigen::Vector3d tr(512345.25, 5234567.5, 431.0);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0.0, 0.001);
  std::uniform_real_distribution<double> pos(-30.0, 30.0);
  for (const double scale : {1.0, 1.0003}) {
    std::vector<tun::ControlPoint> pts;
    for (int i = 0; i < 8; ++i) {
      tun::ControlPoint p;
      p.id = "T" + std::to_string(i);
      p.scan = Eigen::Vector3d(pos(rng), pos(rng), 0.2 * pos(rng));
      p.world = scale * (rot * p.scan) + tr + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
      pts.push_back(p);
    }
    const auto model = scale == 1.0 ? tun::GeorefModel::rigid : tun::GeorefModel::similarity;
    auto g = tun::fit_georeference(pts, model);
    ASSERT_TRUE(g) << g.error().message;
    EXPECT_LT((g->rotation - rot).norm(), 1e-4);
    EXPECT_NEAR(g->rotation.determinant(), 1.0, 1e-12);
    EXPECT_LT((g->translation - tr).norm(), 0.005);
    EXPECT_NEAR(g->scale, scale, 2e-5);
    ASSERT_EQ(g->residuals.size(), pts.size());
    EXPECT_GT(g->rms_m, 0.0002);  // the injected 1 mm noise shows
    EXPECT_LT(g->rms_m, 0.003);
    const auto j = g->to_json();
    EXPECT_EQ(j["residuals"].size(), pts.size());
    EXPECT_EQ(j["residuals"][0]["id"], "T0");
    // The transform applied to the scan positions lands on the surveyed ones up to the residuals.
    for (std::size_t i = 0; i < pts.size(); ++i) EXPECT_NEAR((pts[i].world - g->apply(pts[i].scan)).norm(), g->residuals[i].norm(), 1e-9);
  }
  // A mirror image is not a rotation: the fit keeps det R = +1 and the residuals say it does not fit.
  std::vector<tun::ControlPoint> mirrored;
  for (int i = 0; i < 5; ++i) {
    tun::ControlPoint p;
    p.scan = Eigen::Vector3d(pos(rng), pos(rng), pos(rng));
    p.world = Eigen::Vector3d(-p.scan.x(), p.scan.y(), p.scan.z());
    mirrored.push_back(p);
  }
  auto m = tun::fit_georeference(mirrored, tun::GeorefModel::rigid);
  ASSERT_TRUE(m);
  EXPECT_NEAR(m->rotation.determinant(), 1.0, 1e-9);
  EXPECT_GT(m->rms_m, 1.0);
}

TEST(Georeference, RefusesTooFewOrCollinearPointsAndBadFiles) {
  std::vector<tun::ControlPoint> line;
  for (int i = 0; i < 4; ++i) line.push_back({"L", Eigen::Vector3d(i, 2.0 * i, 0), Eigen::Vector3d(i + 10.0, 2.0 * i, 0)});
  auto g = tun::fit_georeference(line, tun::GeorefModel::rigid);
  ASSERT_FALSE(g);
  EXPECT_NE(g.error().message.find("one line"), std::string::npos) << g.error().message;
  auto two = tun::fit_georeference(std::span(line).first(2), tun::GeorefModel::rigid);
  ASSERT_FALSE(two);
  EXPECT_NE(two.error().message.find("at least 3"), std::string::npos);
  test::TempDir dir;
  const auto csv = dir.path() / "control.csv";
  std::ofstream(csv) << "id,scan_x,scan_y,scan_z,x,y,z\nA,1,2,3,4,5,6\nB,1,2,x,4,5,6\n";
  auto r = tun::read_control_points(csv);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("control.csv:3"), std::string::npos) << r.error().message;
  std::ofstream(csv) << "# targets\nA,1,2,3,4,5,6\nB,1,2,3\n";
  r = tun::read_control_points(csv);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("expected 7 fields"), std::string::npos) << r.error().message;
  EXPECT_FALSE(tun::georeference_from_file(dir.path() / "missing.csv", "rigid"));
  EXPECT_FALSE(tun::georeference_from_file(csv, "affine"));
}

TEST(Crs, EpsgCodesBecomeWktAndUnknownOnesAreRefused) {
  auto w = tun::resolve_crs("EPSG:25832");
  ASSERT_TRUE(w) << w.error().message;
  EXPECT_NE(w->find("UTM zone 32N"), std::string::npos) << *w;
  EXPECT_EQ(w->rfind("PROJCS[", 0), 0u) << *w;  // WKT1, as LAS 1.4 R15 asks
  auto bare = tun::resolve_crs("25832");
  ASSERT_TRUE(bare);
  EXPECT_EQ(*bare, *w);
  auto again = tun::resolve_crs(*w);  // WKT in, the same WKT out
  ASSERT_TRUE(again) << again.error().message;
  EXPECT_NE(again->find("UTM zone 32N"), std::string::npos);
  EXPECT_FALSE(tun::resolve_crs("EPSG:999999"));
  EXPECT_FALSE(tun::resolve_crs("PROJCS[nonsense"));
  // The design's crs: key (a bare number is an EPSG code) survives to_yaml.
  const auto d = straight_design();
  EXPECT_EQ(d.crs, "EPSG:25832");
  auto node = parse_config(d.to_yaml(), "again.yaml");
  ASSERT_TRUE(node);
  auto d2 = parse_tunnel_design(*node);
  ASSERT_TRUE(d2) << d2.error().message;
  EXPECT_EQ(d2->crs, "EPSG:25832");
}

TEST(Crs, RoundTripsThroughLasAndE57) {
  auto wkt = tun::resolve_crs("EPSG:31256");  // MGI / Austria GK East
  ASSERT_TRUE(wkt) << wkt.error().message;
  PointCloud cloud;
  for (int i = 0; i < 100; ++i) cloud.points.emplace_back(-2000.0 + i, 340000.0 + 0.5 * i, 600.0);
  cloud.scalars["thickness"].assign(100, 0.2f);
  test::TempDir dir;
  formats::LasWriteOptions lo;
  lo.crs_wkt = *wkt;
  ASSERT_TRUE(formats::write_las(dir.path() / "a.las", cloud, lo));
  auto las = formats::read_las_file(dir.path() / "a.las");
  ASSERT_TRUE(las) << las.error().message;
  EXPECT_EQ(formats::las_crs_wkt(las->vlrs), *wkt);
  EXPECT_NE(las->header.global_encoding & 16, 0);  // the WKT bit
  bool found = false;
  for (const auto& v : las->vlrs) found |= v.user_id == "LASF_Projection" && v.record_id == 2112 && v.data.back() == 0;
  EXPECT_TRUE(found);
  auto loaded = formats::read_las(dir.path() / "a.las");
  ASSERT_TRUE(loaded);
  EXPECT_NE(std::find(loaded->comments.begin(), loaded->comments.end(), "crs: " + *wkt), loaded->comments.end());
  // Re-writing the file keeps the record.
  ASSERT_TRUE(formats::write_las(dir.path() / "b.las", *las));
  auto las2 = formats::read_las_file(dir.path() / "b.las");
  ASSERT_TRUE(las2);
  EXPECT_EQ(formats::las_crs_wkt(las2->vlrs), *wkt);
  // E57: the root's coordinateMetadata.
  formats::E57WriteOptions eo;
  eo.coordinate_metadata = *wkt;
  ASSERT_TRUE(formats::write_e57(dir.path() / "a.e57", cloud, eo));
  auto e57 = formats::E57Reader::open(dir.path() / "a.e57");
  ASSERT_TRUE(e57) << e57.error().message;
  EXPECT_EQ(e57->coordinate_metadata(), *wkt);
  // Text that would end a CDATA section comes back as it went in.
  eo.coordinate_metadata = "odd ]]> text";
  ASSERT_TRUE(formats::write_e57(dir.path() / "b.e57", cloud, eo));
  auto e57b = formats::E57Reader::open(dir.path() / "b.e57");
  ASSERT_TRUE(e57b) << e57b.error().message;
  EXPECT_EQ(e57b->coordinate_metadata(), "odd ]]> text");
}
