// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/drivers/usb/apt_focus.hpp"

#include <cmath>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::drivers::apt {
namespace {

using Clock = std::chrono::steady_clock;
auto apt_logger() { return log::get("drivers.usb"); }

}  // namespace

AptFocus::AptFocus(std::string name, AptOptions options)
    : hal::FocusDrive(std::move(name), "apt", options.min_um, options.max_um), options_(std::move(options)) {
  add_property(hal::real_property("speed_um_s", "um/s", 1000.0, 1.0, 2600.0, "Travel speed (the Z8 actuators reach 2.6 mm/s)"));
  auto model = hal::text_property("model", "", "Controller model and serial number (HW_GET_INFO)");
  model.read_only = true;
  add_property(std::move(model));
  auto fw = hal::text_property("firmware", "", "Controller firmware version");
  fw.read_only = true;
  add_property(std::move(fw));
}

AptFocus::~AptFocus() = default;

AptCounters AptFocus::apt_counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

std::vector<hal::DeviceCounter> AptFocus::counters() const {
  auto out = FocusDrive::counters();
  const auto c = apt_counters();
  out.push_back({"apt_requests", c.requests, "APT requests answered"});
  out.push_back({"apt_retries", c.retries, "Requests sent again after no reply or a garbled one"});
  out.push_back({"apt_timeouts", c.timeouts, "Waits for a reply that reached the reply timeout"});
  out.push_back({"apt_garbage_bytes", c.garbage_bytes, "Bytes from the controller that were no APT message"});
  out.push_back({"apt_controller_errors", c.controller_errors, "Errors the controller reported (HW_RICHRESPONSE)"});
  out.push_back({"apt_reconnects", c.reconnects, "Times the line was opened again"});
  return out;
}

Result<void> AptFocus::open_locked() const {
  if (transport_) return {};
  Result<std::unique_ptr<ByteTransport>> t = options_.transport == "usb" ? open_ftdi_usb(options_.usb)
                                                                         : open_serial(options_.port, options_.baud, true);
  if (!t) return fail(t.error());
  transport_ = std::move(*t);
  reader_.clear();
  ++counters_.reconnects;
  return {};
}

Result<void> AptFocus::send_locked(const Message& m, Deadline deadline) const {
  LITHOSCAN_TRY(open_locked());
  const auto bytes = encode(m);
  auto r = transport_->write(bytes, deadline);
  if (!r && r.error().code == Errc::disconnected) transport_.reset();
  return r;
}

void AptFocus::handle_locked(const Message& m) const {
  switch (m.id) {
    case mot_move_completed:
    case mot_move_stopped:
      completed_ = true;
      if (auto s = parse_status(m)) last_position_ = s->position / options_.counts_per_um;
      break;
    case mot_move_homed: homed_ = true; break;
    case hw_rich_response:
    case hw_response:
      ++counters_.controller_errors;
      controller_error_ = Error{Errc::hardware_fault, fmt::format("the controller reports {}", rich_response_text(m))};
      break;
    default: break;  // status updates nobody asked for, HW_GET_INFO repeats ...
  }
}

Result<std::optional<Message>> AptFocus::pump_locked(std::optional<std::uint16_t> wanted, Deadline deadline) const {
  LITHOSCAN_TRY(open_locked());
  auto got = read_messages(*transport_, reader_, wanted, deadline, [this](const Message& m) { handle_locked(m); });
  if (!got && got.error().code == Errc::disconnected) transport_.reset();
  return got;
}

