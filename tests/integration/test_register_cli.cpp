// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan simulate-stations and lithoscan register end to end: a simulated three-station survey of a
// tunnel (rough poses 0.2 m and 2 deg off) registered from its one E57 (poses from the file) and from
// the per-station PLY files with --poses: the poses within 2 mm and 0.01 deg of truth/poses.csv,
// report.json with every pair's residuals; bad input (one scan, a missing file, no overlap) exits 2
// naming it; the `register` step of a laser-scan plan runs live in `lithoscan scan`.
#include <gtest/gtest.h>

#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/models/station_poses.hpp"
#include "test_support.hpp"

namespace lithoscan {
namespace {

namespace fs = std::filesystem;

// A straight 30 m tunnel along (0.8, 0.6, 0), over-break, blocks, scaffolding and the face 0.6 m beyond its end.
constexpr const char* kRegisterProfile = R"(name: register test tunnel
kind: laser_scanner
devices:
  - name: scanner
    role: laser_scanner
    backend: sim-laser-scanner
    settings: {h_step_deg: 0.6, v_step_deg: 0.6, v_min_deg: -60, v_max_deg: 90, range_noise_m: 0.002, sector_deg: 30, max_range_m: 25}
backends:
  sim-laser-scanner:
    seed: 5
    time_scale: 0
    scene:
      type: tunnel
      design:
        units: m
        allowable_error_m: 0.15
        axis: {type: straight, start: [100.0, 200.0, 50.0], end: [124.0, 218.0, 50.0], up: [0, 0, 1]}
        profile: {type: circular, radius_m: 4.0, bottom_y_m: -2.5, open_bottom: true}
      excavation: {smooth_rms_m: 0.04, smooth_wavelength_m: 3.0, blocks_per_100m2: 4, mean_m: 0.03}
      clutter: {scaffolding: 2, people: 1, vehicles: 0, stray_fraction: 0.001}
      face_offset_m: 0.6
scan:
  kind: laser_scan
  stations:
    - {x: 112.8, y: 209.6, z: 49.0, heading_deg: 10}
    - {x: 117.6, y: 213.2, z: 49.0, heading_deg: 50}
  processing: [register]
)";

struct Survey {
  test::TempDir dir;
  fs::path sim;
};

std::string lithoscan_cmd(const std::string& args) { return fmt::format("{} {}", test::cli_path().string(), args); }

void simulate(Survey& s) {
  test::write_text(s.dir / "profile.yaml", kRegisterProfile);
  s.sim = s.dir / "sim";
  auto r = test::run(lithoscan_cmd(fmt::format("simulate-stations --profile {} --out {} --stations 3 --first-chainage 16 --spacing 6 "
                                               "--h-step 0.5 --v-step 0.5 --max-range 25 --pose-error 0.2 --pose-error-deg 2 --quiet",
                                               (s.dir / "profile.yaml").string(), s.sim.string())));
  ASSERT_EQ(r.exit_code, 0) << r.err;
}

void expect_within_truth(const fs::path& out) {
  const auto j = nlohmann::json::parse(test::read_text(out / "report.json"));
  ASSERT_TRUE(j.contains("truth")) << j.dump(2);
  EXPECT_LT(j["truth"]["max_translation_error_m"].get<double>(), 0.002) << j["truth"].dump(2);
  EXPECT_LT(j["truth"]["max_rotation_error_deg"].get<double>(), 0.01) << j["truth"].dump(2);
  for (const auto& s : j["truth"]["scans"]) {
    if (s["name"] == "station_00") continue;
    EXPECT_NEAR(s["initial_translation_error_m"].get<double>(), 0.2, 1e-5) << s.dump();  // the first station is the exact datum
  }
  ASSERT_EQ(j["pairs"].size(), 3u);
  for (const auto& p : j["pairs"]) {
    EXPECT_LT(p["rms_m"].get<double>(), 0.006) << p.dump();
    EXPECT_GT(p["inlier_fraction"].get<double>(), 0.8) << p.dump();
    EXPECT_TRUE(p["unconstrained"].empty()) << p.dump();
  }
  auto poses = read_station_poses(out / "poses.csv");
  ASSERT_TRUE(poses.has_value()) << poses.error().message;
  EXPECT_EQ(poses->size(), 3u);
  EXPECT_GT(fs::file_size(out / "registered.ply"), 100000u);
}

TEST(RegisterCli, OneE57WithItsRoughPosesIsRegisteredWithin2mmOfTheTruth) {
  Survey s;
  simulate(s);
  if (HasFatalFailure()) return;
  for (const char* f : {"scans.e57", "rough_poses.csv", "truth/poses.csv", "stations/station_00.ply", "stations/station_02.las"}) {
    EXPECT_TRUE(fs::exists(s.sim / f)) << f;
  }
  const auto out = s.dir / "reg";
  auto r = test::run(lithoscan_cmd(fmt::format("register {} --out {} --truth {}", (s.sim / "scans.e57").string(), out.string(),
                                               (s.sim / "truth/poses.csv").string())));
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  expect_within_truth(out);
  EXPECT_TRUE(fs::exists(out / "registered.e57"));
  // The refined E57 is registered already: registering it again moves nothing.
  const auto again = s.dir / "again";
  auto r2 = test::run(lithoscan_cmd(fmt::format("register {} --out {} --truth {} --no-e57", (out / "registered.e57").string(), again.string(),
                                                (s.sim / "truth/poses.csv").string())));
  ASSERT_EQ(r2.exit_code, 0) << r2.err;
  const auto j = nlohmann::json::parse(test::read_text(again / "report.json"));
  for (const auto& sc : j["truth"]["scans"]) EXPECT_LT(sc["initial_translation_error_m"].get<double>(), 0.002) << sc.dump();
}

TEST(RegisterCli, PerStationFilesWithPosesCsvAndBadInputExit2NamingIt) {
  Survey s;
  simulate(s);
  if (HasFatalFailure()) return;
  const auto out = s.dir / "reg_ply";
  const std::string plys = fmt::format("{} {} {}", (s.sim / "stations/station_00.ply").string(), (s.sim / "stations/station_01.ply").string(),
                                       (s.sim / "stations/station_02.las").string());
  auto r = test::run(lithoscan_cmd(fmt::format("register {} --poses {} --out {} --truth {} --no-e57", plys, (s.sim / "rough_poses.csv").string(),
                                               out.string(), (s.sim / "truth/poses.csv").string())));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_within_truth(out);

  auto one = test::run(lithoscan_cmd(fmt::format("register {} --out {}", (s.sim / "stations/station_00.ply").string(), (s.dir / "x").string())));
  EXPECT_EQ(one.exit_code, 2);
  EXPECT_NE(one.err.find("at least two"), std::string::npos) << one.err;

  auto missing = test::run(lithoscan_cmd(fmt::format("register {} {} --out {}", (s.sim / "stations/station_00.ply").string(),
                                                     (s.dir / "nope.ply").string(), (s.dir / "x").string())));
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.err.find("nope.ply"), std::string::npos) << missing.err;

