// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/drivers/apt/apt_axis.hpp"

#include <array>
#include <cmath>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::drivers::apt {
namespace {

using AxisClock = std::chrono::steady_clock;
constexpr double kAptSampleInterval_s = 2048.0 / 6.0e6;  // T of the KDC101 / TDC001 (APT protocol document)

constexpr std::array<AptStagePreset, 5> kAptPresets{{
    {"z825b", 34554.96, 25.0},
    {"z812b", 34554.96, 12.0},
    {"z806", 34554.96, 6.0},
    {"mts25-z8", 34304.0, 25.0},
    {"mts50-z8", 34304.0, 50.0},
}};

// Motor controllers whose HW_GET_INFO model the axis accepts (a piezo or strain-gauge unit on the
// port is the wrong device).
bool apt_is_motor_controller(const std::string& model) {
  for (const char* prefix : {"KDC", "TDC", "KBD", "TBD", "KST", "TST", "BBD", "BSC", "KVS", "LTS", "MST", "MLJ"}) {
    if (model.rfind(prefix, 0) == 0) return true;
  }
  return false;
}

}  // namespace

const AptStagePreset* find_apt_stage_preset(std::string_view name) {
  for (const auto& p : kAptPresets) {
    if (name == p.name) return &p;
  }
  return nullptr;
}

std::string apt_stage_preset_names() {
  std::string out;
  for (const auto& p : kAptPresets) out += (out.empty() ? "" : ", ") + std::string(p.name);
  return out;
}

double apt_velocity_per_um_s(double counts_per_um) { return counts_per_um * kAptSampleInterval_s * 65536.0; }
double apt_accel_per_um_s2(double counts_per_um) {
  // counts per um x T^2 x 65536, per um/s^2 (the document's per mm/s^2 figure / 1000 twice over).
  return counts_per_um * kAptSampleInterval_s * kAptSampleInterval_s * 65536.0;
}

AptAxis::AptAxis(AptAxisOptions options) : options_(std::move(options)) {}
AptAxis::~AptAxis() = default;

std::string AptAxis::where() const { return fmt::format("{} axis ({})", options_.axis, options_.port); }

AptAxisCounters AptAxis::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

double AptAxis::last_position_um() const {
  std::lock_guard lock(mutex_);
  return last_position_um_;
}

Result<void> AptAxis::open_locked() {
  if (transport_) return {};
  auto t = open_serial(options_.port, options_.baud, true);
  if (!t) return fail(t.error().code, "{}: {}", where(), t.error().message);
  transport_ = std::move(*t);
  reader_.clear();
  return {};
}

Result<void> AptAxis::send_locked(const Message& m) {
  LITHOSCAN_TRY(open_locked());
  const auto bytes = encode(m);
  auto r = transport_->write(bytes, AxisClock::now() + options_.reply_timeout);
  if (!r) {
    if (r.error().code == Errc::disconnected) transport_.reset();
    return fail(r.error().code, "{}: {}", where(), r.error().message);
  }
  return {};
}

void AptAxis::handle_locked(const Message& m) {
  switch (m.id) {
    case mot_move_completed:
    case mot_move_stopped:
      completed_ = true;
      if (auto s = parse_status(m)) last_position_um_ = s->position / options_.counts_per_um;
      break;
    case mot_move_homed: homed_ = true; break;
    case hw_rich_response:
    case hw_response:
      ++counters_.controller_errors;
      controller_error_ = rich_response_text(m);
      break;
    default: break;
  }
}

Result<std::optional<Message>> AptAxis::pump_locked(std::optional<std::uint16_t> wanted, Deadline deadline) {
  LITHOSCAN_TRY(open_locked());
  auto got = read_messages(*transport_, reader_, wanted, deadline, [this](const Message& m) { handle_locked(m); });
  if (!got) {
    if (got.error().code == Errc::disconnected) transport_.reset();
    return fail(got.error().code, "{}: {}", where(), got.error().message);
  }
  return got;
}

Result<Message> AptAxis::request_locked(const Message& m, std::uint16_t reply, std::string_view what) {
  const int attempts = std::max(1, options_.retries + 1);
  std::uint64_t garbage = 0;
  for (int attempt = 0; attempt < attempts; ++attempt) {
    if (attempt > 0) ++counters_.retries;
    const auto skipped_before = reader_.skipped();
    LITHOSCAN_TRY(send_locked(m));
    auto got = pump_locked(reply, AxisClock::now() + options_.reply_timeout);
    if (!got) return fail(got.error().code, "{}: {}", what, got.error().message);
    garbage += reader_.skipped() - skipped_before;
    if (*got) {
      ++counters_.requests;
      counters_.garbage_bytes += garbage;
      return std::move(**got);
    }
    ++counters_.timeouts;
    if (controller_error_) {
      const std::string e = *controller_error_;
      controller_error_.reset();
      return fail(Errc::hardware_fault, "{}: {}: the controller reports {}", where(), what, e);
    }
    if (reader_.skipped() > skipped_before) {
      transport_->discard_input();
      reader_.clear();
    }
  }
  counters_.garbage_bytes += garbage;
  if (garbage > 0) {
    return fail(Errc::corrupted_data, "{}: {}: the device answered {} bytes that are no APT message ({} attempts; is this port a "
                "Thorlabs APT controller at {} baud?)", where(), what, garbage, attempts, options_.baud);
  }
  return fail(Errc::timeout, "{}: {}: no reply ({}) within {} ms, {} attempts (is the controller on and connected to this port?)",
              where(), what, message_name(reply), options_.reply_timeout.count(), attempts);
}

