// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/drivers/apt/apt_stage.hpp"

#include <cmath>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::drivers::apt {
namespace {

using StageClock = std::chrono::steady_clock;

// One axis's part of poll_busy: busy, or the fault it reports.
Result<bool> apt_axis_busy(AptAxis& axis, bool moving, bool homing) {
  auto s = axis.status();
  if (!s) return fail(s.error());
  if (s->bits & status::position_error) {
    return fail(Errc::hardware_fault, "{}: the controller reports a position error at {:.3f} um (the stage stalled or is blocked)",
                axis.where(), s->position_um);
  }
  const bool in_motion = (s->bits & status::in_motion) != 0;
  if (moving && !in_motion && (s->bits & (status::forward_limit | status::reverse_limit))) {
    return fail(Errc::hardware_fault, "{}: the stage stopped at its {} limit switch at {:.3f} um (outside the travel the profile "
                "gives, or the axis is reversed)", axis.where(), (s->bits & status::forward_limit) ? "forward" : "reverse", s->position_um);
  }
  if (homing) return in_motion || !s->homed_message;
  return in_motion || (moving && !s->completed);
}

}  // namespace

AptStage::AptStage(std::string name, AptStageOptions options)
    : hal::XyStage(std::move(name), "apt", options.x_min_um, options.x_max_um, options.y_min_um, options.y_max_um),
      options_(std::move(options)),
      x_(std::make_unique<AptAxis>(options_.x)),
      y_(std::make_unique<AptAxis>(options_.y)) {
  add_property(hal::real_property("speed_um_s", "um/s", std::min(1000.0, options_.max_speed_um_s), 1.0, options_.max_speed_um_s,
                                  "Travel speed of each axis (MOT_SET_VELPARAMS)"));
  for (const char* key : {"x_controller", "y_controller"}) {
    auto p = hal::text_property(key, "", "Controller model, serial number and firmware (HW_GET_INFO)");
    p.read_only = true;
    add_property(std::move(p));
  }
}

AptStage::~AptStage() = default;

std::vector<hal::DeviceCounter> AptStage::counters() const {
  auto out = XyStage::counters();
  for (const auto* axis : {x_.get(), y_.get()}) {
    const auto c = axis->counters();
    const std::string a = axis->options().axis;
    out.push_back({a + "_apt_requests", c.requests, "APT requests answered"});
    out.push_back({a + "_apt_retries", c.retries, "Requests sent again after no reply or a garbled one"});
    out.push_back({a + "_apt_timeouts", c.timeouts, "Waits for a reply that reached the reply timeout"});
    out.push_back({a + "_apt_garbage_bytes", c.garbage_bytes, "Bytes that were no APT message"});
    out.push_back({a + "_apt_controller_errors", c.controller_errors, "Errors the controller reported (HW_RICHRESPONSE)"});
  }
  return out;
}

Result<void> AptStage::on_initialize() {
  for (auto* axis : {x_.get(), y_.get()}) {
    auto info = axis->connect();
    if (!info) return fail(info.error().with_context(name()));
    update_value(axis->options().axis + "_controller", fmt::format("{} serial {} firmware {}", info->model, info->serial, info->firmware));
    LITHOSCAN_TRY(axis->set_velocity(speed_um_s(), options_.acceleration_um_s2));
  }
  if (options_.home_on_init) return home();
  return {};
}

Result<void> AptStage::on_shutdown() {
  x_->disconnect();
  y_->disconnect();
  return {};
}

Result<void> AptStage::on_set(const hal::PropertySpec& spec, const hal::PropertyValue& v) {
  if (spec.name == "speed_um_s") {
    if (!initialized()) return {};  // sent on initialisation
    for (auto* axis : {x_.get(), y_.get()}) LITHOSCAN_TRY(axis->set_velocity(hal::as_real(v), options_.acceleration_um_s2));
    return {};
  }
  return XyStage::on_set(spec, v);
}

