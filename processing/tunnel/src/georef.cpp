// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/georef.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include <Eigen/SVD>
#include <fmt/format.h>
#include <proj.h>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::tunnel {
namespace {

std::string georef_trim(std::string s) {
  const auto a = s.find_first_not_of(" \t\r");
  const auto b = s.find_last_not_of(" \t\r");
  return a == std::string::npos ? std::string() : s.substr(a, b - a + 1);
}

bool georef_number(const std::string& text, double& out) {
  const std::string t = georef_trim(text);
  if (t.empty()) return false;
  char* end = nullptr;
  out = std::strtod(t.c_str(), &end);
  return end == t.c_str() + t.size() && std::isfinite(out);
}

}  // namespace

Result<std::vector<ControlPoint>> read_control_points(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) return fail(Errc::not_found, "--control {}: cannot read the file", file.string());
  std::vector<ControlPoint> pts;
  std::string line;
  int number = 0;
  bool first = true;
  while (std::getline(in, line)) {
    ++number;
    if (const auto hash = line.find('#'); hash != std::string::npos) line.resize(hash);
    if (georef_trim(line).empty()) continue;
    std::vector<std::string> fields;
    std::stringstream ss(line);
    for (std::string f; std::getline(ss, f, ',');) fields.push_back(georef_trim(f));
    double probe = 0;
    if (first && fields.size() >= 2 && !georef_number(fields[1], probe)) {
      first = false;  // a header
      continue;
    }
    first = false;
    if (fields.size() != 7) {
      return fail(Errc::parse_error, "{}:{}: expected 7 fields (id,scan_x,scan_y,scan_z,x,y,z), got {}", file.string(), number, fields.size());
    }
    ControlPoint p;
    p.id = fields[0];
    double v[6];
    for (int k = 0; k < 6; ++k) {
      if (!georef_number(fields[static_cast<std::size_t>(k + 1)], v[k])) {
        return fail(Errc::parse_error, "{}:{}: field {} ('{}') is not a number", file.string(), number, k + 2, fields[static_cast<std::size_t>(k + 1)]);
      }
    }
    p.scan = Eigen::Vector3d(v[0], v[1], v[2]);
    p.world = Eigen::Vector3d(v[3], v[4], v[5]);
    pts.push_back(std::move(p));
  }
  if (pts.empty()) return fail(Errc::invalid_argument, "--control {}: no control points in the file", file.string());
  return pts;
}

Result<Georeference> fit_georeference(std::span<const ControlPoint> pts, GeorefModel model) {
  const std::size_t n = pts.size();
  if (n < 3) return fail(Errc::invalid_argument, "--control: {} control point{}; a transform needs at least 3 (not on one line)", n, n == 1 ? "" : "s");
  // Umeyama (1991), eqs. 34-42: centroids, covariance Sigma_xy = 1/n sum (y - my)(x - mx)^T = U D V^T,
  // R = U S V^T with S = diag(1, 1, det(U) det(V)), c = tr(D S) / sigma_x^2, t = my - c R mx.
  Eigen::Vector3d mx = Eigen::Vector3d::Zero(), my = Eigen::Vector3d::Zero();
  for (const auto& p : pts) {
    mx += p.scan;
    my += p.world;
  }
  mx /= static_cast<double>(n);
  my /= static_cast<double>(n);
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  double var_x = 0.0;
  for (const auto& p : pts) {
    cov += (p.world - my) * (p.scan - mx).transpose();
    var_x += (p.scan - mx).squaredNorm();
  }
  cov /= static_cast<double>(n);
  var_x /= static_cast<double>(n);
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d d = svd.singularValues();
  if (!(var_x > 0.0) || d(1) <= 1e-9 * std::max(d(0), 1e-300)) {
    return fail(Errc::invalid_argument, "--control: the {} control points lie on one line (or coincide): the rotation about that line is not determined", n);
  }
  Eigen::Matrix3d s = Eigen::Matrix3d::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0.0) s(2, 2) = -1.0;
  Georeference g;
  g.model = model;
  g.rotation = svd.matrixU() * s * svd.matrixV().transpose();
  g.scale = model == GeorefModel::similarity ? (d.asDiagonal() * s).trace() / var_x : 1.0;
  g.translation = my - g.scale * (g.rotation * mx);
  g.points.assign(pts.begin(), pts.end());
  double sum2 = 0.0;
  for (const auto& p : pts) {
    const Eigen::Vector3d r = p.world - g.apply(p.scan);
    g.residuals.push_back(r);
    sum2 += r.squaredNorm();
    g.max_m = std::max(g.max_m, r.norm());
  }
  g.rms_m = std::sqrt(sum2 / static_cast<double>(n));
  return g;
}