Result<Message> AptFocus::request_locked(const Message& m, std::uint16_t reply, std::string_view what) const {
  const int attempts = std::max(1, options_.retries + 1);
  Error last{Errc::timeout, "no attempt"};
  std::uint64_t garbage_total = 0;
  for (int attempt = 0; attempt < attempts; ++attempt) {
    if (attempt > 0) ++counters_.retries;
    const auto garbage_before = reader_.skipped();
    const auto deadline = Clock::now() + options_.reply_timeout;
    auto sent = send_locked(m, deadline);
    if (!sent) {
      if (sent.error().code == Errc::disconnected || sent.error().code == Errc::not_found) {
        return fail(sent.error().code, "{}: {}", what, sent.error().message);
      }
      last = sent.error();
      continue;
    }
    auto got = pump_locked(reply, deadline);
    if (!got) return fail(got.error().code, "{}: {}", what, got.error().message);
    const auto garbage = reader_.skipped() - garbage_before;
    counters_.garbage_bytes += garbage;
    if (*got) {
      ++counters_.requests;
      return std::move(**got);
    }
    ++counters_.timeouts;
    if (controller_error_) {
      auto e = *controller_error_;
      controller_error_.reset();
      return fail(e.code, "{}: {}", what, e.message);
    }
    garbage_total += garbage;
    if (garbage > 0) {
      transport_->discard_input();
      reader_.clear();
    }
    // Garbage on any attempt is what the caller needs to hear about, even if the last one stayed silent.
    last = garbage_total > 0
               ? Error{Errc::corrupted_data, fmt::format("the controller answered {} bytes that are no APT message", garbage_total)}
               : Error{Errc::timeout, fmt::format("no reply ({}) within {} ms", message_name(reply), options_.reply_timeout.count())};
  }
  return fail(last.code, "{}: {}{} ({})", what, last.message, attempts > 1 ? fmt::format(", {} attempts", attempts) : "",
              transport_ ? transport_->describe() : options_.port);
}

Result<void> AptFocus::set_velocity_locked(double speed_um_s) const {
  const auto max_velocity = static_cast<std::int32_t>(std::llround(speed_um_s * options_.velocity_per_um_s));
  const auto acceleration = static_cast<std::int32_t>(std::llround(options_.acceleration_um_s2 * options_.accel_per_um_s2));
  return send_locked(set_velocity(0, acceleration, max_velocity), Clock::now() + options_.reply_timeout);
}

Result<void> AptFocus::on_initialize() {
  {
    std::lock_guard lock(mutex_);
    LITHOSCAN_TRY(open_locked());
    LITHOSCAN_TRY(send_locked(short_message(hw_no_flash_programming), Clock::now() + options_.reply_timeout));
    auto info = request_locked(short_message(hw_req_info), hw_get_info, fmt::format("{}: identify", name()));
    if (!info) return fail(info.error());
    auto hw = parse_hardware_info(*info);
    if (!hw) return fail(hw.error().with_context(fmt::format("{}: identify", name())));
    update_value("model", fmt::format("{} serial {}", hw->model, hw->serial));
    update_value("firmware", hw->firmware);
    LITHOSCAN_TRY(send_locked(short_message(mod_set_chan_enable_state, kChannel, 0x01), Clock::now() + options_.reply_timeout));
    LITHOSCAN_TRY(set_velocity_locked(speed_um_s()));
    last_ack_ = Clock::now();
    apt_logger()->info("{}: {} firmware {} on {}", name(), hw->model, hw->firmware, transport_->describe());
    auto pos = request_locked(short_message(mot_req_pos_counter, kChannel), mot_get_pos_counter, fmt::format("{}: read position", name()));
    if (!pos) return fail(pos.error());
    auto counts = parse_position(*pos);
    if (!counts) return fail(counts.error());
    last_position_ = *counts / options_.counts_per_um;
  }
  if (options_.home_on_init) return home();
  return {};
}

Result<void> AptFocus::on_shutdown() {
  std::lock_guard lock(mutex_);
  transport_.reset();
  return {};
}

