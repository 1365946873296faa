// SPDX-License-Identifier: GPL-3.0-or-later
// Multi-station laser scans of a simulated tunnel, for registration (issue 22): N levelled stations
// along the design axis, each swept in its own local frame (scanner at the origin, z up, x along its
// heading), every scan's true pose kept and a rough pose made from it by an injected error of a given
// size (a translation of pose_error_m in a seeded random direction, a rotation of pose_error_deg about a
// seeded random axis; the first station is the datum and keeps its true pose). write_station_set()
// writes what a surveyor would bring home: one E57 with every scan and its rough pose, PLY and LAS per
// station (local frames), and the truth in truth/poses.csv. `lithoscan simulate-stations` drives it.
// Pure functions; deterministic for a seed whatever the thread count.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"

namespace lithoscan::sim {

struct StationSweepParams {
  double h_step_deg = 0.4, v_step_deg = 0.4;
  double v_min_deg = -60.0, v_max_deg = 90.0;
  double range_noise_m = 0.002;  // 1 sigma, along the ray
  double max_range_m = 40.0, min_range_m = 0.6;
};

struct StationSetParams {
  std::uint32_t stations = 3;
  double first_chainage_m = 8.0;   // along the design axis
  double spacing_m = 8.0;
  double height_m = 1.5;           // above the floor
  double heading_jitter_deg = 30;  // each station's heading: the axis direction plus a seeded offset up to this
  double tilt_deg = 0.2;           // residual tilt of the levelled scanner (seeded, up to this)
  double pose_error_m = 0.2;       // size of the injected error of every rough pose but the first
  double pose_error_deg = 2.0;
  StationSweepParams sweep;
  std::uint64_t seed = 1;
};

struct StationScan {
  std::string name;                 // "station_00", ...
  PointCloud cloud;                 // local frame; scalars truth_label
  Eigen::Isometry3d truth = Eigen::Isometry3d::Identity();  // local -> project frame
  Eigen::Isometry3d rough = Eigen::Isometry3d::Identity();  // truth with the injected error
  double chainage_m = 0.0;
};

// Built-in tunnel scenes for registration (a straight 30 m tunnel along (0.8, 0.6, 0) from (100, 200,
// 50), radius 4 m, open floor 2.5 m below the axis), as the YAML of a scene map:
//   constrained: over-break (0.04 m RMS, 3 m wavelength), blocks, two scaffolds, a person, the face 0.6 m
//                beyond the end: every direction fixed;
//   overbreak:   the over-break alone (no blocks, clutter or face in range);
//   smooth:      no over-break, a flat floor, nothing else: it slides along its axis.
enum class StationScenePreset : std::uint8_t { constrained, overbreak, smooth };
std::string station_scene_yaml(StationScenePreset preset);
Result<StationScenePreset> parse_station_scene_preset(std::string_view name);
inline const Eigen::Vector3d kStationPresetAxis{0.8, 0.6, 0.0};

Result<std::vector<StationScan>> simulate_stations(const TunnelScene& scene, const StationSetParams& params);

// DIR/scans.e57 (every scan, rough poses), DIR/stations/<name>.ply and .las (local frames),
// DIR/rough_poses.csv, DIR/truth/poses.csv, DIR/truth/design.yaml and scene.json. Returns the files.
Result<std::vector<std::filesystem::path>> write_station_set(const std::filesystem::path& dir, const std::vector<StationScan>& scans,
                                                             const TunnelScene& scene);

}  // namespace lithoscan::sim