Result<void> AptStage::begin_move(double x_um, double y_um) {
  {
    std::lock_guard lock(state_mutex_);
    moving_ = true;
    homing_ = settling_ = false;
  }
  LITHOSCAN_TRY(x_->move_absolute(x_um));
  return y_->move_absolute(y_um);
}

Result<void> AptStage::begin_home() {
  {
    std::lock_guard lock(state_mutex_);
    homing_ = true;
    moving_ = settling_ = false;
  }
  LITHOSCAN_TRY(x_->home());
  return y_->home();
}

Result<void> AptStage::halt() {
  if (!initialized()) return {};  // never connected: nothing moves (and no port to open at shutdown)
  {
    std::lock_guard lock(state_mutex_);
    moving_ = homing_ = settling_ = false;
  }
  auto rx = x_->stop();
  auto ry = y_->stop();
  return rx ? ry : rx;
}

Result<bool> AptStage::poll_busy() const {
  bool moving = false, homing = false;
  {
    std::lock_guard lock(state_mutex_);
    moving = moving_;
    homing = homing_;
  }
  bool any = false;
  for (auto* axis : {x_.get(), y_.get()}) {
    auto b = apt_axis_busy(*axis, moving, homing);
    if (!b) {
      std::lock_guard lock(state_mutex_);
      moving_ = homing_ = settling_ = false;
      return fail(b.error());
    }
    any = any || *b;
  }
  std::lock_guard lock(state_mutex_);
  if (any) return true;
  if (moving_ || homing_) {
    moving_ = homing_ = false;
    settling_ = true;
    settled_at_ = StageClock::now() + std::chrono::microseconds(static_cast<std::int64_t>(settle_ms() * 1000.0));
  }
  if (settling_ && StageClock::now() < settled_at_) return true;
  settling_ = false;
  return false;
}

bool AptStage::busy() const {
  auto b = poll_busy();
  return !b || *b;
}

std::pair<double, double> AptStage::read_position() const {
  std::pair<double, double> out;
  double* slots[2] = {&out.first, &out.second};
  int i = 0;
  for (auto* axis : {x_.get(), y_.get()}) {
    auto p = axis->position_um();
    if (!p) log::get("drivers.apt")->warn("{}: {}", name(), p.error().message);
    *slots[i++] = p ? *p : axis->last_position_um();
  }
  return out;
}

}  // namespace lithoscan::drivers::apt

