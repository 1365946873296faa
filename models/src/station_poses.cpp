// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/models/station_poses.hpp"

#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>

#include <fmt/format.h>

namespace lithoscan {

std::string format_station_poses(const std::vector<StationPose>& poses) {
  std::string out = "name,tx,ty,tz,qw,qx,qy,qz\n";
  for (const auto& p : poses) {
    const Eigen::Quaterniond q(p.pose.rotation());
    const Eigen::Vector3d t = p.pose.translation();
    out += fmt::format("{},{:.6f},{:.6f},{:.6f},{:.12f},{:.12f},{:.12f},{:.12f}\n", p.name, t.x(), t.y(), t.z(), q.w(), q.x(), q.y(), q.z());
  }
  return out;
}

Result<std::vector<StationPose>> read_station_poses(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) return fail(Errc::not_found, "{}: cannot read the poses file", file.string());
  std::vector<StationPose> out;
  std::string line;
  int no = 0;
  while (std::getline(in, line)) {
    ++no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty() || line[0] == '#' || line.rfind("name", 0) == 0) continue;
    std::vector<std::string> f;
    std::istringstream fields(line + ",");
    for (std::string item; std::getline(fields, item, ',');) f.push_back(item);
    if (f.size() != 8) return fail(Errc::invalid_argument, "{}:{}: expected name,tx,ty,tz,qw,qx,qy,qz ({} fields)", file.string(), no, f.size());
    double v[7];
    for (int k = 0; k < 7; ++k) {
      char* e = nullptr;
      v[k] = std::strtod(f[static_cast<std::size_t>(k) + 1].c_str(), &e);
      if (e == f[static_cast<std::size_t>(k) + 1].c_str() || *e != '\0' || !std::isfinite(v[k])) {
        return fail(Errc::invalid_argument, "{}:{}: '{}' is not a number", file.string(), no, f[static_cast<std::size_t>(k) + 1]);
      }
    }
    Eigen::Quaterniond q(v[3], v[4], v[5], v[6]);
    if (!(q.norm() > 1e-9)) return fail(Errc::invalid_argument, "{}:{}: the quaternion (qw,qx,qy,qz) is zero", file.string(), no);
    q.normalize();
    StationPose p;
    p.name = f[0];
    p.pose = Eigen::Isometry3d::Identity();
    p.pose.linear() = q.toRotationMatrix();
    p.pose.translation() = Eigen::Vector3d(v[0], v[1], v[2]);
    out.push_back(std::move(p));
  }
  if (out.empty()) return fail(Errc::invalid_argument, "{}: no poses in the file", file.string());
  return out;
}

PoseDifference pose_difference(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) noexcept {
  PoseDifference d;
  d.translation_m = (a.translation() - b.translation()).norm();
  const Eigen::AngleAxisd aa(a.rotation().transpose() * b.rotation());
  d.rotation_deg = std::fabs(aa.angle()) * 180.0 / std::numbers::pi;
  return d;
}

}  // namespace lithoscan
