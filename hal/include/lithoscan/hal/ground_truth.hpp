// SPDX-License-Identifier: GPL-3.0-or-later
// GroundTruthSource: implemented by simulated back ends that know what they imaged. The acquisition
// engine asks the scan head (or scanner) for it through dynamic_cast, so it never names a simulator.
// ScanTruthSource is the laser-scanner counterpart: per-point truth travels with the sectors as
// PointCloud scalars named "truth_*" (the scan engine stores them apart from the scan), and the scene's
// own truth (its design, its objects) is exported once per run.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan::hal {

// The stack as stored: voxel (column, row, slice) has its centre at
// (column * pixel_x_um, row * pixel_y_um, slice * z_step_um) in the stack frame.
struct StackGeometry {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::uint32_t slices = 0;
  double pixel_x_um = 1.0;
  double pixel_y_um = 1.0;
  double z_first_um = 0.0;  // focus position of slice 0
  double z_step_um = 1.0;
};

class GroundTruthSource {
 public:
  virtual ~GroundTruthSource() = default;
  // Writes the ground truth of the imaged volume into `dir`; returns the files written.
  virtual Result<std::vector<std::filesystem::path>> export_ground_truth(const StackGeometry& geometry,
                                                                         const std::filesystem::path& dir) const = 0;
};

// A simulated xy stage knows where it really is: the reported position plus its error model's
// (repeatability, backlash, drift, random) error. A tile scan records both for each tile (truth.json).
class StageTruthSource {
 public:
  virtual ~StageTruthSource() = default;
  // The true position now, um.
  [[nodiscard]] virtual std::pair<double, double> true_position_um() const = 0;
  // Where the field of view really is over the sample now, um along the image axes: the true position
  // through the stage's true stage-to-image transform (a simulator's `stage.to_image`; the identity by
  // default). A tile scan records it (truth.json true_field_um) to check a calibration against.
  [[nodiscard]] virtual std::pair<double, double> true_field_um() const { return true_position_um(); }
  // The error model's parameters ({"repeatability_um", 0.5}, ...), for the truth file.
  [[nodiscard]] virtual std::vector<std::pair<std::string, double>> error_model() const = 0;
};

// Per-point truth scalars a simulated scanner attaches to its sectors' points:
//   truth_label      scene label (index into truth_labels())
//   truth_deviation  scene-defined truth value (the tunnel scene: true deviation from the design, m)
//   truth_dx, truth_dy, truth_dz   noise-free point minus measured point (m)
inline constexpr const char* kTruthScalarPrefix = "truth_";

class ScanTruthSource {
 public:
  virtual ~ScanTruthSource() = default;
  // Names of the values of the per-point truth_label scalar.
  [[nodiscard]] virtual std::vector<std::string> truth_labels() const = 0;
  // Writes the scene's ground truth (e.g. design.yaml, scene.json) into `dir`; returns the files.
  virtual Result<std::vector<std::filesystem::path>> export_scan_truth(const std::filesystem::path& dir) const = 0;
};

}  // namespace lithoscan::hal
