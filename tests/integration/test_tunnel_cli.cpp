// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan scan and lithoscan tunnel as a user runs them: a simulated tunnel scan with ground truth,
// processed from every input format, live and offline, with the issue's targets checked against the
// truth, and every bad-input case exiting 2 with one message.
#include <gtest/gtest.h>

#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return test::cli_path().string(); }
using test::quote;
using test::read_json;

int lines(const std::string& s) { return static_cast<int>(std::count(s.begin(), s.end(), '\n')); }

// One simulated scan (the shipped profile, coarser steps) shared by the tests of this file.
class TunnelCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    scan_ = dir_->path() / "scan";
    const auto r = test::run(cli() + " scan --profile " + quote(test::source_dir() / "config/sim-tunnel.yaml") +
                             " --h-step 0.6 --v-step 0.6 --quiet --out " + quote(scan_));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    scan_out_ = r.out;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static test::TempDir* dir_;
  static std::filesystem::path scan_;
  static std::string scan_out_;
};
test::TempDir* TunnelCli::dir_ = nullptr;
std::filesystem::path TunnelCli::scan_;
std::string TunnelCli::scan_out_;

}  // namespace

TEST_F(TunnelCli, ScanWritesTheSectorsTheMergedScanItsTruthAndTheDesign) {
  for (const char* f : {"scan.ply", "truth.ply", "design.yaml", "scene.json", "run.json", "events.jsonl"}) {
    EXPECT_TRUE(std::filesystem::exists(scan_ / f)) << f;
  }
  EXPECT_NE(scan_out_.find("2 stations"), std::string::npos) << scan_out_;
  const auto run = read_json(scan_ / "run.json");
  EXPECT_EQ(run["state"], "done");
  const auto sectors = run["counters"]["sectors_stored"].get<int>();
  EXPECT_EQ(sectors, 2 * 36);  // 600 columns, round(10 / 0.6) = 17 a sector: 36 sectors a station
  int files = 0;
  for (const auto& e : std::filesystem::directory_iterator(scan_ / "sectors")) files += e.path().extension() == ".ply" ? 1 : 0;
  EXPECT_EQ(files, sectors);
  auto events = read_file(scan_ / "events.jsonl");
  ASSERT_TRUE(events);
  EXPECT_EQ(lines(*events), 2 * sectors + 4);  // start, descriptor, resource, a datum_page and an event a sector, stop
}