  // Rough poses that put station_02 500 m away: no overlap, named.
  test::write_text(s.dir / "far.csv", "name,tx,ty,tz,qw,qx,qy,qz\nstation_00,0,0,0,1,0,0,0\nstation_02,500,0,0,1,0,0,0\n");
  auto far = test::run(lithoscan_cmd(fmt::format("register {} {} --poses {} --out {}", (s.sim / "stations/station_00.ply").string(),
                                                 (s.sim / "stations/station_02.ply").string(), (s.dir / "far.csv").string(), (s.dir / "x").string())));
  EXPECT_EQ(far.exit_code, 2);
  EXPECT_NE(far.err.find("no overlap"), std::string::npos) << far.err;

  auto preset = test::run(lithoscan_cmd(fmt::format("simulate-stations --preset nope --out {}", (s.dir / "x").string())));
  EXPECT_EQ(preset.exit_code, 2);
  EXPECT_NE(preset.err.find("constrained, overbreak, smooth"), std::string::npos) << preset.err;

  auto no_pose = test::run(lithoscan_cmd(fmt::format("register {} {} --poses {} --out {}", (s.sim / "stations/station_00.ply").string(),
                                                     (s.sim / "stations/station_01.ply").string(), (s.dir / "far.csv").string(), (s.dir / "x").string())));
  EXPECT_EQ(no_pose.exit_code, 2);
  EXPECT_NE(no_pose.err.find("station_01"), std::string::npos) << no_pose.err;
}

TEST(RegisterCli, TheRegisterStepRunsLiveInALaserScanPlan) {
  test::TempDir dir;
  test::write_text(dir / "profile.yaml", kRegisterProfile);
  const auto run_dir = dir / "run";
  auto r = test::run(lithoscan_cmd(fmt::format("scan --profile {} --out {} --quiet", (dir / "profile.yaml").string(), run_dir.string())));
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  const auto res = run_dir / "results" / "register";
  ASSERT_TRUE(fs::exists(res / "report.json")) << r.err;
  auto poses = read_station_poses(res / "poses.csv");
  ASSERT_TRUE(poses.has_value()) << poses.error().message;
  ASSERT_EQ(poses->size(), 2u);
  // The simulator stores the sectors at the plan's exact station poses: the corrections are nil.
  for (const auto& p : *poses) {
    const auto d = pose_difference(p.pose, Eigen::Isometry3d::Identity());
    EXPECT_LT(d.translation_m, 0.003) << p.name;
    EXPECT_LT(d.rotation_deg, 0.01) << p.name;
  }
}

}  // namespace
}  // namespace lithoscan
