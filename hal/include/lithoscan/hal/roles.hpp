// SPDX-License-Identifier: GPL-3.0-or-later
// The device roles of a laser scanning confocal microscope. Each role declares its standard properties
// (so every back end shows the same names and units) and the operations the acquisition engine needs.
// Back ends derive from one role and implement its pure virtual hooks; they may refine a property's
// allowed values or limits by declaring it again (Device::add_property replaces by name).
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "lithoscan/core/frame.hpp"
#include "lithoscan/hal/device.hpp"
#include "lithoscan/hal/stage_calibration.hpp"

namespace lithoscan::hal {

// Laser lines of the Leica TCS SP5 II (paper 000, Table 1): 405 diode; argon 458, 475, 488, 514;
// HeNe 543; DPSS 561; HeNe 633.
struct LaserLine {
  std::int64_t wavelength_nm;
  std::string source;  // "405 Diode", "Argon", ...
};
const std::vector<LaserLine>& sp5_laser_lines();

// Properties: wavelength_nm (one of the lines), power_pct (0-100 %), enabled (emission on/off).
class LaserSource : public Device {
 public:
  LaserSource(std::string name, std::string backend, std::vector<LaserLine> lines);
  [[nodiscard]] const std::vector<LaserLine>& lines() const noexcept { return lines_; }
  [[nodiscard]] std::int64_t wavelength_nm() const { return as_integer(value("wavelength_nm")); }
  [[nodiscard]] double power_pct() const { return as_real(value("power_pct")); }
  [[nodiscard]] bool enabled() const { return as_bool(value("enabled")); }

 private:
  std::vector<LaserLine> lines_;
};

// Objectives of paper 000, Table 2 (10x/0.3, 20x/0.5, 40x/0.85) with their field number and immersion,
// from which the scan field and so the pixel size follow (see optics.hpp).
struct Objective {
  std::string name;                // "20x"
  double magnification = 1.0;
  double numerical_aperture = 0.1;
  double field_number_mm = 22.0;   // diameter of the intermediate image field
  std::string immersion = "air";   // air, water, oil, glycerol
  double refractive_index = 1.0;   // of the immersion medium
  double working_distance_mm = 1.0;
};
const std::vector<Objective>& sp5_objectives();

// Properties: objective (a position name); read-only magnification, numerical_aperture,
// field_number_mm, immersion, refractive_index of the objective in place.
class ObjectiveTurret : public Device {
 public:
  ObjectiveTurret(std::string name, std::string backend, std::vector<Objective> objectives);
  [[nodiscard]] const std::vector<Objective>& objectives() const noexcept { return objectives_; }
  [[nodiscard]] Result<Objective> find(std::string_view name) const;
  [[nodiscard]] Objective current() const;

 protected:
  // Moves the turret to `objective` (the back end's part of setting the objective property).
  virtual Result<void> select_objective(const Objective& objective) = 0;
  Result<void> on_set(const PropertySpec& spec, const PropertyValue& value) override;
  Result<void> on_initialize() override;

 private:
  void report(const Objective& o);
  std::vector<Objective> objectives_;
};

// Properties: format_x, format_y (pixels; 512, 1024, 2048 or custom within limits), line_hz (100, 200,
// 400), zoom, bidirectional, line_average, bit_depth (8, 12, 16).
struct ScanRequest {
  std::int32_t z_index = 0;
  double z_um = 0.0;
  std::vector<std::string> channels;  // detector channels to record, in order
  std::chrono::steady_clock::time_point deadline;
};

class ScanHead : public Device {
 public:
  ScanHead(std::string name, std::string backend);

  // Scans one frame at the current focus and returns one Frame per requested channel. Blocks for the
  // frame time (scaled by a simulator's time scale); fails with Errc::timeout at the deadline.
  // Called from the acquisition thread only.
  virtual Result<FrameSet> scan(const ScanRequest& request) = 0;

  [[nodiscard]] std::uint32_t format_x() const { return static_cast<std::uint32_t>(as_integer(value("format_x"))); }
  [[nodiscard]] std::uint32_t format_y() const { return static_cast<std::uint32_t>(as_integer(value("format_y"))); }
  [[nodiscard]] std::int64_t line_hz() const { return as_integer(value("line_hz")); }
  [[nodiscard]] double zoom() const { return as_real(value("zoom")); }
  [[nodiscard]] bool bidirectional() const { return as_bool(value("bidirectional")); }
  [[nodiscard]] std::int64_t line_average() const { return as_integer(value("line_average")); }
  [[nodiscard]] int bit_depth() const { return static_cast<int>(as_integer(value("bit_depth"))); }
  // Time to scan one frame: lines x averaging / (line frequency x (2 if bidirectional)).
  [[nodiscard]] std::chrono::microseconds frame_time() const;

  // Pixel size in the sample (x, y in um) for an objective, zoom and format. The default is a point
  // scanner's: the square scan field (optics.hpp) over the format. A camera-based scan head overrides it
  // (sensor pitch x binning / magnification). Any thread.
  [[nodiscard]] virtual std::pair<double, double> pixel_size_um(const Objective& objective, double zoom,
                                                                 std::uint32_t format_x, std::uint32_t format_y) const;

  [[nodiscard]] std::string safe_action() const override { return "scanning stopped"; }

