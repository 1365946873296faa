// SPDX-License-Identifier: GPL-3.0-or-later
// Multi-station scans with injected pose errors (stations.hpp). The rays are cast as the
// sim-laser-scanner back end casts them (backend.cpp): columns of azimuth times rows of elevation, a
// Gaussian range error from a hash of (seed, station, column, row), so a station's scan does not depend
// on the thread count; here in the scanner's own frame and without the timing of a real sweep.
#include "lithoscan/simulators/laser_scanner/stations.hpp"

#include <cmath>
#include <numbers>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/models/station_poses.hpp"

namespace lithoscan::sim {
namespace {

constexpr double kStationDeg = std::numbers::pi / 180.0;

// A seeded unit vector (uniform on the sphere) from two uniforms.
Eigen::Vector3d station_unit_vector(std::uint64_t key) {
  const double z = 2.0 * hash_uniform(key) - 1.0;
  const double phi = 2.0 * std::numbers::pi * hash_uniform(key ^ 0x9E3779B97F4A7C15ULL);
  const double r = std::sqrt(std::max(0.0, 1.0 - z * z));
  return {r * std::cos(phi), r * std::sin(phi), z};
}

struct StationColumn {
  std::vector<Eigen::Vector3d> points;
  std::vector<Rgb> colors;
  std::vector<float> intensity, label;
};

PointCloud sweep_station(const TunnelScene& scene, const Eigen::Isometry3d& pose, const StationSweepParams& sw, std::uint64_t key0) {
  const auto columns = static_cast<std::uint32_t>(std::max(1.0, std::round(360.0 / sw.h_step_deg)));
  const auto rows = static_cast<std::uint32_t>(std::floor((sw.v_max_deg - sw.v_min_deg) / sw.v_step_deg + 1e-9)) + 1;
  std::vector<StationColumn> cols(columns);
  const Eigen::Matrix3d rot = pose.linear();
  const Eigen::Vector3d origin = pose.translation();
  parallel_for(0, columns, [&](std::size_t c) {
    StationColumn& out = cols[c];
    const double az = static_cast<double>(c) * sw.h_step_deg * kStationDeg;
    for (std::uint32_t r = 0; r < rows; ++r) {
      const double el = (sw.v_min_deg + r * sw.v_step_deg) * kStationDeg;
      const Eigen::Vector3d local_dir(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
      const Eigen::Vector3d dir = rot * local_dir;
      const auto hit = scene.cast(origin, dir, sw.max_range_m);
      if (!hit || hit->range_m < sw.min_range_m) continue;
      const std::uint64_t key = hash64(key0 ^ hash64((static_cast<std::uint64_t>(c) << 32) | r));
      const double u1 = std::max(hash_uniform(key ^ 0xA5A5A5A5ULL), 1e-300);
      const double u2 = hash_uniform(key ^ 0x5A5A5A5AULL);
      const double gauss = std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
      const double measured = hit->range_m + sw.range_noise_m * gauss;
      out.points.push_back(measured * local_dir);
      out.colors.push_back(hit->color);
      const double strength = static_cast<double>(hit->reflectance) * std::fabs(dir.dot(hit->normal));
      out.intensity.push_back(static_cast<float>(std::clamp(std::sqrt(strength), 0.0, 1.0)));
      out.label.push_back(static_cast<float>(hit->label));
    }
  });
  PointCloud pc;
  pc.unit = "m";
  auto& label = pc.scalars["truth_label"];
  for (const auto& c : cols) {
    pc.points.insert(pc.points.end(), c.points.begin(), c.points.end());
    pc.colors.insert(pc.colors.end(), c.colors.begin(), c.colors.end());
    pc.intensity.insert(pc.intensity.end(), c.intensity.begin(), c.intensity.end());
    label.insert(label.end(), c.label.begin(), c.label.end());
  }
  return pc;
}

}  // namespace

std::string station_scene_yaml(StationScenePreset preset) {
  std::string yaml = R"(type: tunnel
design:
  units: m
  allowable_error_m: 0.15
  axis: {type: straight, start: [100.0, 200.0, 50.0], end: [124.0, 218.0, 50.0], up: [0, 0, 1]}
  profile: {type: circular, radius_m: 4.0, bottom_y_m: -2.5, open_bottom: true}
)";
  switch (preset) {
    case StationScenePreset::constrained:
      yaml += "excavation: {smooth_rms_m: 0.04, smooth_wavelength_m: 3.0, blocks_per_100m2: 4, mean_m: 0.03}\n"
              "clutter: {scaffolding: 2, people: 1, vehicles: 0, stray_fraction: 0.001}\nface_offset_m: 0.6\n";
      break;
    case StationScenePreset::overbreak:
      yaml += "excavation: {smooth_rms_m: 0.04, smooth_wavelength_m: 3.0, blocks_per_100m2: 0, mean_m: 0.03}\n"
              "clutter: {scaffolding: 0, people: 0, vehicles: 0, stray_fraction: 0}\nface_offset_m: 100\n";
      break;
    case StationScenePreset::smooth:
      yaml += "excavation: {smooth_rms_m: 0.0, blocks_per_100m2: 0, mean_m: 0.0}\n"
              "clutter: {scaffolding: 0, people: 0, vehicles: 0, stray_fraction: 0}\nfloor_roughness_m: 0.0\nface_offset_m: 100\n";
      break;
  }
  return yaml;
}

Result<StationScenePreset> parse_station_scene_preset(std::string_view name) {
  if (name == "constrained") return StationScenePreset::constrained;
  if (name == "overbreak") return StationScenePreset::overbreak;
  if (name == "smooth") return StationScenePreset::smooth;
  return fail(Errc::invalid_argument, "unknown scene preset '{}' (presets: constrained, overbreak, smooth)", name);
}

Result<std::vector<StationScan>> simulate_stations(const TunnelScene& scene, const StationSetParams& p) {
  const auto& sw = p.sweep;
  if (p.stations < 1 || p.stations > 200) return fail(Errc::invalid_argument, "stations: {} (1 to 200)", p.stations);
  if (!(sw.h_step_deg >= 0.01 && sw.h_step_deg <= 10 && sw.v_step_deg >= 0.01 && sw.v_step_deg <= 10)) {
    return fail(Errc::invalid_argument, "angular steps {} x {} deg: each must be within 0.01 to 10 deg", sw.h_step_deg, sw.v_step_deg);
  }
  if (!(sw.v_max_deg > sw.v_min_deg) || !(sw.max_range_m > sw.min_range_m) || !(sw.range_noise_m >= 0)) {
    return fail(Errc::invalid_argument, "sweep: v_max_deg must exceed v_min_deg, max_range_m min_range_m, and range noise be >= 0");
  }
  if (!(p.pose_error_m >= 0) || !(p.pose_error_deg >= 0) || !(p.pose_error_deg < 90)) {
    return fail(Errc::invalid_argument, "pose errors {} m, {} deg: must be >= 0 (angle below 90 deg)", p.pose_error_m, p.pose_error_deg);
  }
  const double length = scene.params().design.length();
  std::vector<StationScan> out;
  for (std::uint32_t i = 0; i < p.stations; ++i) {
    const double s = p.first_chainage_m + i * p.spacing_m;
    if (s < 0.0 || s > length) {
      return fail(Errc::invalid_argument, "station {} at chainage {:.2f} m is outside the design's 0 to {:.2f} m", i, s, length);
    }
    const std::uint64_t key = hash64(p.seed ^ hash64(0x57A7104EULL + i));
    const auto frame = scene.params().design.axis.frame(s);
    Eigen::Vector3d t = frame.t;
    const double base_heading = std::atan2(t.y(), t.x());
    const double heading = base_heading + p.heading_jitter_deg * kStationDeg * (2.0 * hash_uniform(key ^ 1) - 1.0);
    const Eigen::Vector3d tilt_axis = Eigen::Vector3d(hash_uniform(key ^ 2) - 0.5, hash_uniform(key ^ 3) - 0.5, 0.0).normalized();
    const double tilt = p.tilt_deg * kStationDeg * hash_uniform(key ^ 4);
    StationScan st;
    st.name = fmt::format("station_{:02d}", i);
    st.chainage_m = s;
    st.truth = Eigen::Isometry3d::Identity();
    st.truth.linear() = (Eigen::AngleAxisd(tilt, tilt_axis) * Eigen::AngleAxisd(heading, Eigen::Vector3d::UnitZ())).toRotationMatrix();
    st.truth.translation() = scene.station_at(s, p.height_m);
    st.rough = st.truth;
    if (i > 0) {
      const Eigen::Vector3d dt = p.pose_error_m * station_unit_vector(key ^ 5);
      const Eigen::Vector3d axis = station_unit_vector(key ^ 6);
      // The error acts about the scanner (its rotation about the station, then the shift).
      st.rough.linear() = Eigen::AngleAxisd(p.pose_error_deg * kStationDeg, axis).toRotationMatrix() * st.truth.linear();
      st.rough.translation() = st.truth.translation() + dt;
    }
    st.cloud = sweep_station(scene, st.truth, sw, hash64(p.seed ^ hash64(0xC0FFEEULL + i)));
    if (st.cloud.empty()) return fail(Errc::invalid_argument, "station {} at chainage {:.2f} m saw nothing within {} m", i, s, sw.max_range_m);
    out.push_back(std::move(st));
  }
  return out;
}

Result<std::vector<std::filesystem::path>> write_station_set(const std::filesystem::path& dir, const std::vector<StationScan>& scans,
                                                             const TunnelScene& scene) {
  std::error_code ec;
  std::filesystem::create_directories(dir / "stations", ec);
  if (!ec) std::filesystem::create_directories(dir / "truth", ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the output folders: {}", dir.string(), ec.message());
  std::vector<std::filesystem::path> files;
  std::vector<formats::E57ScanToWrite> e57;
  std::vector<StationPose> truth, rough;
  for (const auto& s : scans) {
    formats::E57ScanToWrite w;
    w.cloud = &s.cloud;
    w.options.name = s.name;
    w.options.rotation = Eigen::Quaterniond(s.rough.linear());
    w.options.translation = s.rough.translation();
    e57.push_back(w);
    truth.push_back({s.name, s.truth});
    rough.push_back({s.name, s.rough});
    const auto ply = dir / "stations" / (s.name + ".ply");
    formats::PlyWriteOptions po;
    po.comments.push_back(fmt::format("station {} at chainage {:.3f} m, local frame (pose in rough_poses.csv)", s.name, s.chainage_m));
    LITHOSCAN_TRY(formats::write_ply(ply, s.cloud, po));
    files.push_back(ply);
    const auto las = dir / "stations" / (s.name + ".las");
    LITHOSCAN_TRY(formats::write_las(las, s.cloud));
    files.push_back(las);
  }
  const auto e57_file = dir / "scans.e57";
  LITHOSCAN_TRY(formats::write_e57(e57_file, std::span<const formats::E57ScanToWrite>(e57)));
  files.insert(files.begin(), e57_file);
  LITHOSCAN_TRY(write_file_atomic(dir / "rough_poses.csv", format_station_poses(rough)));
  files.push_back(dir / "rough_poses.csv");
  LITHOSCAN_TRY(write_file_atomic(dir / "truth" / "poses.csv", format_station_poses(truth)));
  files.push_back(dir / "truth" / "poses.csv");
  auto t = scene.export_truth(dir / "truth");
  if (!t) return fail(t.error());
  files.insert(files.end(), t->begin(), t->end());
  return files;
}

}  // namespace lithoscan::sim
