// SPDX-License-Identifier: GPL-3.0-or-later
// ConfocalMicroscope: the composite of the roles a laser scanning confocal needs (a laser source, an
// objective turret, a scan head, a focus drive and detector channels; optionally an xy stage). It validates a whole settings
// set before anything moves, applies it, and acquires one slice (focus move + scan). The acquisition
// engine and the daemon use it; the devices stay owned by the DeviceSet it was assembled from.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/hal/optics.hpp"
#include "lithoscan/hal/registry.hpp"
#include "lithoscan/hal/roles.hpp"

namespace lithoscan::hal {

struct DetectorSettings {
  std::optional<double> gain;
  std::optional<std::int64_t> offset;
};

// What a plan asks of the microscope. Unset optionals keep the device's current value.
struct MicroscopeSettings {
  std::string objective = "20x";
  std::int64_t laser_nm = 488;
  std::optional<double> laser_power_pct;
  std::uint32_t format_x = 512;
  std::uint32_t format_y = 512;
  std::int64_t scan_hz = 400;
  double zoom = 1.0;
  bool bidirectional = false;
  std::int64_t line_average = 1;
  std::optional<std::int64_t> bit_depth;
  std::vector<std::string> channels{"fluorescence", "reflection", "transmission"};
  std::map<std::string, DetectorSettings> detectors;  // by channel name
};

// The consequences of a valid settings set, for run.json, OME-XML and the operator.
struct ValidatedSettings {
  MicroscopeSettings settings;       // canonical values (aliases resolved)
  Objective objective;
  double pixel_size_um = 0.0;        // x and y (square pixels: the field is square)
  double pixel_size_y_um = 0.0;
  double scan_field_um = 0.0;
  double lateral_fwhm_um = 0.0;
  double axial_fwhm_um = 0.0;
  double nyquist_z_step_um = 0.0;
  std::chrono::microseconds frame_time{0};
  int bit_depth = 8;
  PixelType pixel_type = PixelType::u8;
  std::vector<std::string> warnings;  // valid but questionable (undersampling, ...)
};

class ConfocalMicroscope {
 public:
  // Finds one device of each role (several detectors) in `devices`; fails naming the missing role.
  static Result<ConfocalMicroscope> assemble(const DeviceSet& devices);

  // Checks every setting against the devices' allowed values and limits, and the z range
  // [z_first, z_last] against the focus travel, without changing anything. `z_step_um` (> 0) drives the
  // axial sampling warning.
  [[nodiscard]] Result<ValidatedSettings> validate(const MicroscopeSettings& settings, double z_first_um,
                                                   double z_last_um, double z_step_um) const;
  // Validates, then sets every device. On failure some devices may already be set (hardware cannot be
  // transactional); the error says which device refused.
  Result<ValidatedSettings> apply(const MicroscopeSettings& settings, double z_first_um, double z_last_um,
                                  double z_step_um);

  // Moves the focus to z and scans one frame per channel. Acquisition thread only.
  Result<FrameSet> acquire_slice(std::int32_t z_index, double z_um, const std::vector<std::string>& channels);

  // Locks or unlocks every device against outside changes for the duration of a run.
  void lock_for_run(bool locked);

  [[nodiscard]] LaserSource& laser() const { return *laser_; }
  [[nodiscard]] ObjectiveTurret& turret() const { return *turret_; }
  [[nodiscard]] ScanHead& scan_head() const { return *scan_head_; }
  [[nodiscard]] FocusDrive& focus() const { return *focus_; }
  // The sample stage, when the profile has an xy_stage device (tile scans need one); else nullptr.
  [[nodiscard]] XyStage* stage() const { return stage_; }
  [[nodiscard]] const std::vector<Detector*>& detectors() const { return detectors_; }
  [[nodiscard]] Detector* detector(std::string_view channel) const;
  [[nodiscard]] std::vector<Device*> all_devices() const;

 private:
  LaserSource* laser_ = nullptr;
  ObjectiveTurret* turret_ = nullptr;
  ScanHead* scan_head_ = nullptr;
  FocusDrive* focus_ = nullptr;
  XyStage* stage_ = nullptr;  // optional
  std::vector<Detector*> detectors_;
};

}  // namespace lithoscan::hal
