// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan thickness as a user runs it (issue 22): the simulated tunnel scanned before and after its
// shotcrete lining (the scene's `lining:`), the thickness against the simulator's true field, the area
// below the minimum against the truth, the same clouds in a scanner frame georeferenced by control
// points, the CRS in the LAS and E57 outputs as `inspect` shows it, and bad input exiting 2.
#include <gtest/gtest.h>

#include <fstream>
#include <numbers>
#include <random>

#include <Eigen/Geometry>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return test::cli_path().string(); }
std::string q(const std::filesystem::path& p) { return fmt::format("'{}'", p.string()); }

using test::read_json;

// The shipped simulated tunnel (config/sim-tunnel.yaml), with or without the lining stage.
std::string profile(bool lining) {
  std::string p = fmt::format(R"(name: Simulated tunnel scanner ({})
kind: laser_scanner
devices:
  - name: scanner
    role: laser_scanner
    backend: sim-laser-scanner
    settings: {{h_step_deg: 0.3, v_step_deg: 0.3, v_min_deg: -60, v_max_deg: 90, range_noise_m: 0.003,
               points_per_second: 488000, sector_deg: 10, max_range_m: 120}}
backends:
  sim-laser-scanner:
    seed: 2023
    time_scale: 0
    dropout: {{base: 0.001, min_strength: 0.003, range_half_m: 40}}
    scene:
      type: tunnel
      design_file: {}
      clutter: {{scaffolding: 1, people: 2, vehicles: 1, stray_fraction: 0.002}}
)",
                              lining ? "after" : "before", (test::source_dir() / "config/designs/example-circular.yaml").string());
  if (lining) {
    p += "      lining: {thickness_m: [0.10, 0.30], wavelength_m: 4.0, thin_patches: [{chainage_m: 12.0, angle_deg: 60, length_m: 1.5, "
         "width_m: 1.2, thickness_m: 0.04}]}\n";
  }
  p += R"(scan:
  kind: laser_scan
  stations:
    - {x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}
    - {x: 28.4621, y: 18.0153, z: 54.6419, heading_deg: 67.5}
)";
  return p;
}