Result<HardwareInfo> AptAxis::connect() {
  std::lock_guard lock(mutex_);
  LITHOSCAN_TRY(open_locked());
  LITHOSCAN_TRY(send_locked(short_message(hw_no_flash_programming)));
  auto reply = request_locked(short_message(hw_req_info), hw_get_info, "identify");
  if (!reply) return fail(reply.error());
  auto info = parse_hardware_info(*reply);
  if (!info) return fail(info.error().code, "{}: identify: {}", where(), info.error().message);
  if (!apt_is_motor_controller(info->model)) {
    return fail(Errc::invalid_argument, "{}: wrong device: a {} (serial {}) answers on this port, not a Thorlabs motor controller "
                "(KDC101, TDC001, KBD101, KST101 ...)", where(), info->model, info->serial);
  }
  if (options_.serial != 0 && info->serial != options_.serial) {
    return fail(Errc::invalid_argument, "{}: wrong device: the controller on this port is {} serial {}, the profile expects serial {} "
                "(are the x and y ports swapped?)", where(), info->model, info->serial, options_.serial);
  }
  LITHOSCAN_TRY(send_locked(short_message(mod_set_chan_enable_state, kChannel, 0x01)));
  auto pos = request_locked(short_message(mot_req_pos_counter, kChannel), mot_get_pos_counter, "read the position");
  if (!pos) return fail(pos.error());
  auto counts = parse_position(*pos);
  if (!counts) return fail(counts.error().code, "{}: {}", where(), counts.error().message);
  last_position_um_ = *counts / options_.counts_per_um;
  last_ack_ = AxisClock::now();
  log::get("drivers.apt")->info("{}: {} serial {} firmware {}", where(), info->model, info->serial, info->firmware);
  return *info;
}

void AptAxis::disconnect() {
  std::lock_guard lock(mutex_);
  transport_.reset();
}

Result<void> AptAxis::set_velocity(double speed_um_s, double acceleration_um_s2) {
  std::lock_guard lock(mutex_);
  const auto max_velocity = static_cast<std::int32_t>(std::llround(speed_um_s * options_.velocity_per_um_s));
  const auto acceleration = static_cast<std::int32_t>(std::llround(acceleration_um_s2 * options_.accel_per_um_s2));
  return send_locked(apt::set_velocity(0, acceleration, max_velocity));
}

Result<void> AptAxis::move_absolute(double um) {
  std::lock_guard lock(mutex_);
  controller_error_.reset();
  completed_ = false;
  return send_locked(apt::move_absolute(static_cast<std::int32_t>(std::llround(um * options_.counts_per_um))));
}

Result<void> AptAxis::home() {
  std::lock_guard lock(mutex_);
  controller_error_.reset();
  homed_ = false;
  return send_locked(short_message(mot_move_home, kChannel));
}

Result<void> AptAxis::stop() {
  std::lock_guard lock(mutex_);
  return send_locked(short_message(mot_move_stop, kChannel, 0x02));
}

Result<AptAxisStatus> AptAxis::status() {
  std::lock_guard lock(mutex_);
  if (AxisClock::now() - last_ack_ > std::chrono::milliseconds(900)) {
    LITHOSCAN_TRY(send_locked(short_message(mot_ack_dc_status_update)));
    last_ack_ = AxisClock::now();
  }
  auto reply = request_locked(short_message(mot_req_dc_status_update, kChannel), mot_get_dc_status_update, "read the status");
  if (!reply) return fail(reply.error());
  if (controller_error_) {
    const std::string e = *controller_error_;
    controller_error_.reset();
    return fail(Errc::hardware_fault, "{}: the controller reports {}", where(), e);
  }
  auto s = parse_status(*reply);
  if (!s) return fail(s.error().code, "{}: {}", where(), s.error().message);
  last_position_um_ = s->position / options_.counts_per_um;
  AptAxisStatus out;
  out.position_um = last_position_um_;
  out.bits = s->bits;
  out.completed = completed_;
  out.homed_message = homed_;
  return out;
}

Result<double> AptAxis::position_um() {
  std::lock_guard lock(mutex_);
  auto reply = request_locked(short_message(mot_req_pos_counter, kChannel), mot_get_pos_counter, "read the position");
  if (!reply) return fail(reply.error());
  auto c = parse_position(*reply);
  if (!c) return fail(c.error().code, "{}: {}", where(), c.error().message);
  last_position_um_ = *c / options_.counts_per_um;
  return last_position_um_;
}

}  // namespace lithoscan::drivers::apt