TEST_F(TunnelCli, TunnelOnTheSimulatedScanMeetsTheIssuesTargetsAgainstTheTruth) {
  const auto out = dir_->path() / "tunnel";
  const auto r = test::run(cli() + " tunnel " + quote(scan_ / "scan.ply") + " --design " + quote(scan_ / "design.yaml") + " --truth " +
                           quote(scan_ / "truth.ply") + " --quiet --out " + quote(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const char* f : {"deviation.ply", "mesh.ply", "sections.csv", "deviation-map.png", "report.json"}) {
    EXPECT_TRUE(std::filesystem::exists(out / f)) << f;
    EXPECT_NE(r.out.find(f), std::string::npos) << r.out;
  }
  const auto rep = read_json(out / "report.json");
  const auto& t = rep["truth"];
  EXPECT_GE(t["clutter_recall_pct"].get<double>(), 99.0) << t.dump(2);
  EXPECT_GE(t["wall_retention_pct"].get<double>(), 99.0) << t.dump(2);
  EXPECT_NEAR(t["range_noise_m"].get<double>(), 0.003, 1e-12);
  EXPECT_LE(t["deviation_error"]["rms_m"].get<double>(), 1.5 * 0.003) << t.dump(2);
  EXPECT_TRUE(rep["mesh"]["manifold"]["manifold"].get<bool>()) << rep["mesh"].dump(2);
  EXPECT_EQ(rep["mesh"]["holes_left_open_openings"].get<int>() >= 1, true) << rep["mesh"].dump(2);  // the niche
  // deviation.ply: the kept points, a float deviation and the ramp's colours.
  auto dev = formats::read_point_cloud(out / "deviation.ply");
  ASSERT_TRUE(dev);
  EXPECT_EQ(dev->cloud.size(), rep["counts"]["model_filter_kept"].get<std::size_t>());
  ASSERT_EQ(dev->cloud.scalars.count("deviation"), 1u);
  ASSERT_TRUE(dev->cloud.has_colors());
  const double lo = rep["colour_limits_m"]["min"].get<double>();
  for (std::size_t i = 0; i < dev->cloud.size(); i += 499) {
    const float d = dev->cloud.scalars.at("deviation")[i];
    const Rgb c = dev->cloud.colors[i];
    if (d > 0) {     // warm: yellow to red
      EXPECT_EQ(c[0], 255) << d;
    }
    if (d < 0) {     // cool: light blue to blue
      EXPECT_EQ(c[2], 255) << d;
    }
    if (d == static_cast<float>(lo)) {
      EXPECT_EQ(c, (Rgb{0, 0, 255}));
    }
  }
  // mesh.ply: coloured, metres.
  auto mesh = formats::read_ply(out / "mesh.ply");
  ASSERT_TRUE(mesh);
  EXPECT_GT(mesh->faces.size(), 10000u);
  EXPECT_EQ(mesh->vertices.unit, "m");
  EXPECT_TRUE(mesh->vertices.has_colors());
  // sections.csv: one row per metre of the 40.24 m design.
  auto csv = read_file(out / "sections.csv");
  ASSERT_TRUE(csv);
  EXPECT_EQ(lines(*csv), 2 + 41);
}

TEST_F(TunnelCli, EveryInputFormatGivesTheSameModelFilterResult) {
  auto scan = formats::read_point_cloud(scan_ / "scan.ply");
  ASSERT_TRUE(scan);
  // Rewrite the scan as PCD (binary_compressed) and as XYZ columns (with two NaN rows).
  ASSERT_TRUE(formats::write_pcd(dir_->path() / "scan.pcd", scan->cloud, formats::PcdEncoding::binary_compressed));
  {
    std::string text;
    for (std::size_t i = 0; i < scan->cloud.size(); ++i) {
      const auto& p = scan->cloud.points[i];
      text += fmt::format("{:.6f} {:.6f} {:.6f}\n", p.x(), p.y(), p.z());
      if (i == 10 || i == 20) text += "nan nan nan\n";
    }
    test::write_text(dir_->path() / "scan.xyz", text);
  }
  // And as LAS (0.1 mm) and E57 (double).
  ASSERT_TRUE(formats::write_las(dir_->path() / "scan.las", scan->cloud));
  ASSERT_TRUE(formats::write_e57(dir_->path() / "scan.e57", scan->cloud));
  std::vector<std::uint64_t> kept;
  for (const char* f : {"scan/scan.ply", "scan.pcd", "scan.xyz", "scan.las", "scan.e57"}) {
    const auto out = dir_->path() / (std::string("fmt-") + std::filesystem::path(f).extension().string().substr(1));
    const auto r = test::run(cli() + " tunnel " + quote(dir_->path() / f) + " --design " + quote(scan_ / "design.yaml") +
                             " --no-mesh --json --out " + quote(out));
    ASSERT_EQ(r.exit_code, 0) << f << ": " << r.err;
    const auto rep = nlohmann::json::parse(r.out);
    kept.push_back(rep["counts"]["model_filter_kept"].get<std::uint64_t>());
    EXPECT_FALSE(std::filesystem::exists(out / "mesh.ply"));
    if (std::string(f) == "scan.xyz") {
      EXPECT_EQ(rep["input"]["dropped_non_finite"].get<int>(), 2);
    }
  }
  EXPECT_EQ(kept[0], kept[1]);
  EXPECT_NEAR(static_cast<double>(kept[2]), static_cast<double>(kept[0]), 2.0);  // 6-decimal text rounding
  EXPECT_NEAR(static_cast<double>(kept[3]), static_cast<double>(kept[0]), 2.0);  // 0.1 mm LAS quantisation
  EXPECT_EQ(kept[4], kept[0]);
}

TEST_F(TunnelCli, OptionsChangeWhatTheyShould) {
  auto run = [&](const std::string& options, const std::string& name) {
    const auto r = test::run(cli() + " tunnel " + quote(scan_ / "scan.ply") + " --design " + quote(scan_ / "design.yaml") + " " + options +
                             " --json --out " + quote(dir_->path() / name));
    EXPECT_EQ(r.exit_code, 0) << options << ": " << r.err;
    return r.exit_code == 0 ? nlohmann::json::parse(r.out) : nlohmann::json{};
  };
  const auto base = run("--no-mesh", "base");
  const auto coarse = run("--no-mesh --voxel 0.2", "coarse");
  EXPECT_LT(coarse["counts"]["voxel_filter_kept"].get<double>(), 0.5 * base["counts"]["voxel_filter_kept"].get<double>());
  const auto tight = run("--no-mesh --filter-factor 0.5", "tight");
  EXPECT_NEAR(tight["parameters"]["filter_threshold_m"].get<double>(), 0.075, 1e-12);
  EXPECT_LT(tight["counts"]["model_filter_kept"].get<double>(), base["counts"]["model_filter_kept"].get<double>());
  const auto allowed = run("--no-mesh --allowable-error 0.05", "allowed");
  EXPECT_NEAR(allowed["parameters"]["filter_threshold_m"].get<double>(), 0.075, 1e-12);
  const auto robust = run("--no-mesh --colour-limits robust --percentiles 5,95", "robust");
  EXPECT_LT(robust["colour_limits_m"]["max"].get<double>(), base["colour_limits_m"]["max"].get<double>());
  EXPECT_NEAR(robust["colour_limits_m"]["max"].get<double>(), robust["deviation"]["p99_m"].get<double>(), 0.1);
  const auto steps = run("--no-mesh --section-step 5", "steps");
  auto csv = read_file(dir_->path() / "steps/sections.csv");
  ASSERT_TRUE(csv);
  EXPECT_EQ(lines(*csv), 2 + 9);  // 40.24 m in 5 m steps
  const auto unfiltered = run("--no-mesh --no-model-filter", "unfiltered");
  EXPECT_EQ(unfiltered["counts"]["model_filter_kept"], unfiltered["counts"]["input"]);
  const auto plain = run("--no-optimize --alpha 0.15", "plain");
  EXPECT_EQ(plain["mesh"]["holes_filled"].get<int>(), 0);
  EXPECT_NEAR(plain["parameters"]["alpha_m"].get<double>(), 0.15, 1e-12);
}

TEST_F(TunnelCli, BadInputExitsTwoWithOneClearMessage) {
  const auto d = dir_->path() / "bad";
  std::filesystem::create_directories(d);
  formats::write_ply(d / "empty.ply", PointCloud{});
  PointCloud nan_cloud;
  nan_cloud.points.assign(5, Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN()));
  formats::write_ply(d / "nan.ply", nan_cloud);
  auto scan = formats::read_point_cloud(scan_ / "scan.ply");
  PointCloud far;
  for (std::size_t i = 0; i < scan->cloud.size(); i += 10) far.points.push_back(scan->cloud.points[i] + Eigen::Vector3d(1000, 0, 0));
  formats::write_ply(d / "far.ply", far);
  test::write_text(d / "nokeys.yaml", "units: m\nallowable_error_m: 0.15\naxis:\n  type: straight\n  start: [0, 0, 0]\nprofile: {type: circular, radius_m: 5}\n");
  test::write_text(d / "cloud.las", "not a cloud");
  test::write_text(d / "cloud.fls", "not a cloud");
  const std::string design = " --design " + quote(scan_ / "design.yaml");
  const std::string cloud = quote(scan_ / "scan.ply");
  struct Case {
    std::string args;
    std::string words;
  } cases[] = {
      {quote(d / "empty.ply") + design, "the cloud has no points"},
      {quote(d / "nan.ply") + design, "all 5 points are NaN or infinite"},
      {quote(d / "far.ply") + design, "does not lie along the design's axis"},
      {cloud + " --design " + quote(d / "nokeys.yaml"), "nokeys.yaml:4: axis: missing key 'end'"},
      {cloud + " --design " + quote(d / "none.yaml"), "none.yaml"},
      {quote(d / "missing.ply") + design, "missing.ply: no such file"},
      {quote(d / "cloud.las") + design, "cloud.las: 11 bytes is too short for a LAS header"},
      {quote(d / "cloud.fls") + design, "unknown point cloud format '.fls'"},
      {cloud + design + " --voxel 0", "--voxel must be positive"},
      {cloud + design + " --alpha -1", "--alpha must be positive"},
      {cloud + design + " --filter-factor 0", "--filter-factor must be positive"},
      {cloud + design + " --colour-limits loud", "--colour-limits loud: expected minmax or robust"},
      {cloud + design + " --percentiles 99,1", "--robust-limits needs 0 <= low < high <= 100"},
      {cloud + design + " --voxel-anchor middle", "--voxel-anchor middle"},
      {cloud + design + " --truth " + quote(d / "far.ply"), "not a truth file"},
      {quote(d / "far.ply") + " --design " + quote(scan_ / "design.yaml") + " --no-model-filter --truth " + quote(scan_ / "truth.ply"),
       "the truth has"},
  };
  for (const auto& c : cases) {
    const auto r = test::run(cli() + " tunnel " + c.args + " --out " + quote(d / "out"));
    EXPECT_EQ(r.exit_code, 2) << c.args << "\n" << r.err;
    EXPECT_NE(r.err.find(c.words), std::string::npos) << c.args << "\n" << r.err;
    EXPECT_EQ(lines(r.err), 1) << c.args << "\n" << r.err;
  }
}