// world = R scan + t: the scans below are taken into a scanner frame by the inverse.
const Eigen::Matrix3d kRot = Eigen::AngleAxisd(20.0 * std::numbers::pi / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
const Eigen::Vector3d kTrans(150.0, -80.0, 12.0);

void to_scanner_frame(const std::filesystem::path& in, const std::filesystem::path& out) {
  auto c = formats::read_point_cloud(in);
  ASSERT_TRUE(c) << c.error().message;
  for (auto& p : c->cloud.points) p = kRot.transpose() * (p - kTrans);
  ASSERT_TRUE(formats::write_ply(out, c->cloud));
}

class ThicknessCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    for (const bool lining : {false, true}) {
      const auto name = lining ? "after" : "before";
      test::write_text(dir_->path() / fmt::format("{}.yaml", name), profile(lining));
      const auto r = test::run(cli() + " scan --profile " + q(dir_->path() / fmt::format("{}.yaml", name)) +
                               " --h-step 0.6 --v-step 0.6 --quiet --out " + q(dir_->path() / name));
      ASSERT_EQ(r.exit_code, 0) << r.err;
    }
    const auto r = test::run(cli() + " thickness " + q(before() / "scan.ply") + " " + q(after() / "scan.ply") + " --design " +
                             q(before() / "design.yaml") + " --truth " + q(after() / "truth.ply") +
                             " --min-thickness 0.08 --format all --crs EPSG:25832 --quiet --out " + q(dir_->path() / "thickness"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    out_ = r.out;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::filesystem::path before() { return dir_->path() / "before"; }
  static std::filesystem::path after() { return dir_->path() / "after"; }
  static test::TempDir* dir_;
  static std::string out_;
};
test::TempDir* ThicknessCli::dir_ = nullptr;
std::string ThicknessCli::out_;

}  // namespace

TEST_F(ThicknessCli, ThicknessMatchesTheSimulatorsTrueFieldAndTheAreaBelowTheMinimum) {
  const auto out = dir_->path() / "thickness";
  for (const char* f : {"thickness.ply", "thickness.las", "thickness.e57", "thickness-map.png", "sections.csv", "report.json"}) {
    EXPECT_TRUE(std::filesystem::exists(out / f)) << f;
    EXPECT_NE(out_.find(f), std::string::npos) << out_;
  }
  const auto rep = read_json(out / "report.json");
  const auto& t = rep["truth"];
  EXPECT_NEAR(t["range_noise_m"].get<double>(), 0.003, 1e-12);
  EXPECT_GT(t["points"].get<std::size_t>(), 100000u) << t.dump(2);
  EXPECT_LE(t["error_rms_m"].get<double>(), 1.5 * 0.003) << t.dump(2);
  EXPECT_LT(std::fabs(t["error_mean_m"].get<double>()), 0.001) << t.dump(2);
  // The thin patch (1.5 m x 1.2 m of 0.04 m, scene.json) is the only lining below 0.08 m.
  const auto scene = read_json(after() / "scene.json");
  const double patch = scene["lining"]["thin_patch_area_m2"].get<double>();
  EXPECT_NEAR(patch, 1.8, 1e-9);
  const double measured = rep["areas_m2"]["below_min"].get<double>();
  EXPECT_NEAR(measured, t["area_below_min_m2"].get<double>(), 0.1 * patch) << rep["areas_m2"].dump(2);
  EXPECT_NEAR(measured, patch, 0.2 * patch) << rep["areas_m2"].dump(2);
  EXPECT_NEAR(rep["thinnest_section"]["chainage_start_m"].get<double>(), 11.0, 1.01) << rep["thinnest_section"].dump();
  // The smooth field lies in [0.10, 0.30] m.
  EXPECT_GT(rep["thickness"]["p50_m"].get<double>(), 0.12);
  EXPECT_LT(rep["thickness"]["p50_m"].get<double>(), 0.28);
  // sections.csv: a row a metre of the 40.24 m design; the patch's rows hold the area below.
  const auto csv = test::read_text(out / "sections.csv");
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 1 + 41);
  // thickness.ply and thickness.las carry the same float thickness per point.
  auto ply = formats::read_point_cloud(out / "thickness.ply");
  auto las = formats::read_point_cloud(out / "thickness.las");
  ASSERT_TRUE(ply && las);
  ASSERT_EQ(ply->cloud.size(), rep["thickness"]["points"].get<std::size_t>());
  ASSERT_EQ(las->cloud.size(), ply->cloud.size());
  ASSERT_EQ(las->cloud.scalars.count("thickness"), 1u);
  for (std::size_t i = 0; i < ply->cloud.size(); i += 1009) {
    EXPECT_EQ(las->cloud.scalars.at("thickness")[i], ply->cloud.scalars.at("thickness")[i]);
    EXPECT_LT((las->cloud.points[i] - ply->cloud.points[i]).norm(), 1e-4);
  }
  // The CRS as inspect shows it: the WKT VLR with the header's WKT bit, E57's coordinateMetadata.
  auto il = test::run(cli() + " inspect " + q(out / "thickness.las"));
  ASSERT_EQ(il.exit_code, 0) << il.err;
  EXPECT_NE(il.out.find("VLR 'LASF_Projection' 2112"), std::string::npos) << il.out;
  EXPECT_NE(il.out.find("CRS (OGC WKT, header WKT bit set)"), std::string::npos) << il.out;
  EXPECT_NE(il.out.find("UTM zone 32N"), std::string::npos) << il.out;
  auto ie = test::run(cli() + " inspect " + q(out / "thickness.e57"));
  ASSERT_EQ(ie.exit_code, 0) << ie.err;
  EXPECT_NE(ie.out.find("coordinate metadata (CRS): PROJCS[\"ETRS89 / UTM zone 32N\""), std::string::npos) << ie.out;
  EXPECT_EQ(rep["crs"]["given"], "EPSG:25832");
}