namespace lithoscan::backends {
namespace {

using drivers::apt::AptAxisOptions;
using drivers::apt::AptStageOptions;

Result<void> apt_stage_axis(const ConfigNode& n, const char* key, AptAxisOptions& a) {
  auto c = n.child(key);
  if (!c) return fail(n.error(Errc::parse_error, fmt::format("an APT xy stage needs `{}: {{port: /dev/ttyUSBn}}`", key)));
  if (!c->is_map()) return fail(c->error(Errc::parse_error, "expected {port: /dev/ttyUSBn, serial: 27000001}"));
  LITHOSCAN_TRY(c->check_keys({"port", "serial", "baud"}));
  auto port = c->get<std::string>("port");
  if (!port) return fail(port.error());
  if (port->empty()) return fail(c->child("port")->error(Errc::invalid_argument, "the serial port is empty"));
  a.port = *port;
  auto serial = c->get_or<std::int64_t>("serial", 0);
  if (!serial) return fail(serial.error());
  if (*serial < 0 || *serial > 0xFFFFFFFFLL) return fail(c->child("serial")->error(Errc::invalid_argument, "not a serial number"));
  a.serial = static_cast<std::uint32_t>(*serial);
  auto baud = c->get_or<int>("baud", 115200);
  if (!baud) return fail(baud.error());
  a.baud = *baud;
  a.axis = key;
  return {};
}

Result<void> apt_stage_travel(const ConfigNode& n, const char* key, double& lo, double& hi) {
  auto t = n.optional_child(key);
  if (!t) return {};
  auto v = t->as_list<double>();
  if (!v) return fail(v.error());
  if (v->size() != 2 || (*v)[0] >= (*v)[1]) return fail(t->error(Errc::invalid_argument, "expected [min, max] with min < max"));
  lo = (*v)[0];
  hi = (*v)[1];
  return {};
}

Result<std::unique_ptr<hal::Device>> make_apt_stage(const hal::DeviceConfig& config, hal::BackendContext&) {
  const auto& n = config.node;
  AptStageOptions o;
  LITHOSCAN_TRY(apt_stage_axis(n, "x", o.x));
  LITHOSCAN_TRY(apt_stage_axis(n, "y", o.y));
  if (o.x.port == o.y.port) {
    return fail(n.child("y")->error(Errc::invalid_argument,
                                    fmt::format("x and y name the same port {} (each axis is a controller of its own; a two-channel "
                                                "controller on one port is not supported)", o.x.port)));
  }
  double counts_per_um = 34.55496, travel_um = 25000.0;
  if (auto m = n.optional_child("stage_model")) {
    auto name = m->as<std::string>();
    if (!name) return fail(name.error());
    const auto* preset = drivers::apt::find_apt_stage_preset(*name);
    if (preset == nullptr) {
      return fail(m->error(Errc::invalid_argument, fmt::format("unknown stage model '{}' (known: {}; or give counts_per_um and travel_x_um / "
                                                               "travel_y_um)", *name, drivers::apt::apt_stage_preset_names())));
    }
    counts_per_um = preset->counts_per_mm / 1000.0;
    travel_um = preset->travel_mm * 1000.0;
  }
  o.x_max_um = o.y_max_um = travel_um;
  double timeout_ms = 300.0, retries = 2.0;
  LITHOSCAN_TRY(read_ranged(n, {{"counts_per_um", &counts_per_um, 1e-3, 1e7},
                                {"acceleration_um_s2", &o.acceleration_um_s2, 1.0, 1e7},
                                {"max_speed_um_s", &o.max_speed_um_s, 1.0, 1e6},
                                {"reply_timeout_ms", &timeout_ms, 1.0, 60000.0},
                                {"retries", &retries, 0.0, 100.0}}));
  double velocity = drivers::apt::apt_velocity_per_um_s(counts_per_um), accel = drivers::apt::apt_accel_per_um_s2(counts_per_um);
  LITHOSCAN_TRY(read_ranged(n, {{"velocity_per_um_s", &velocity, 1e-9, 1e12}, {"accel_per_um_s2", &accel, 1e-12, 1e12}}));
  LITHOSCAN_TRY(apt_stage_travel(n, "travel_x_um", o.x_min_um, o.x_max_um));
  LITHOSCAN_TRY(apt_stage_travel(n, "travel_y_um", o.y_min_um, o.y_max_um));
  auto home = n.get_or<bool>("home_on_init", false);
  if (!home) return fail(home.error());
  o.home_on_init = *home;
  for (auto* a : {&o.x, &o.y}) {
    a->counts_per_um = counts_per_um;
    a->velocity_per_um_s = velocity;
    a->accel_per_um_s2 = accel;
    a->reply_timeout = std::chrono::milliseconds(static_cast<std::int64_t>(timeout_ms));
    a->retries = static_cast<int>(retries);
  }
  return std::unique_ptr<hal::Device>(std::make_unique<drivers::apt::AptStage>(config.name, std::move(o)));
}

}  // namespace

void register_apt_stage(hal::Registry& registry) {
  registry.add({"apt", hal::Role::xy_stage,
                "XY stage of two Thorlabs APT motor controllers (KDC101/TDC001 ...), one per axis, each on its serial port",
                {"x", "y", "stage_model", "counts_per_um", "velocity_per_um_s", "accel_per_um_s2", "acceleration_um_s2", "max_speed_um_s",
                 "travel_x_um", "travel_y_um", "home_on_init", "reply_timeout_ms", "retries"}},
               make_apt_stage);
}

}  // namespace lithoscan::backends
