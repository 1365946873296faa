// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/hal/roles.hpp"

#include "lithoscan/hal/optics.hpp"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

namespace lithoscan::hal {

const std::vector<LaserLine>& sp5_laser_lines() {
  static const std::vector<LaserLine> lines{
      {405, "405 Diode"}, {458, "Argon"}, {475, "Argon"}, {488, "Argon"},
      {514, "Argon"},     {543, "HeNe 543"}, {561, "DPSS 561"}, {633, "HeNe 633"},
  };
  return lines;
}

LaserSource::LaserSource(std::string name, std::string backend, std::vector<LaserLine> lines)
    : Device(std::move(name), Role::laser_source, std::move(backend)), lines_(std::move(lines)) {
  std::vector<PropertyValue> allowed;
  for (const auto& l : lines_) allowed.emplace_back(l.wavelength_nm);
  const std::int64_t initial = std::any_of(lines_.begin(), lines_.end(), [](const LaserLine& l) { return l.wavelength_nm == 488; })
                                   ? 488
                                   : (lines_.empty() ? 0 : lines_.front().wavelength_nm);
  add_property(choice_property("wavelength_nm", "nm", initial, allowed, "Excitation laser line"));
  add_property(real_property("power_pct", "%", 20.0, 0.0, 100.0, "Laser power at the sample, share of the maximum"));
  add_property(bool_property("enabled", true, "Emission on (shutter open)"));
  add_safe_setting("enabled", false);
}

const std::vector<Objective>& sp5_objectives() {
  // Field number 22 mm (the SP5's intermediate image); dry objectives, as the paper lists no immersion.
  static const std::vector<Objective> objectives{
      {"10x", 10.0, 0.30, 22.0, "air", 1.0, 11.0},
      {"20x", 20.0, 0.50, 22.0, "air", 1.0, 1.15},
      {"40x", 40.0, 0.85, 22.0, "air", 1.0, 0.21},
  };
  return objectives;
}

ObjectiveTurret::ObjectiveTurret(std::string name, std::string backend, std::vector<Objective> objectives)
    : Device(std::move(name), Role::objective_turret, std::move(backend)), objectives_(std::move(objectives)) {
  std::vector<PropertyValue> allowed;
  for (const auto& o : objectives_) allowed.emplace_back(o.name);
  std::string initial = objectives_.empty() ? std::string() : objectives_.front().name;
  for (const auto& o : objectives_) {
    if (o.name == "20x") initial = o.name;
  }
  add_property(choice_property("objective", "", initial, allowed, "Objective in the light path"));
  auto ro = [this](PropertySpec s) {
    s.read_only = true;
    add_property(std::move(s));
  };
  ro(real_property("magnification", "x", 1.0, {}, {}, "Nominal magnification of the objective in place"));
  ro(real_property("numerical_aperture", "", 0.1, {}, {}, "Numerical aperture of the objective in place"));
  ro(real_property("field_number_mm", "mm", 22.0, {}, {}, "Field number of the objective in place"));
  ro(text_property("immersion", "air", "Immersion medium of the objective in place"));
  ro(real_property("refractive_index", "", 1.0, {}, {}, "Refractive index of the immersion medium"));
  if (auto o = find(initial)) report(*o);
}

Result<Objective> ObjectiveTurret::find(std::string_view name) const {
  for (const auto& o : objectives_) {
    if (o.name == name) return o;
  }
  std::string names;
  for (const auto& o : objectives_) names += (names.empty() ? "" : ", ") + o.name;
  return fail(Errc::invalid_argument, "{}: no objective '{}' (allowed: {})", this->name(), name, names);
}

Objective ObjectiveTurret::current() const {
  auto o = find(as_text(value("objective")));
  return o ? *o : Objective{};
}

void ObjectiveTurret::report(const Objective& o) {
  update_value("magnification", o.magnification);
  update_value("numerical_aperture", o.numerical_aperture);
  update_value("field_number_mm", o.field_number_mm);
  update_value("immersion", o.immersion);
  update_value("refractive_index", o.refractive_index);
}

Result<void> ObjectiveTurret::on_set(const PropertySpec& spec, const PropertyValue& v) {
  if (spec.name != "objective") return {};
  auto o = find(as_text(v));
  if (!o) return fail(o.error());
  LITHOSCAN_TRY(select_objective(*o));
  report(*o);
  return {};
}

Result<void> ObjectiveTurret::on_initialize() {
  const Objective o = current();
  LITHOSCAN_TRY(select_objective(o));
  report(o);
  return {};
}

ScanHead::ScanHead(std::string name, std::string backend) : Device(std::move(name), Role::scan_head, std::move(backend)) {
  add_property(integer_property("format_x", "px", 512, 16, 4096,
                                "Pixels per line (512, 1024, 2048 or a custom format within the limits)"));
  add_property(integer_property("format_y", "px", 512, 16, 4096, "Lines per frame"));
  add_property(choice_property("line_hz", "Hz", std::int64_t{400},
                               {std::int64_t{100}, std::int64_t{200}, std::int64_t{400}}, "Line frequency"));
  add_property(real_property("zoom", "", 1.0, 1.0, 32.0, "Scan zoom (shrinks the scanned field)"));
  add_property(bool_property("bidirectional", false, "Scan lines in both directions (twice the line rate)"));
  add_property(integer_property("line_average", "", 1, 1, 16, "Lines averaged per recorded line"));
  add_property(choice_property("bit_depth", "bit", std::int64_t{8},
                               {std::int64_t{8}, std::int64_t{12}, std::int64_t{16}},
                               "Digitiser depth (12 and 16 bit are stored as uint16)"));
}

std::chrono::microseconds ScanHead::frame_time() const {
  const double lines = static_cast<double>(format_y()) * static_cast<double>(line_average());
  const double rate = static_cast<double>(line_hz()) * (bidirectional() ? 2.0 : 1.0);
  return std::chrono::microseconds(static_cast<std::int64_t>(std::llround(1e6 * lines / rate)));
}

std::pair<double, double> ScanHead::pixel_size_um(const Objective& objective, double zoom, std::uint32_t fx,
                                                  std::uint32_t fy) const {
  const double field = scan_field_um(objective, zoom);
  return {field / fx, field / fy};
}

FocusDrive::FocusDrive(std::string name, std::string backend, double min_um, double max_um)
    : Device(std::move(name), Role::focus_drive, std::move(backend)) {
  add_property(real_property("position_um", "um", std::clamp(0.0, min_um, max_um), min_um, max_um,
                             "Focus position (setting it moves the drive and waits)"));
  add_property(real_property("speed_um_s", "um/s", 1000.0, 1.0, 100000.0, "Travel speed"));
  add_property(real_property("settle_ms", "ms", 5.0, 0.0, 10000.0, "Settling time after a move"));
}

Result<void> FocusDrive::halt() { return begin_move(read_position()); }

double FocusDrive::position_um() const { return read_position(); }

double FocusDrive::min_um() const {
  auto s = spec("position_um");
  return s && s->lower ? *s->lower : 0.0;
}

double FocusDrive::max_um() const {
  auto s = spec("position_um");
  return s && s->upper ? *s->upper : 0.0;
}

Milliseconds FocusDrive::move_allowance(double distance_um) const {
  const double ms = 1000.0 * distance_um / speed_um_s() + settle_ms();
  return Milliseconds(static_cast<std::int64_t>(std::ceil(ms))) + default_timeout();
}

Result<void> FocusDrive::start_move(double z_um) {
  // The run that locked the device moves it: only the travel limits apply here.
  auto s = spec("position_um");
  if (!s) return fail(s.error());
  auto v = s->validate(z_um, name());
  if (!v) return fail(v.error());
  if (!initialized()) return fail(Errc::not_initialized, "{}: move to {} um before initialisation", name(), z_um);
  auto r = begin_move(as_real(*v));
  if (!r) {
    note_error();
    return fail(r.error().with_context(fmt::format("{}: move to {} um", name(), z_um)));
  }
  update_value("position_um", *v);
  return {};
}

Result<void> FocusDrive::move_to(double z_um) {
  const double distance = std::fabs(z_um - read_position());
  LITHOSCAN_TRY(start_move(z_um));
  return wait_until_ready(fmt::format("move to {} um", z_um), move_allowance(distance));
}

Result<void> FocusDrive::on_set(const PropertySpec& spec, const PropertyValue& v) {
  if (spec.name != "position_um") return {};
  const double z = as_real(v);
  const double distance = std::fabs(z - read_position());
  LITHOSCAN_TRY(begin_move(z));
  return wait_until_ready(fmt::format("move to {} um", z), move_allowance(distance));
}

PropertyValue FocusDrive::on_get(const PropertySpec& spec, const PropertyValue& stored) const {
  if (spec.name == "position_um" && initialized()) return read_position();
  return stored;
}

XyStage::XyStage(std::string name, std::string backend, double x_min_um, double x_max_um, double y_min_um, double y_max_um)
    : Device(std::move(name), Role::xy_stage, std::move(backend)) {
  add_property(real_property("x_um", "um", std::clamp(0.0, x_min_um, x_max_um), x_min_um, x_max_um,
                             "Stage x position (setting it moves the x axis and waits)"));
  add_property(real_property("y_um", "um", std::clamp(0.0, y_min_um, y_max_um), y_min_um, y_max_um,
                             "Stage y position (setting it moves the y axis and waits)"));
  add_property(real_property("speed_um_s", "um/s", 5000.0, 1.0, 1000000.0, "Travel speed of each axis"));
  add_property(real_property("settle_ms", "ms", 50.0, 0.0, 10000.0, "Settling time after a move"));
  auto homed = bool_property("homed", false, "The reference switches have been found since power-up");
  homed.read_only = true;
  add_property(std::move(homed));
  auto moving = bool_property("busy", false, "The stage is moving or settling");
  moving.read_only = true;
  add_property(std::move(moving));
}

double XyStage::limit(std::string_view axis, bool upper) const {
  auto s = spec(axis);
  if (!s) return 0.0;
  const auto& l = upper ? s->upper : s->lower;
  return l ? *l : 0.0;
}

Result<void> XyStage::check_position(double x_um, double y_um) const {
  for (const auto& [axis, v] : {std::pair<const char*, double>{"x_um", x_um}, {"y_um", y_um}}) {
    auto s = spec(axis);
    if (!s) return fail(s.error());
    if (auto ok = s->validate(v, name()); !ok) return fail(ok.error());
  }
  return {};
}

double XyStage::move_seconds(double x_um, double y_um) const {
  const auto [x, y] = read_position();
  return std::max(std::fabs(x_um - x), std::fabs(y_um - y)) / speed_um_s() + settle_ms() / 1000.0;
}

Milliseconds XyStage::move_allowance(double seconds) const {
  return Milliseconds(static_cast<std::int64_t>(std::ceil(1000.0 * seconds))) + default_timeout();
}

Result<void> XyStage::start_move(double x_um, double y_um) {
  LITHOSCAN_TRY(check_position(x_um, y_um));
  if (!initialized()) return fail(Errc::not_initialized, "{}: move to ({}, {}) um before initialisation", name(), x_um, y_um);
  auto r = begin_move(x_um, y_um);
  if (!r) {
    note_error();
    return fail(r.error().with_context(fmt::format("{}: move to ({}, {}) um", name(), x_um, y_um)));
  }
  update_value("x_um", x_um);
  update_value("y_um", y_um);
  return {};
}

Result<void> XyStage::move_to(double x_um, double y_um) {
  const double seconds = move_seconds(x_um, y_um);
  LITHOSCAN_TRY(start_move(x_um, y_um));
  return wait_until_ready(fmt::format("move to ({}, {}) um", x_um, y_um), move_allowance(seconds));
}

Result<void> XyStage::home() {
  if (!initialized()) return fail(Errc::not_initialized, "{}: homing before initialisation", name());
  const double x_span = x_max_um() - x_min_um(), y_span = y_max_um() - y_min_um();
  auto r = begin_home();
  if (!r) {
    note_error();
    return fail(r.error().with_context(fmt::format("{}: homing", name())));
  }
  LITHOSCAN_TRY(wait_until_ready("homing", move_allowance(std::max(x_span, y_span) / speed_um_s() + settle_ms() / 1000.0)));
  update_value("homed", true);
  return {};
}

std::optional<StageCalibration> XyStage::calibration() const {
  std::lock_guard lock(calibration_mutex_);
  return calibration_;
}

void XyStage::set_calibration(std::optional<StageCalibration> calibration) {
  std::lock_guard lock(calibration_mutex_);
  calibration_ = std::move(calibration);
}

Result<void> XyStage::halt() {
  const auto [x, y] = read_position();
  return begin_move(x, y);
}

Result<void> XyStage::on_set(const PropertySpec& spec, const PropertyValue& v) {
  if (spec.name != "x_um" && spec.name != "y_um") return {};
  auto [x, y] = read_position();
  (spec.name == "x_um" ? x : y) = as_real(v);
  const double seconds = move_seconds(x, y);
  LITHOSCAN_TRY(begin_move(x, y));
  return wait_until_ready(fmt::format("move to ({}, {}) um", x, y), move_allowance(seconds));
}

PropertyValue XyStage::on_get(const PropertySpec& spec, const PropertyValue& stored) const {
  if (!initialized()) return stored;
  if (spec.name == "x_um") return read_position().first;
  if (spec.name == "y_um") return read_position().second;
  if (spec.name == "busy") return busy();
  return stored;
}

Detector::Detector(std::string name, std::string backend, std::string channel)
    : Device(std::move(name), Role::detector, std::move(backend)), channel_(std::move(channel)) {
  auto ch = text_property("channel", channel_, "Detector channel (fluorescence, reflection, transmission)");
  ch.read_only = true;
  add_property(std::move(ch));
  add_property(real_property("gain", "", 1.0, 0.1, 10.0, "Detector gain (multiplies the signal)"));
  add_property(integer_property("offset", "DN", 0, -1000, 1000, "Detector offset added to every pixel"));
  add_property(bool_property("enabled", true, "Channel available for recording"));
}

const std::vector<std::string>& known_channels() {
  static const std::vector<std::string> channels{"fluorescence", "reflection", "transmission"};
  return channels;
}

std::string canonical_channel(std::string_view name) {
  if (name == "light") return "reflection";
  if (name == "heavy") return "fluorescence";
  return std::string(name);
}

}  // namespace lithoscan::hal