 protected:
  // The safe state: ends a frame in progress now (scan() then fails with Errc::aborted). Any thread.
  virtual Result<void> stop_scanning() { return {}; }
  Result<void> on_safe_state() override { return stop_scanning(); }
};

// Properties: position_um (limits of the travel), speed_um_s, settle_ms; busy() while moving.
class FocusDrive : public Device {
 public:
  FocusDrive(std::string name, std::string backend, double min_um, double max_um);
  // Starts a move and returns at once; busy() until the position has settled.
  Result<void> start_move(double z_um);
  // Starts a move and waits for it (deadline: the move time at the set speed + settle + timeout_ms).
  Result<void> move_to(double z_um);
  [[nodiscard]] double position_um() const;
  [[nodiscard]] double min_um() const;
  [[nodiscard]] double max_um() const;
  [[nodiscard]] double speed_um_s() const { return as_real(value("speed_um_s")); }
  [[nodiscard]] double settle_ms() const { return as_real(value("settle_ms")); }
  [[nodiscard]] std::string safe_action() const override { return "stopped where it is"; }

 protected:
  virtual Result<void> begin_move(double z_um) = 0;
  // The safe state: stops a move where the drive is. The default commands a move to the measured
  // position; a back end with a stop command overrides it. Any thread.
  virtual Result<void> halt();
  Result<void> on_safe_state() override { return halt(); }
  [[nodiscard]] virtual double read_position() const = 0;
  Result<void> on_set(const PropertySpec& spec, const PropertyValue& value) override;
  PropertyValue on_get(const PropertySpec& spec, const PropertyValue& stored) const override;

 private:
  // Deadline of a move: travel at the set speed + settle time + timeout_ms.
  [[nodiscard]] Milliseconds move_allowance(double distance_um) const;
};

// The sample stage (x/y under the objective; a tile scan moves it between tiles). Properties: x_um,
// y_um (the travel limits of the profile; setting one moves that axis and waits), speed_um_s,
// settle_ms, read-only homed and busy. The safe state halts a move where the stage is.
class XyStage : public Device {
 public:
  XyStage(std::string name, std::string backend, double x_min_um, double x_max_um, double y_min_um, double y_max_um);
  // Starts a move of both axes and returns at once; busy() until the position has settled.
  Result<void> start_move(double x_um, double y_um);
  // Starts a move and waits for it (deadline: the longer axis's travel at the set speed + settle +
  // timeout_ms).
  Result<void> move_to(double x_um, double y_um);
  // Finds the reference switches (the back end's homing) and waits; afterwards homed() is true.
  Result<void> home();
  // Whether (x, y) is inside the travel: an error naming the axis and its limits when not. No motion.
  [[nodiscard]] Result<void> check_position(double x_um, double y_um) const;
  // The position the stage reports (a real stage's encoder or step count: not its error).
  [[nodiscard]] std::pair<double, double> position_um() const { return read_position(); }
  [[nodiscard]] double x_min_um() const { return limit("x_um", false); }
  [[nodiscard]] double x_max_um() const { return limit("x_um", true); }
  [[nodiscard]] double y_min_um() const { return limit("y_um", false); }
  [[nodiscard]] double y_max_um() const { return limit("y_um", true); }
  [[nodiscard]] double speed_um_s() const { return as_real(value("speed_um_s")); }
  [[nodiscard]] double settle_ms() const { return as_real(value("settle_ms")); }
  [[nodiscard]] bool homed() const { return as_bool(value("homed")); }
  // Travel + settle time of a move from the current position (the nominal timing, unscaled).
  [[nodiscard]] double move_seconds(double x_um, double y_um) const;
  [[nodiscard]] std::string safe_action() const override { return "stopped where it is"; }

  // The stage-to-image calibration (stage_calibration.hpp) from the profile's `calibration:` key of
  // the device (a file, or an inline {matrix: ...}); nullopt when the stage has none. A tile plan on a
  // stage that needs_calibration() and has none is refused (run lithoscan calibrate-stage); a
  // simulated stage (false) is taken as the identity. Any thread.
  [[nodiscard]] std::optional<StageCalibration> calibration() const;
  void set_calibration(std::optional<StageCalibration> calibration);
  [[nodiscard]] virtual bool needs_calibration() const { return true; }

 protected:
  virtual Result<void> begin_move(double x_um, double y_um) = 0;
  // Starts homing; busy() until done. The default moves to (0, 0) (a stage without reference switches).
  virtual Result<void> begin_home() { return begin_move(0.0, 0.0); }
  // The safe state: stops a move where the stage is. The default commands a move to the reported
  // position; a back end with a stop command overrides it. Any thread.
  virtual Result<void> halt();
  Result<void> on_safe_state() override { return halt(); }
  [[nodiscard]] virtual std::pair<double, double> read_position() const = 0;
  Result<void> on_set(const PropertySpec& spec, const PropertyValue& value) override;
  PropertyValue on_get(const PropertySpec& spec, const PropertyValue& stored) const override;

 private:
  [[nodiscard]] double limit(std::string_view axis, bool upper) const;
  [[nodiscard]] Milliseconds move_allowance(double seconds) const;
  mutable std::mutex calibration_mutex_;
  std::optional<StageCalibration> calibration_;
};

// A detector channel: transmission, reflection (the paper's "light image") or fluorescence (its
// "heavy image"). Properties: channel (read-only), gain, offset, enabled.
class Detector : public Device {
 public:
  Detector(std::string name, std::string backend, std::string channel);
  [[nodiscard]] const std::string& channel() const noexcept { return channel_; }
  [[nodiscard]] double gain() const { return as_real(value("gain")); }
  [[nodiscard]] std::int64_t offset() const { return as_integer(value("offset")); }
  [[nodiscard]] bool enabled() const { return as_bool(value("enabled")); }

 private:
  std::string channel_;
};

// The channel names Lithoscan knows, and the paper's aliases: light -> reflection, heavy -> fluorescence.
const std::vector<std::string>& known_channels();
std::string canonical_channel(std::string_view name);

}  // namespace lithoscan::hal
