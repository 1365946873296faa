// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/hal/stage_calibration.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

#include <fmt/format.h>

namespace lithoscan::hal {

StageDecomposition decompose(const StageCalibration& c) {
  const auto& m = c.m;
  StageDecomposition d;
  d.flip = c.determinant() < 0.0;
  // The closest rotation to M (or to M diag(1, -1) when flipped): atan2 of the antisymmetric and
  // symmetric parts (the polar decomposition of a 2 x 2 matrix).
  const double a = m[0], b = d.flip ? -m[1] : m[1], cc = m[2], e = d.flip ? -m[3] : m[3];
  d.rotation_deg = std::atan2(cc - b, a + e) * 180.0 / std::numbers::pi;
  if (d.rotation_deg <= -180.0) d.rotation_deg += 360.0;
  d.scale_x = std::hypot(m[0], m[2]);
  d.scale_y = std::hypot(m[1], m[3]);
  d.scale = 0.5 * (d.scale_x + d.scale_y);
  const double cosine = (m[0] * m[1] + m[2] * m[3]) / std::max(d.scale_x * d.scale_y, 1e-300);
  d.skew_deg = 90.0 - std::acos(std::clamp(cosine, -1.0, 1.0)) * 180.0 / std::numbers::pi;
  return d;
}

StageCalibration compose(double rotation_deg, bool flip_x, bool flip_y, double scale) {
  const double t = rotation_deg * std::numbers::pi / 180.0, fx = flip_x ? -1.0 : 1.0, fy = flip_y ? -1.0 : 1.0;
  StageCalibration c;
  c.m = {scale * std::cos(t) * fx, -scale * std::sin(t) * fy, scale * std::sin(t) * fx, scale * std::cos(t) * fy};
  c.source = "composed";
  return c;
}

Result<StageCalibration> parse_stage_calibration(const ConfigNode& node) {
  auto matrix = node.child("matrix");
  if (!matrix) return fail(matrix.error());
  auto rows = matrix->elements();
  if (!rows || rows->size() != 2) {
    return fail(matrix->error(Errc::invalid_argument, "expected [[m00, m01], [m10, m11]] (image um = matrix * stage um)"));
  }
  StageCalibration c;
  for (std::size_t r = 0; r < 2; ++r) {
    auto v = (*rows)[r].as_list<double>();
    if (!v) return fail(v.error());
    if (v->size() != 2) return fail((*rows)[r].error(Errc::invalid_argument, "a row of the matrix has two numbers"));
    c.m[2 * r] = (*v)[0];
    c.m[2 * r + 1] = (*v)[1];
  }
  const double det = std::fabs(c.determinant());
  if (!(det > 1e-4 && det < 1e4)) {
    return fail(matrix->error(Errc::invalid_argument,
                              fmt::format("the matrix is singular or absurd (|determinant| {:.3g}; a stage maps about 1 um to 1 um)", det)));
  }
  const auto d = decompose(c);
  if (d.scale_x < 0.01 || d.scale_x > 100.0 || d.scale_y < 0.01 || d.scale_y > 100.0) {
    return fail(matrix->error(Errc::invalid_argument, fmt::format("scale {:.4g} / {:.4g} image um per stage um is outside 0.01 to 100",
                                                                   d.scale_x, d.scale_y)));
  }
  c.source = node.source();
  return c;
}

Result<StageCalibration> load_stage_calibration(const std::filesystem::path& file) {
  auto doc = load_config_file(file);
  if (!doc) return fail(doc.error());
  auto format = doc->get_or<std::string>("format", "lithoscan-stage-calibration");
  if (!format) return fail(format.error());
  if (*format != "lithoscan-stage-calibration") {
    return fail(doc->child("format")->error(Errc::invalid_argument, fmt::format("'{}' is not a lithoscan-stage-calibration file", *format)));
  }
  auto c = parse_stage_calibration(*doc);
  if (!c) return fail(c.error());
  c->source = file.string();
  return c;
}

std::optional<std::filesystem::path> profile_calibration_file(const ConfigNode& device_entry) {
  auto key = device_entry.optional_child("calibration");
  if (!key || !key->is_scalar()) return std::nullopt;
  auto name = key->as<std::string>();
  if (!name || name->empty()) return std::nullopt;
  std::filesystem::path p(*name);
  if (p.is_absolute()) return p;
  std::error_code ec;
  const std::filesystem::path profile(device_entry.source());
  if (std::filesystem::is_regular_file(profile, ec)) return profile.parent_path() / p;
  return p;
}

Result<std::optional<StageCalibration>> profile_stage_calibration(const ConfigNode& device_entry) {
  auto key = device_entry.optional_child("calibration");
  if (!key) return std::optional<StageCalibration>{};
  if (key->is_map()) {
    auto c = parse_stage_calibration(*key);
    if (!c) return fail(c.error());
    c->source = key->where();
    return std::optional<StageCalibration>{*c};
  }
  const auto file = profile_calibration_file(device_entry);
  if (!file) return fail(key->error(Errc::invalid_argument, "expected a calibration file name or {matrix: [[a, b], [c, d]]}"));
  std::error_code ec;
  if (!std::filesystem::exists(*file, ec)) return std::optional<StageCalibration>{};  // not measured yet
  auto c = load_stage_calibration(*file);
  if (!c) return fail(key->error(c.error().code, fmt::format("calibration {}", c.error().message)));
  return std::optional<StageCalibration>{*c};
}

std::string stage_calibration_yaml(const StageCalibration& c, const std::string& extra) {
  const auto d = decompose(c);
  std::string out = "# The stage-to-image calibration of an xy stage (docs/hardware.md, \"Stage calibration\"):\n"
                    "# image_um = matrix * stage_um. Written by lithoscan calibrate-stage; only `matrix` is read.\n"
                    "format: lithoscan-stage-calibration\nversion: 1\n";
  out += fmt::format("matrix: [[{:.9g}, {:.9g}], [{:.9g}, {:.9g}]]\n", c.m[0], c.m[1], c.m[2], c.m[3]);
  out += fmt::format("rotation_deg: {:.4f}\nflip: {}\nscale: {:.6f}\nscale_xy: [{:.6f}, {:.6f}]\nskew_deg: {:.4f}\n", d.rotation_deg,
                     d.flip ? "y" : "none", d.scale, d.scale_x, d.scale_y, d.skew_deg);
  out += extra;
  if (!out.empty() && out.back() != '\n') out += '\n';
  return out;
}

}  // namespace lithoscan::hal
