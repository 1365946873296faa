// SPDX-License-Identifier: GPL-3.0-or-later
// Multi-station registration (processing/register) against the simulator's true poses
// (simulators/laser_scanner stations): rough poses off by 0.2 m and 2 deg come within 2 mm and 0.01 deg
// in a tunnel whose geometry constrains every direction (over-break, blocks, scaffolding, the face);
// in a smooth straight tunnel the report names the translation along the axis as unconstrained and
// leaves it where the rough poses put it, while the other directions are fixed. Bad input: one scan,
// scans without overlap. The station-pose CSV reads back what it wrote.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "lithoscan/core/config.hpp"
#include "lithoscan/models/station_poses.hpp"
#include "lithoscan/processing/register.hpp"
#include "lithoscan/simulators/laser_scanner/stations.hpp"
#include "test_support.hpp"

namespace lithoscan {
namespace {

namespace reg = processing::registration;

sim::TunnelScene make_reg_scene(bool smooth) {
  const auto yaml = sim::station_scene_yaml(smooth ? sim::StationScenePreset::smooth : sim::StationScenePreset::constrained);
  auto node = parse_config(yaml, "test scene");
  EXPECT_TRUE(node.has_value()) << (node ? "" : node.error().message);
  auto p = sim::parse_tunnel_scene(*node, 7);
  EXPECT_TRUE(p.has_value()) << (p ? "" : p.error().message);
  return sim::TunnelScene(std::move(*p));
}

sim::StationSetParams reg_stations(bool smooth) {
  sim::StationSetParams p;
  p.stations = 3;
  p.first_chainage_m = smooth ? 10.0 : 16.0;
  p.spacing_m = 6.0;
  p.pose_error_m = 0.2;
  p.pose_error_deg = 2.0;
  p.sweep.h_step_deg = 0.5;
  p.sweep.v_step_deg = 0.5;
  p.sweep.max_range_m = smooth ? 12.0 : 25.0;
  p.seed = 11;
  return p;
}

std::vector<reg::ScanInput> inputs_of(const std::vector<sim::StationScan>& scans) {
  std::vector<reg::ScanInput> in;
  for (const auto& s : scans) in.push_back({s.name, s.cloud.points, s.rough});
  return in;
}

TEST(Register, ConstrainedTunnelStationsComeWithin2mmAnd001DegOfTheTruth) {
  const auto scene = make_reg_scene(false);
  auto scans = sim::simulate_stations(scene, reg_stations(false));
  ASSERT_TRUE(scans.has_value()) << scans.error().message;
  // The injected errors are the asked ones.
  for (std::size_t i = 1; i < scans->size(); ++i) {
    const auto d = pose_difference((*scans)[i].rough, (*scans)[i].truth);
    EXPECT_NEAR(d.translation_m, 0.2, 1e-9);
    EXPECT_NEAR(d.rotation_deg, 2.0, 1e-9);
  }
  auto r = reg::register_scans(inputs_of(*scans));
  ASSERT_TRUE(r.has_value()) << r.error().message;
  ASSERT_EQ(r->poses.size(), scans->size());
  EXPECT_EQ(r->pairs.size(), 3u);  // every pair overlaps
  for (std::size_t i = 1; i < scans->size(); ++i) {
    const auto d = pose_difference(r->poses[i], (*scans)[i].truth);
    std::printf("%s: %.3f mm, %.5f deg from the truth\n", (*scans)[i].name.c_str(), 1000 * d.translation_m, d.rotation_deg);
    EXPECT_LT(d.translation_m, 0.002) << (*scans)[i].name;
    EXPECT_LT(d.rotation_deg, 0.01) << (*scans)[i].name;
  }
  for (const auto& p : r->pairs) {
    EXPECT_TRUE(p.unconstrained.empty()) << p.a << "-" << p.b << ": " << p.unconstrained.front().describe();
    EXPECT_LT(p.rms_m, 0.006);
    EXPECT_GT(p.inlier_fraction, 0.8);
    EXPECT_GT(p.overlap, 0.2);
  }
}

TEST(Register, SmoothStraightTunnelReportsTheAxisTranslationAsUnconstrained) {
  const auto scene = make_reg_scene(true);
  auto scans = sim::simulate_stations(scene, reg_stations(true));
  ASSERT_TRUE(scans.has_value()) << scans.error().message;
  auto r = reg::register_scans(inputs_of(*scans));
  ASSERT_TRUE(r.has_value()) << r.error().message;
  const Eigen::Vector3d axis = sim::kStationPresetAxis;
  ASSERT_FALSE(r->pairs.empty());
  for (const auto& p : r->pairs) {
    ASSERT_FALSE(p.unconstrained.empty()) << p.a << "-" << p.b;
    bool named = false;
    for (const auto& d : p.unconstrained) {
      if (d.translation && std::fabs(d.axis.dot(axis)) > 0.98) named = true;
      EXPECT_NE(d.describe().find("unconstrained"), std::string::npos);
    }
    EXPECT_TRUE(named) << p.unconstrained.front().describe();
  }
  // Not claimed: along the axis each scan's points stay where the rough pose put them (their centroid,
  // the pivot of the pair's parametrisation, keeps its rough position along the axis); across the axis
  // and in rotation the stations are fixed.
  for (std::size_t i = 1; i < scans->size(); ++i) {
    const auto& st = (*scans)[i];
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const auto& q : st.cloud.points) c += q;
    c /= static_cast<double>(st.cloud.size());
    const Eigen::Vector3d moved = r->poses[i] * c - st.rough * c;
    EXPECT_LT(std::fabs(moved.dot(axis)), 0.01) << st.name;
    const Eigen::Vector3d err = r->poses[i] * c - st.truth * c;
    const Eigen::Vector3d across = err - err.dot(axis) * axis;
    EXPECT_LT(across.norm(), 0.005) << st.name;
    EXPECT_GT(std::fabs(err.dot(axis)), 0.01) << st.name << ": the rough error along the axis was " << (st.rough * c - st.truth * c).dot(axis);
    EXPECT_LT(pose_difference(r->poses[i], st.truth).rotation_deg, 0.02) << st.name;
  }
}

TEST(Register, OneScanOrScansWithoutOverlapAreRefusedNamingTheScan) {
  std::vector<Eigen::Vector3d> plane;
  for (int i = 0; i < 50; ++i)
    for (int j = 0; j < 50; ++j) plane.emplace_back(0.1 * i, 0.1 * j, 0.0);
  std::vector<reg::ScanInput> one{{"only", plane, Eigen::Isometry3d::Identity()}};
  auto r1 = reg::register_scans(one);
  ASSERT_FALSE(r1.has_value());
  EXPECT_EQ(r1.error().code, Errc::invalid_argument);
  EXPECT_NE(r1.error().message.find("at least two"), std::string::npos);
  Eigen::Isometry3d far = Eigen::Isometry3d::Identity();
  far.translation() = Eigen::Vector3d(500.0, 0.0, 0.0);
  std::vector<reg::ScanInput> two{{"near", plane, Eigen::Isometry3d::Identity()}, {"far_away", plane, far}};
  auto r2 = reg::register_scans(two);
  ASSERT_FALSE(r2.has_value());
  EXPECT_EQ(r2.error().code, Errc::invalid_argument);
  EXPECT_NE(r2.error().message.find("no overlap"), std::string::npos) << r2.error().message;
  EXPECT_NE(r2.error().message.find("near"), std::string::npos) << r2.error().message;
}

TEST(StationPoses, ReadBackWhatWasWrittenAndRefuseBadFields) {
  test::TempDir dir;
  std::vector<StationPose> poses(2);
  poses[0].name = "a";
  poses[1].name = "b";
  poses[1].pose.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  poses[1].pose.translation() = Eigen::Vector3d(123456.789, -2.5, 0.125);
  test::write_text(dir / "poses.csv", format_station_poses(poses));
  auto back = read_station_poses(dir / "poses.csv");
  ASSERT_TRUE(back.has_value()) << back.error().message;
  ASSERT_EQ(back->size(), 2u);
  EXPECT_EQ((*back)[1].name, "b");
  const auto d = pose_difference((*back)[1].pose, poses[1].pose);
  EXPECT_LT(d.translation_m, 1e-6);
  EXPECT_LT(d.rotation_deg, 1e-8);
  test::write_text(dir / "bad.csv", "name,tx,ty,tz,qw,qx,qy,qz\na,1,2,x,1,0,0,0\n");
  auto bad = read_station_poses(dir / "bad.csv");
  ASSERT_FALSE(bad.has_value());
  EXPECT_NE(bad.error().message.find("bad.csv:2"), std::string::npos) << bad.error().message;
}

}  // namespace
}  // namespace lithoscan