Result<void> AptFocus::home() {
  {
    std::lock_guard lock(mutex_);
    homed_ = false;
    LITHOSCAN_TRY(send_locked(short_message(mot_move_home, kChannel), Clock::now() + options_.reply_timeout));
  }
  const auto limit = std::chrono::milliseconds(static_cast<std::int64_t>(1000.0 * (options_.max_um - options_.min_um) / speed_um_s())) +
                     default_timeout();
  const auto deadline = Clock::now() + limit;
  while (Clock::now() < deadline) {
    std::lock_guard lock(mutex_);
    auto got = pump_locked(mot_move_homed, std::min(deadline, Clock::now() + std::chrono::milliseconds(100)));
    if (!got) return fail(got.error().with_context(fmt::format("{}: home", name())));
    if (*got || homed_) {
      last_position_ = 0.0;
      return {};
    }
    if (controller_error_) return fail(controller_error_->with_context(fmt::format("{}: home", name())));
  }
  return fail(Errc::timeout, "{}: home did not finish within {} ms", name(), limit.count());
}

Result<void> AptFocus::on_set(const hal::PropertySpec& spec, const hal::PropertyValue& v) {
  if (spec.name == "speed_um_s") {
    std::lock_guard lock(mutex_);
    return set_velocity_locked(hal::as_real(v));
  }
  return FocusDrive::on_set(spec, v);
}

Result<void> AptFocus::begin_move(double z_um) {
  std::lock_guard lock(mutex_);
  const auto counts = static_cast<std::int32_t>(std::llround(z_um * options_.counts_per_um));
  controller_error_.reset();
  completed_ = false;
  settling_ = false;
  LITHOSCAN_TRY(send_locked(move_absolute(counts), Clock::now() + options_.reply_timeout));
  moving_ = true;
  return {};
}

Result<bool> AptFocus::poll_busy() const {
  std::lock_guard lock(mutex_);
  if (Clock::now() - last_ack_ > std::chrono::milliseconds(900)) {  // "server alive" for USB controllers
    LITHOSCAN_TRY(send_locked(short_message(mot_ack_dc_status_update), Clock::now() + options_.reply_timeout));
    last_ack_ = Clock::now();
  }
  auto reply = request_locked(short_message(mot_req_dc_status_update, kChannel), mot_get_dc_status_update, "read the status");
  if (!reply) return fail(reply.error());
  if (controller_error_) {
    auto e = *controller_error_;
    controller_error_.reset();
    moving_ = false;
    return fail(e);
  }
  auto s = parse_status(*reply);
  if (!s) return fail(s.error());
  last_position_ = s->position / options_.counts_per_um;
  if (s->bits & status::position_error) {
    moving_ = false;
    return fail(Errc::hardware_fault, "the controller reports a position error (the stage stalled or is blocked) at {:.3f} um",
                last_position_.load());
  }
  const bool in_motion = (s->bits & status::in_motion) != 0;
  if (moving_ && !in_motion && (s->bits & (status::forward_limit | status::reverse_limit))) {
    moving_ = false;
    return fail(Errc::hardware_fault, "the stage stopped at its {} limit switch at {:.3f} um",
                (s->bits & status::forward_limit) ? "forward" : "reverse", last_position_.load());
  }
  if (in_motion || (moving_ && !completed_)) return true;
  if (moving_) {
    moving_ = false;
    settling_ = true;
    settled_at_ = Clock::now() + std::chrono::microseconds(static_cast<std::int64_t>(settle_ms() * 1000.0));
  }
  if (settling_ && Clock::now() < settled_at_) return true;
  settling_ = false;
  return false;
}

bool AptFocus::busy() const {
  auto b = poll_busy();
  return !b || *b;
}

double AptFocus::read_position() const {
  std::lock_guard lock(mutex_);
  auto reply = request_locked(short_message(mot_req_pos_counter, kChannel), mot_get_pos_counter, "read the position");
  if (!reply) {
    apt_logger()->warn("{}: {}", name(), reply.error().message);
    return last_position_.load();
  }
  if (auto c = parse_position(*reply)) last_position_ = *c / options_.counts_per_um;
  return last_position_.load();
}

}  // namespace lithoscan::drivers::apt