// The same measurement as the `thickness` step of a laser-scan plan: the AFTER stage scanned with
// processing: [{thickness: {design, before}}] gives the offline command's figures.
TEST_F(ThicknessCli, TheThicknessStepOfALaserScanPlanMeasuresAsTheCommandDoes) {
  const auto plan = dir_->path() / "plan-thickness.yaml";
  test::write_text(plan, fmt::format(R"(kind: laser_scan
name: lining check
settings: {{h_step_deg: 0.6, v_step_deg: 0.6}}
stations:
  - {{x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}}
  - {{x: 28.4621, y: 18.0153, z: 54.6419, heading_deg: 67.5}}
processing:
  - thickness: {{design: {}, before: {}, min_thickness: 0.08}}
)",
                                     (before() / "design.yaml").string(), (before() / "scan.ply").string()));
  const auto run = dir_->path() / "after-with-step";
  const auto r = test::run(cli() + " scan --profile " + q(dir_->path() / "after.yaml") + " --plan " + q(plan) + " --quiet --out " + q(run));
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  const auto step = run / "results" / "thickness";
  for (const char* f : {"thickness.ply", "thickness-map.png", "sections.csv", "report.json"}) EXPECT_TRUE(std::filesystem::exists(step / f)) << f;
  const auto live = read_json(step / "report.json");
  const auto offline = read_json(dir_->path() / "thickness" / "report.json");
  EXPECT_NEAR(live["thickness"]["p50_m"].get<double>(), offline["thickness"]["p50_m"].get<double>(), 0.002) << live["thickness"].dump();
  EXPECT_NEAR(live["areas_m2"]["below_min"].get<double>(), offline["areas_m2"]["below_min"].get<double>(),
              0.05 * offline["areas_m2"]["below_min"].get<double>() + 1e-9);
  // A plan without the earlier scan is refused before anything is scanned.
  test::write_text(plan, R"(kind: laser_scan
stations: [{x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}]
processing: [{thickness: {min_thickness: 0.08}}]
)");
  const auto bad = test::run(cli() + " scan --profile " + q(dir_->path() / "after.yaml") + " --plan " + q(plan) + " --quiet --out " +
                             q(dir_->path() / "refused"));
  EXPECT_EQ(bad.exit_code, 2) << bad.err;
  EXPECT_NE(bad.err.find("needs the design and the earlier scan"), std::string::npos) << bad.err;
  EXPECT_FALSE(std::filesystem::exists(dir_->path() / "refused" / "sectors"));
}

