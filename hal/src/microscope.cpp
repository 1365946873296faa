// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/hal/microscope.hpp"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

namespace lithoscan::hal {
namespace {

// Validates `value` against `device`'s property without touching the device (works during a run too).
Result<PropertyValue> validate_on(const Device& device, std::string_view property, const PropertyValue& value,
                                  std::string_view settings_key) {
  auto spec = device.spec(property);
  if (!spec) return fail(spec.error().with_context(settings_key));
  auto v = spec->validate(value, device.name());
  if (!v) return fail(v.error().with_context(settings_key));
  return v;
}

}  // namespace

Result<ConfocalMicroscope> ConfocalMicroscope::assemble(const DeviceSet& devices) {
  ConfocalMicroscope m;
  auto one = [&](Role role) -> Result<Device*> {
    auto list = devices.with_role(role);
    if (list.empty()) {
      return fail(Errc::not_found, "the instrument profile has no {} (a confocal microscope needs laser_source, "
                                   "objective_turret, scan_head, focus_drive and detector devices)",
                  role_name(role));
    }
    if (list.size() > 1) {
      return fail(Errc::invalid_argument, "the instrument profile has {} devices of role {}; a confocal uses one",
                  list.size(), role_name(role));
    }
    return list.front();
  };
  auto laser = one(Role::laser_source);
  if (!laser) return fail(laser.error());
  auto turret = one(Role::objective_turret);
  if (!turret) return fail(turret.error());
  auto scan = one(Role::scan_head);
  if (!scan) return fail(scan.error());
  auto focus = one(Role::focus_drive);
  if (!focus) return fail(focus.error());
  m.laser_ = dynamic_cast<LaserSource*>(*laser);
  m.turret_ = dynamic_cast<ObjectiveTurret*>(*turret);
  m.scan_head_ = dynamic_cast<ScanHead*>(*scan);
  m.focus_ = dynamic_cast<FocusDrive*>(*focus);
  if (!m.laser_ || !m.turret_ || !m.scan_head_ || !m.focus_) {
    return fail(Errc::internal, "a device does not implement the interface of its role");
  }
  for (auto* d : devices.with_role(Role::detector)) {
    auto* det = dynamic_cast<Detector*>(d);
    if (!det) return fail(Errc::internal, "{}: not a detector", d->name());
    m.detectors_.push_back(det);
  }
  if (m.detectors_.empty()) return fail(Errc::not_found, "the instrument profile has no detector");
  const auto stages = devices.with_role(Role::xy_stage);
  if (stages.size() > 1) {
    return fail(Errc::invalid_argument, "the instrument profile has {} devices of role xy_stage; a confocal uses one", stages.size());
  }
  if (!stages.empty()) {
    m.stage_ = dynamic_cast<XyStage*>(stages.front());
    if (!m.stage_) return fail(Errc::internal, "{}: not an xy stage", stages.front()->name());
  }
  return m;
}

Detector* ConfocalMicroscope::detector(std::string_view channel) const {
  const std::string c = canonical_channel(channel);
  for (auto* d : detectors_) {
    if (d->channel() == c) return d;
  }
  return nullptr;
}

std::vector<Device*> ConfocalMicroscope::all_devices() const {
  std::vector<Device*> out{laser_, turret_, scan_head_, focus_};
  out.insert(out.end(), detectors_.begin(), detectors_.end());
  if (stage_ != nullptr) out.push_back(stage_);
  return out;
}

Result<ValidatedSettings> ConfocalMicroscope::validate(const MicroscopeSettings& s, double z_first_um, double z_last_um,
                                                       double z_step_um) const {
  ValidatedSettings out;
  out.settings = s;
  auto& c = out.settings;

  auto objective = validate_on(*turret_, "objective", s.objective, "objective");
  if (!objective) return fail(objective.error());
  c.objective = as_text(*objective);
  auto obj = turret_->find(c.objective);
  if (!obj) return fail(obj.error());
  out.objective = *obj;

  auto laser = validate_on(*laser_, "wavelength_nm", s.laser_nm, "laser_nm");
  if (!laser) return fail(laser.error());
  c.laser_nm = as_integer(*laser);
  if (s.laser_power_pct) LITHOSCAN_TRY(validate_on(*laser_, "power_pct", *s.laser_power_pct, "laser_power_pct"));

  LITHOSCAN_TRY(validate_on(*scan_head_, "format_x", static_cast<std::int64_t>(s.format_x), "format"));
  LITHOSCAN_TRY(validate_on(*scan_head_, "format_y", static_cast<std::int64_t>(s.format_y), "format"));
  LITHOSCAN_TRY(validate_on(*scan_head_, "line_hz", s.scan_hz, "scan_hz"));
  LITHOSCAN_TRY(validate_on(*scan_head_, "zoom", s.zoom, "zoom"));
  LITHOSCAN_TRY(validate_on(*scan_head_, "line_average", s.line_average, "line_average"));
  out.bit_depth = s.bit_depth ? static_cast<int>(*s.bit_depth) : scan_head_->bit_depth();
  LITHOSCAN_TRY(validate_on(*scan_head_, "bit_depth", static_cast<std::int64_t>(out.bit_depth), "bit_depth"));
  out.pixel_type = out.bit_depth > 8 ? PixelType::u16 : PixelType::u8;

  if (s.channels.empty()) return fail(Errc::invalid_argument, "channels: at least one channel is needed");
  c.channels.clear();
  for (const auto& name : s.channels) {
    const std::string ch = canonical_channel(name);
    auto* det = detector(ch);
    if (!det) {
      std::string names;
      for (auto* d : detectors_) names += (names.empty() ? "" : ", ") + d->channel();
      return fail(Errc::invalid_argument, "channels: no detector for channel '{}' (allowed: {})", name, names);
    }
    if (std::find(c.channels.begin(), c.channels.end(), ch) != c.channels.end()) {
      return fail(Errc::invalid_argument, "channels: '{}' is listed twice", ch);
    }
    if (!det->enabled()) return fail(Errc::invalid_argument, "channels: detector {} ({}) is disabled", det->name(), ch);
    c.channels.push_back(ch);
  }
  c.detectors.clear();
  for (const auto& [name, ds] : s.detectors) {
    const std::string ch = canonical_channel(name);
    auto* det = detector(ch);
    if (!det) return fail(Errc::invalid_argument, "detectors: no detector for channel '{}'", name);
    if (ds.gain) LITHOSCAN_TRY(validate_on(*det, "gain", *ds.gain, fmt::format("detectors.{}.gain", ch)));
    if (ds.offset) LITHOSCAN_TRY(validate_on(*det, "offset", *ds.offset, fmt::format("detectors.{}.offset", ch)));
    c.detectors[ch] = ds;
  }

  LITHOSCAN_TRY(validate_on(*focus_, "position_um", z_first_um, "zstack.start_um"));
  LITHOSCAN_TRY(validate_on(*focus_, "position_um", z_last_um, fmt::format("zstack: last slice at {:g} um", z_last_um)));

  const auto [pixel_x_um, pixel_y_um] = scan_head_->pixel_size_um(out.objective, c.zoom, c.format_x, c.format_y);
  out.pixel_size_um = pixel_x_um;
  out.pixel_size_y_um = pixel_y_um;
  out.scan_field_um = pixel_x_um * c.format_x;
  out.lateral_fwhm_um = lateral_fwhm_um(static_cast<double>(c.laser_nm), out.objective.numerical_aperture);
  out.axial_fwhm_um = axial_fwhm_um(static_cast<double>(c.laser_nm), out.objective.numerical_aperture,
                                    out.objective.refractive_index);
  out.nyquist_z_step_um = out.axial_fwhm_um / 2.0;
  const double lines = static_cast<double>(c.format_y) * static_cast<double>(c.line_average);
  const double rate = static_cast<double>(c.scan_hz) * (c.bidirectional ? 2.0 : 1.0);
  out.frame_time = std::chrono::microseconds(static_cast<std::int64_t>(std::llround(1e6 * lines / rate)));

  if (z_step_um > out.nyquist_z_step_um * 1.0001) {
    out.warnings.push_back(fmt::format(
        "z-step {:g} um undersamples the axial resolution of {} / NA {:g} at {} nm (axial FWHM {:.2f} um; "
        "Nyquist step <= {:.2f} um)",
        z_step_um, out.objective.name, out.objective.numerical_aperture, c.laser_nm, out.axial_fwhm_um,
        out.nyquist_z_step_um));
  }
  if (c.format_x != c.format_y) {
    out.warnings.push_back(fmt::format("format {}x{} is not square: pixels are {:.3f} x {:.3f} um", c.format_x,
                                       c.format_y, out.pixel_size_um, out.pixel_size_y_um));
  }
  return out;
}

Result<ValidatedSettings> ConfocalMicroscope::apply(const MicroscopeSettings& s, double z_first_um, double z_last_um,
                                                    double z_step_um) {
  auto v = validate(s, z_first_um, z_last_um, z_step_um);
  if (!v) return v;
  const auto& c = v->settings;
  LITHOSCAN_TRY(turret_->set("objective", c.objective));
  LITHOSCAN_TRY(laser_->set("wavelength_nm", c.laser_nm));
  if (c.laser_power_pct) LITHOSCAN_TRY(laser_->set("power_pct", *c.laser_power_pct));
  LITHOSCAN_TRY(laser_->set("enabled", true));
  LITHOSCAN_TRY(scan_head_->set("format_x", static_cast<std::int64_t>(c.format_x)));
  LITHOSCAN_TRY(scan_head_->set("format_y", static_cast<std::int64_t>(c.format_y)));
  LITHOSCAN_TRY(scan_head_->set("line_hz", c.scan_hz));
  LITHOSCAN_TRY(scan_head_->set("zoom", c.zoom));
  LITHOSCAN_TRY(scan_head_->set("bidirectional", c.bidirectional));
  LITHOSCAN_TRY(scan_head_->set("line_average", c.line_average));
  LITHOSCAN_TRY(scan_head_->set("bit_depth", static_cast<std::int64_t>(v->bit_depth)));
  for (const auto& [ch, ds] : c.detectors) {
    auto* det = detector(ch);
    if (ds.gain) LITHOSCAN_TRY(det->set("gain", *ds.gain));
    if (ds.offset) LITHOSCAN_TRY(det->set("offset", *ds.offset));
  }
  return v;
}

Result<FrameSet> ConfocalMicroscope::acquire_slice(std::int32_t z_index, double z_um,
                                                    const std::vector<std::string>& channels) {
  LITHOSCAN_TRY(focus_->move_to(z_um));
  ScanRequest request;
  request.z_index = z_index;
  request.z_um = z_um;
  request.channels = channels;
  request.deadline = std::chrono::steady_clock::now() + 2 * scan_head_->frame_time() + scan_head_->default_timeout();
  return scan_head_->scan(request);
}

void ConfocalMicroscope::lock_for_run(bool locked) {
  for (auto* d : all_devices()) d->lock_for_run(locked);
}

}  // namespace lithoscan::hal