Result<Georeference> georeference_from_file(const std::filesystem::path& file, const std::string& model) {
  if (model != "rigid" && model != "similarity") return fail(Errc::invalid_argument, "--control-model {}: expected rigid or similarity", model);
  auto pts = read_control_points(file);
  if (!pts) return fail(pts.error());
  auto g = fit_georeference(*pts, model == "similarity" ? GeorefModel::similarity : GeorefModel::rigid);
  if (!g) return fail(Errc::invalid_argument, "{} ({})", g.error().message, file.string());
  g->source = file.string();
  return g;
}

void Georeference::apply(std::span<Eigen::Vector3d> points_in_place, unsigned workers) const {
  constexpr std::size_t kBlock = 1 << 15;
  const std::size_t blocks = (points_in_place.size() + kBlock - 1) / kBlock;
  parallel_for(
      0, blocks,
      [&](std::size_t b) {
        const std::size_t end = std::min(points_in_place.size(), (b + 1) * kBlock);
        for (std::size_t i = b * kBlock; i < end; ++i) points_in_place[i] = apply(points_in_place[i]);
      },
      workers == 0 ? default_worker_count() : workers);
}

nlohmann::json Georeference::to_json() const {
  nlohmann::json per = nlohmann::json::array();
  for (std::size_t i = 0; i < points.size(); ++i) {
    const auto& r = residuals[i];
    per.push_back({{"id", points[i].id},
                   {"scan", {points[i].scan.x(), points[i].scan.y(), points[i].scan.z()}},
                   {"surveyed", {points[i].world.x(), points[i].world.y(), points[i].world.z()}},
                   {"residual_m", {r.x(), r.y(), r.z()}},
                   {"residual_norm_m", r.norm()}});
  }
  nlohmann::json rot = nlohmann::json::array();
  for (int r = 0; r < 3; ++r) rot.push_back({rotation(r, 0), rotation(r, 1), rotation(r, 2)});
  const double angle_deg = std::acos(std::clamp((rotation.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / 3.14159265358979323846;
  return {{"control_file", source},
          {"model", model == GeorefModel::similarity ? "similarity" : "rigid"},
          {"method", "closed-form least squares (Umeyama 1991; Horn 1987)"},
          {"points", points.size()},
          {"rotation", rot},
          {"rotation_angle_deg", angle_deg},
          {"translation_m", {translation.x(), translation.y(), translation.z()}},
          {"scale", scale},
          {"residual_rms_m", rms_m},
          {"residual_max_m", max_m},
          {"residuals", per}};
}

Result<std::string> resolve_crs(const std::string& spec_in) {
  std::string spec = georef_trim(spec_in);
  if (spec.empty()) return std::string();
  if (std::all_of(spec.begin(), spec.end(), [](char c) { return c >= '0' && c <= '9'; })) spec = "EPSG:" + spec;
  PJ_CONTEXT* ctx = proj_context_create();
  if (ctx == nullptr) return fail(Errc::internal, "PROJ: cannot create a context");
  proj_log_level(ctx, PJ_LOG_NONE);
  PJ* crs = proj_create(ctx, spec.c_str());
  Result<std::string> out = fail(Errc::invalid_argument, "--crs '{}': not a coordinate reference system PROJ knows (an EPSG code such as "
                                                         "EPSG:25832, or WKT){}", spec.size() > 80 ? spec.substr(0, 80) + "..." : spec,
                                 crs == nullptr ? fmt::format(": {}", proj_context_errno_string(ctx, proj_context_errno(ctx))) : std::string());
  if (crs != nullptr && proj_is_crs(crs)) {
    const char* wkt = proj_as_wkt(ctx, crs, PJ_WKT1_GDAL, nullptr);
    if (wkt == nullptr) wkt = proj_as_wkt(ctx, crs, PJ_WKT2_2019, nullptr);
    if (wkt != nullptr) out = std::string(wkt);
  }
  if (crs != nullptr) proj_destroy(crs);
  proj_context_destroy(ctx);
  return out;
}

}  // namespace lithoscan::processing::tunnel