TEST_F(ThicknessCli, ControlPointsTakeScannerFrameCloudsIntoTheDesignsFrame) {
  // Both clouds in a scanner frame; six surveyed targets on the wall, their scan positions with 1 mm noise.
  to_scanner_frame(before() / "scan.ply", dir_->path() / "before-scanner.ply");
  to_scanner_frame(after() / "scan.ply", dir_->path() / "after-scanner.ply");
  auto design = load_tunnel_design(before() / "design.yaml");
  ASSERT_TRUE(design);
  std::mt19937_64 rng(9);
  std::normal_distribution<double> noise(0.0, 0.001);
  std::string csv = "id,scan_x,scan_y,scan_z,x,y,z\n";
  const double su = design->profile.surface_length();
  int k = 0;
  for (const double s : {3.0, 15.0, 37.0}) {
    for (const double u : {0.25 * su, 0.75 * su}) {
      const Eigen::Vector3d w = design->surface_point(s, u, 0.0);
      const Eigen::Vector3d sc = kRot.transpose() * (w - kTrans) + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
      csv += fmt::format("T{},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f}\n", ++k, sc.x(), sc.y(), sc.z(), w.x(), w.y(), w.z());
    }
  }
  test::write_text(dir_->path() / "control.csv", csv);
  const auto out = dir_->path() / "thickness-georef";
  const auto r = test::run(cli() + " thickness " + q(dir_->path() / "before-scanner.ply") + " " + q(dir_->path() / "after-scanner.ply") +
                           " --design " + q(before() / "design.yaml") + " --control " + q(dir_->path() / "control.csv") +
                           " --truth " + q(after() / "truth.ply") + " --min-thickness 0.08 --quiet --out " + q(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("georeference (before): rigid 6 control points"), std::string::npos) << r.out;
  const auto rep = read_json(out / "report.json");
  const auto& g = rep["georeference"]["before"];
  ASSERT_EQ(g["residuals"].size(), 6u);
  EXPECT_GT(g["residual_rms_m"].get<double>(), 0.0002);
  EXPECT_LT(g["residual_rms_m"].get<double>(), 0.003);
  EXPECT_NEAR(g["rotation_angle_deg"].get<double>(), 20.0, 0.01);
  // The recovered transform puts the tunnel where it is (the translation alone, at the scan's origin
  // 60 m away, carries the rotation's error times that lever arm).
  Eigen::Matrix3d rot;
  Eigen::Vector3d trans;
  for (int i = 0; i < 3; ++i) {
    trans[i] = g["translation_m"][static_cast<std::size_t>(i)].get<double>();
    for (int j = 0; j < 3; ++j) rot(i, j) = g["rotation"][static_cast<std::size_t>(i)][static_cast<std::size_t>(j)].get<double>();
  }
  for (const double s : {0.0, 20.0, 40.0}) {
    const Eigen::Vector3d w = design->surface_point(s, 0.5 * su, 0.0);
    EXPECT_LT((rot * (kRot.transpose() * (w - kTrans)) + trans - w).norm(), 0.003) << s;
  }
  // The thickness is the one measured in the design's frame.
  const auto ref = read_json(dir_->path() / "thickness" / "report.json");
  EXPECT_NEAR(rep["thickness"]["p50_m"].get<double>(), ref["thickness"]["p50_m"].get<double>(), 0.001);
  EXPECT_LE(rep["truth"]["error_rms_m"].get<double>(), 1.5 * 0.003) << rep["truth"].dump(2);
  // lithoscan tunnel takes the same control points, with the CRS into deviation.las.
  const auto tout = dir_->path() / "tunnel-georef";
  const auto tr = test::run(cli() + " tunnel " + q(dir_->path() / "before-scanner.ply") + " --design " + q(before() / "design.yaml") +
                            " --control " + q(dir_->path() / "control.csv") + " --crs 31256 --format las --no-mesh --quiet --out " + q(tout));
  ASSERT_EQ(tr.exit_code, 0) << tr.err;
  const auto trep = read_json(tout / "report.json");
  EXPECT_EQ(trep["georeference"]["residuals"].size(), 6u);
  EXPECT_GT(trep["counts"]["model_filter_kept"].get<double>(), 0.5 * trep["counts"]["input"].get<double>());
  auto las = formats::read_las_file(tout / "deviation.las");
  ASSERT_TRUE(las);
  EXPECT_NE(formats::las_crs_wkt(las->vlrs).find("Austria GK East"), std::string::npos);
}

TEST_F(ThicknessCli, BadInputExitsTwoWithTheReason) {
  const std::string clouds = " " + q(before() / "scan.ply") + " " + q(after() / "scan.ply");
  const auto out = " --quiet --out " + q(dir_->path() / "bad");
  auto r = test::run(cli() + " thickness" + clouds + " --design " + q(dir_->path() / "missing.yaml") + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--design"), std::string::npos) << r.err;
  // A design 100 m away covers neither cloud.
  auto d = load_tunnel_design(before() / "design.yaml");
  ASSERT_TRUE(d);
  test::write_text(dir_->path() / "far.yaml", fmt::format("units: m\nallowable_error_m: 0.15\naxis: {{type: straight, start: [{}, {}, {}], end: [{}, {}, {}]}}\n"
                                                          "profile: {{type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: true}}\n",
                                                          d->axis.start.x() + 100, d->axis.start.y(), d->axis.start.z(), d->axis.end.x() + 100,
                                                          d->axis.end.y(), d->axis.end.z()));
  r = test::run(cli() + " thickness" + clouds + " --design " + q(dir_->path() / "far.yaml") + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("BEFORE"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("does not lie along the design"), std::string::npos) << r.err;
  // Clouds that do not overlap: BEFORE up to chainage 15, AFTER from 25.
  for (const bool first : {true, false}) {
    auto c = formats::read_point_cloud((first ? before() : after()) / "scan.ply");
    ASSERT_TRUE(c);
    PointCloud part;
    for (const auto& p : c->cloud.points) {
      const double s = d->locate(p).s;
      if (first ? s < 15.0 : s > 25.0) part.points.push_back(p);
    }
    ASSERT_TRUE(formats::write_ply(dir_->path() / (first ? "b-part.ply" : "a-part.ply"), part));
  }
  r = test::run(cli() + " thickness " + q(dir_->path() / "b-part.ply") + " " + q(dir_->path() / "a-part.ply") + " --design " +
                q(before() / "design.yaml") + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("do not overlap"), std::string::npos) << r.err;
  // Control points on one line, an unknown CRS, a bad format.
  test::write_text(dir_->path() / "line.csv", "A,0,0,0,1,0,0\nB,1,1,1,2,1,1\nC,2,2,2,3,2,2\n");
  r = test::run(cli() + " thickness" + clouds + " --design " + q(before() / "design.yaml") + " --control " + q(dir_->path() / "line.csv") + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("one line"), std::string::npos) << r.err;
  r = test::run(cli() + " thickness" + clouds + " --design " + q(before() / "design.yaml") + " --crs EPSG:999999" + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--crs"), std::string::npos) << r.err;
  r = test::run(cli() + " tunnel " + q(before() / "scan.ply") + " --design " + q(before() / "design.yaml") + " --control " +
                q(dir_->path() / "line.csv") + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("one line"), std::string::npos) << r.err;
}