TEST_F(TunnelCli, ALiveScanFillsTheDeviationMapAsSectorsArrive) {
  const auto out = dir_->path() / "live";
  const auto r = test::run(cli() + " scan --profile " + quote(test::source_dir() / "config/sim-tunnel.yaml") +
                           " --h-step 1.0 --v-step 1.0 --quiet --tunnel " + quote(scan_ / "design.yaml") + " --out " + quote(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(std::filesystem::exists(out / "results/tunnel/deviation-map-live.png"));
  const auto rep = read_json(out / "results/tunnel/report.json");
  const auto run = read_json(out / "run.json");
  EXPECT_EQ(rep["counts"]["input"], run["counters"]["points_stored"]);
  EXPECT_EQ(rep["input"]["sectors"], run["counters"]["sectors_stored"]);
  EXPECT_TRUE(std::filesystem::exists(out / "results/tunnel/mesh.ply"));
}

TEST_F(TunnelCli, TheReplayScannerPlaysTheRecordedScanWithItsTruth) {
  const auto profile = dir_->path() / "replay.yaml";
  test::write_text(profile, "name: replay\ndevices:\n  - {name: scanner, role: laser_scanner, backend: replay, file: " + (scan_ / "scan.ply").string() +
                                ", truth: " + (scan_ / "truth.ply").string() + ", settings: {sector_deg: 20}}\n");
  const auto out = dir_->path() / "replayed";
  const auto r = test::run(cli() + " scan --profile " + quote(profile) + " --station 0,0,0 --quiet --out " + quote(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto run = read_json(out / "run.json");
  const auto orig = read_json(scan_ / "run.json");
  EXPECT_EQ(run["counters"]["points_stored"], orig["counters"]["points_stored"]);
  EXPECT_EQ(run["counters"]["sectors_stored"], 18);
  const auto t = test::run(cli() + " tunnel " + quote(out / "scan.ply") + " --design " + quote(scan_ / "design.yaml") + " --truth " +
                           quote(out / "truth.ply") + " --no-mesh --json --out " + quote(out / "tunnel"));
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto rep = nlohmann::json::parse(t.out);
  EXPECT_GE(rep["truth"]["wall_retention_pct"].get<double>(), 99.0);
  EXPECT_GE(rep["truth"]["clutter_recall_pct"].get<double>(), 99.0);
}

TEST(TunnelScenes, AHorseshoeOnACurvedAxisWithGradeAndARealPolylineSectionMeetTheTargets) {
  test::TempDir dir;
  const std::string horseshoe = R"(units: m
allowable_error_m: 0.15
axis: {type: curved, start: [500, 300, 20], heading_deg: 40, radius_m: 150, length_m: 30, grade: -0.02}
profile: {type: horseshoe, arch_radius_m: 4.0, wall_height_m: 2.0, bottom_y_m: -2.0, open_bottom: true}
)";
  const std::string polyline = "units: m\nallowable_error_m: 0.15\naxis: {type: straight, start: [0, 0, 0], end: [30, 0, 0.6]}\n"
                               "profile: {type: polyline, file: " + (test::source_dir() / "tests/data/rmtsa_design_curve_first_lining.txt").string() +
                               ", origin: [10.99, 4.0], order: angle, bottom_y_m: -2.5, open_bottom: true}\n";
  struct Scene {
    const char* name;
    std::string design;
    double station_s;
  } scenes[] = {{"horseshoe", horseshoe, 15.0}, {"rmtsa", polyline, 15.0}};
  for (const auto& s : scenes) {
    const auto design = dir / (std::string(s.name) + ".yaml");
    test::write_text(design, s.design);
    auto d = load_tunnel_design(design);
    ASSERT_TRUE(d) << d.error().message;
    const double floor = *d->profile.bottom_y();
    const auto station = d->axis.point(s.station_s, 0.0, floor + 1.5);
    const auto profile = dir / (std::string(s.name) + "-profile.yaml");
    test::write_text(profile, "name: sim\ndevices:\n  - {name: scanner, role: laser_scanner, backend: sim-laser-scanner, settings: "
                              "{h_step_deg: 0.8, v_step_deg: 0.8, range_noise_m: 0.004}}\nbackends:\n  sim-laser-scanner:\n    seed: 3\n"
                              "    time_scale: 0\n    scene:\n      type: tunnel\n      design_file: " + design.string() +
                                  "\n      clutter: {scaffolding: 1, people: 2, vehicles: 1, stray_fraction: 0.003}\n");
    const auto out = dir / s.name;
    const auto r = test::run(cli() + " scan --profile " + quote(profile) + fmt::format(" --station {},{},{}", station.x(), station.y(), station.z()) +
                             " --quiet --out " + quote(out));
    ASSERT_EQ(r.exit_code, 0) << s.name << ": " << r.err;
    const auto t = test::run(cli() + " tunnel " + quote(out / "scan.ply") + " --design " + quote(out / "design.yaml") + " --truth " +
                             quote(out / "truth.ply") + " --json --out " + quote(out / "tunnel"));
    ASSERT_EQ(t.exit_code, 0) << s.name << ": " << t.err;
    const auto rep = nlohmann::json::parse(t.out);
    const auto& truth = rep["truth"];
    EXPECT_GE(truth["clutter_recall_pct"].get<double>(), 99.0) << s.name << truth.dump(2);
    EXPECT_GE(truth["wall_retention_pct"].get<double>(), 99.0) << s.name << truth.dump(2);
    EXPECT_LE(truth["deviation_error"]["rms_m"].get<double>(), 1.5 * 0.004) << s.name << truth.dump(2);
    EXPECT_TRUE(rep["mesh"]["manifold"]["manifold"].get<bool>()) << s.name;
  }
}
