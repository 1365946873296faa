// SPDX-License-Identifier: GPL-3.0-or-later
// Georeferencing (issue 22): surveyed control points (targets whose coordinates a total station
// measured, and their positions in the scan) give the transform from the scan's frame into the survey
// frame, a rigid motion (R, t) or a similarity (s R, t), in closed form: the least-squares solution of
// Umeyama (1991), "Least-squares estimation of transformation parameters between two point patterns",
// IEEE TPAMI 13(4), 376-380 (the SVD form of Horn's 1987 closed-form absolute orientation, with the
// reflection excluded). Residuals are reported per point. And the coordinate reference system of the
// survey frame: an EPSG code or WKT, turned into OGC WKT with PROJ for the LAS WKT record and E57's
// coordinateMetadata. Pure functions, re-entrant.
#pragma once

#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"

namespace lithoscan::processing::tunnel {

struct ControlPoint {
  std::string id;
  Eigen::Vector3d scan = Eigen::Vector3d::Zero();   // where the target is in the scan
  Eigen::Vector3d world = Eigen::Vector3d::Zero();  // its surveyed coordinates
};

// A CSV of control points: `id,scan_x,scan_y,scan_z,x,y,z` a line (a first line that is not numeric is
// a header; '#' starts a comment). Errors name the file and line.
Result<std::vector<ControlPoint>> read_control_points(const std::filesystem::path& file);

enum class GeorefModel : std::uint8_t { rigid, similarity };

struct Georeference {
  GeorefModel model = GeorefModel::rigid;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  double scale = 1.0;
  std::vector<ControlPoint> points;
  std::vector<Eigen::Vector3d> residuals;  // per point: world - transformed scan position (m)
  double rms_m = 0.0, max_m = 0.0;
  std::string source;                      // the control file

  [[nodiscard]] Eigen::Vector3d apply(const Eigen::Vector3d& p) const noexcept { return scale * (rotation * p) + translation; }
  // Transforms every point in place (over `workers` threads, 0: every core).
  void apply(std::span<Eigen::Vector3d> points_in_place, unsigned workers = 0) const;
  [[nodiscard]] nlohmann::json to_json() const;
};

// The least-squares transform of `points` (at least 3, not collinear). Fails naming the problem.
Result<Georeference> fit_georeference(std::span<const ControlPoint> points, GeorefModel model);
// read_control_points + fit_georeference; `model`: "rigid" or "similarity".
Result<Georeference> georeference_from_file(const std::filesystem::path& file, const std::string& model);

// The CRS as OGC WKT (WKT1 as LAS 1.4 R15 asks, WKT2 when the CRS has no WKT1 form): `spec` is
// "EPSG:n", a bare number n, or WKT (checked by PROJ). Fails on an unknown code or WKT that does not parse.
Result<std::string> resolve_crs(const std::string& spec);

}  // namespace lithoscan::processing::tunnel
