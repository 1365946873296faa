// SPDX-License-Identifier: GPL-3.0-or-later
// The stage-to-image calibration of an xy stage (issue 21): the 2 x 2 matrix M that maps a stage move
// (dx, dy) in stage micrometres to the move of the field of view over the sample in micrometres along
// the image axes (x: columns to the right, y: rows downwards):  image = M * stage. It holds the
// rotation between the stage and the camera or scan axes, the flips (an axis wired or mounted the
// other way) and the scale (a stage whose counts per micrometre are slightly off). `lithoscan
// calibrate-stage` measures it; every tile plan converts its tile centres (sample coordinates, the
// image frame) to stage moves with M^-1 (acquisition/src/engine.cpp). docs/hardware.md "Stage calibration".
//
// File (YAML, written by calibrate-stage; named by the profile's `calibration:` key of the xy_stage):
//   format: lithoscan-stage-calibration
//   version: 1
//   matrix: [[m00, m01], [m10, m11]]     # image_um = matrix * stage_um
//   (rotation_deg, flip, scale, rms_residual_px ... are written for people; only matrix is read)
#pragma once

#include <array>
#include <filesystem>
#include <optional>
#include <string>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan::hal {

struct StageCalibration {
  // Row major: image_x = m[0] * sx + m[1] * sy; image_y = m[2] * sx + m[3] * sy.
  std::array<double, 4> m{1.0, 0.0, 0.0, 1.0};
  std::string source;  // the file it came from, or "profile" / "identity"

  [[nodiscard]] std::array<double, 2> to_image(double sx, double sy) const noexcept {
    return {m[0] * sx + m[1] * sy, m[2] * sx + m[3] * sy};
  }
  [[nodiscard]] double determinant() const noexcept { return m[0] * m[3] - m[1] * m[2]; }
  // The stage move for an image-frame move (M^-1); the matrix must not be singular (parse refuses it).
  [[nodiscard]] std::array<double, 2> to_stage(double ix, double iy) const noexcept {
    const double d = determinant();
    return {(m[3] * ix - m[1] * iy) / d, (-m[2] * ix + m[0] * iy) / d};
  }
  [[nodiscard]] bool identity() const noexcept { return m == std::array<double, 4>{1.0, 0.0, 0.0, 1.0}; }
};

// M written as  scale * R(rotation) * diag(1, flip_y ? -1 : 1) * [[1, shear], [0, aspect]]-like terms:
// the closest similarity (rotation, one uniform scale, a flip of the image y axis when the determinant
// is negative) and what is left of it. A flip of x at angle a is the same matrix as a flip of y at
// a + 180 degrees, so a flip is always reported as one of y.
struct StageDecomposition {
  double rotation_deg = 0.0;  // (-180, 180]
  bool flip = false;          // the determinant is negative (one axis reversed), reported as flip_y
  double scale = 1.0;         // mean of the two column lengths
  double scale_x = 1.0, scale_y = 1.0;  // column lengths: image um per stage um of each axis
  double skew_deg = 0.0;      // departure of the two stage axes from perpendicular, in the image
};
StageDecomposition decompose(const StageCalibration& c);
// The matrix of scale * R(rotation_deg) * diag(flip_x ? -1 : 1, flip_y ? -1 : 1).
StageCalibration compose(double rotation_deg, bool flip_x, bool flip_y, double scale);

// Reads `matrix: [[a, b], [c, d]]` from a node (a calibration file or an inline map of the profile).
// Refused: a missing or misshapen matrix, a singular one, a scale outside 0.01 to 100.
Result<StageCalibration> parse_stage_calibration(const ConfigNode& node);
Result<StageCalibration> load_stage_calibration(const std::filesystem::path& file);
// The calibration of a profile's xy_stage entry (its `calibration:` key): a file name (relative to the
// profile's folder; a file that does not exist yet is no calibration, so that calibrate-stage can write
// it) or an inline map with `matrix`. nullopt without the key or the file.
Result<std::optional<StageCalibration>> profile_stage_calibration(const ConfigNode& device_entry);
// The file the entry's `calibration:` key names, resolved (nullopt: no key, or an inline map).
std::optional<std::filesystem::path> profile_calibration_file(const ConfigNode& device_entry);

// The file's text (`extra` YAML lines, e.g. the fit's residuals, appended as they are).
std::string stage_calibration_yaml(const StageCalibration& c, const std::string& extra = {});

}  // namespace lithoscan::hal