namespace lithoscan::backends {
namespace {

Result<std::unique_ptr<hal::Device>> make_apt(const hal::DeviceConfig& config, hal::BackendContext&) {
  using drivers::apt::AptOptions;
  AptOptions o;
  const auto& n = config.node;
  auto text = [&](const char* key, std::string& target) -> Result<void> {
    auto v = n.get_or<std::string>(key, target);
    if (!v) return fail(v.error());
    target = *v;
    return {};
  };
  auto real = [&](const char* key, double& target, double lo, double hi) -> Result<void> {
    auto v = n.get_or<double>(key, target);
    if (!v) return fail(v.error());
    if (*v < lo || *v > hi) return fail(n.child(key)->error(Errc::invalid_argument, fmt::format("{} is out of range ({} to {})", *v, lo, hi)));
    target = *v;
    return {};
  };
  LITHOSCAN_TRY(text("transport", o.transport));
  if (o.transport != "serial" && o.transport != "usb") {
    return fail(n.child("transport")->error(Errc::invalid_argument, "allowed: serial, usb"));
  }
  LITHOSCAN_TRY(text("port", o.port));
  LITHOSCAN_TRY(text("serial", o.usb.serial));
  if (o.transport == "serial" && o.port.empty()) return fail(n.error(Errc::parse_error, "a serial APT controller needs `port` (e.g. /dev/ttyUSB0)"));
  for (const char* key : {"vendor_id", "product_id"}) {
    if (auto c = n.optional_child(key)) {
      auto v = c->as<int>();
      if (!v) return fail(v.error());
      if (*v < 0 || *v > 0xFFFF) return fail(c->error(Errc::invalid_argument, "must be 0 to 65535"));
      (std::string_view(key) == "vendor_id" ? o.usb.vendor : o.usb.product) = static_cast<std::uint16_t>(*v);
    }
  }
  LITHOSCAN_TRY(real("counts_per_um", o.counts_per_um, 1e-6, 1e9));
  LITHOSCAN_TRY(real("velocity_per_um_s", o.velocity_per_um_s, 1e-9, 1e12));
  LITHOSCAN_TRY(real("accel_per_um_s2", o.accel_per_um_s2, 1e-12, 1e12));
  LITHOSCAN_TRY(real("acceleration_um_s2", o.acceleration_um_s2, 1.0, 1e7));
  if (auto travel = n.optional_child("travel_um")) {
    auto v = travel->as_list<double>();
    if (!v) return fail(v.error());
    if (v->size() != 2 || (*v)[0] >= (*v)[1]) return fail(travel->error(Errc::invalid_argument, "expected [min, max] with min < max"));
    o.min_um = (*v)[0];
    o.max_um = (*v)[1];
  }
  auto home = n.get_or<bool>("home_on_init", false);
  if (!home) return fail(home.error());
  o.home_on_init = *home;
  double timeout = 300.0;
  LITHOSCAN_TRY(real("reply_timeout_ms", timeout, 1.0, 60000.0));
  o.reply_timeout = std::chrono::milliseconds(static_cast<std::int64_t>(timeout));
  double retries = 2;
  LITHOSCAN_TRY(real("retries", retries, 0, 100));
  o.retries = static_cast<int>(retries);
  return std::unique_ptr<hal::Device>(std::make_unique<drivers::apt::AptFocus>(config.name, std::move(o)));
}

}  // namespace

void register_apt(hal::Registry& registry) {
  registry.add({"apt", hal::Role::focus_drive,
                "Focus drive on a Thorlabs APT DC servo controller (KDC101/TDC001 + Z8 actuator) over USB (FTDI bulk, libusb) or serial",
                {"transport", "port", "serial", "vendor_id", "product_id", "counts_per_um", "velocity_per_um_s", "accel_per_um_s2",
                 "acceleration_um_s2", "travel_um", "home_on_init", "reply_timeout_ms", "retries"}},
               make_apt);
}

}  // namespace lithoscan::backends
