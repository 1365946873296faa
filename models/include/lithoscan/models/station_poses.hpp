// SPDX-License-Identifier: GPL-3.0-or-later
// Station poses of a multi-station laser survey as one CSV layout, shared by the simulator's truth
// (truth/poses.csv), `lithoscan register --poses` (rough poses in) and its poses.csv (refined poses
// out): a header line "name,tx,ty,tz,qw,qx,qy,qz", then one line per scan; a pose maps the scan's
// local frame into the project frame (p_project = R p_local + t, R from the unit quaternion).
// Pure functions.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

struct StationPose {
  std::string name;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
};

std::string format_station_poses(const std::vector<StationPose>& poses);
// Errors name the file and line (a field that is not a number, a wrong field count, a zero quaternion).
Result<std::vector<StationPose>> read_station_poses(const std::filesystem::path& file);

// Distance and angle (deg) between two poses: |t_a - t_b| and the angle of R_a^T R_b.
struct PoseDifference {
  double translation_m = 0.0, rotation_deg = 0.0;
};
PoseDifference pose_difference(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) noexcept;

}  // namespace lithoscan
