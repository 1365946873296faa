// SPDX-License-Identifier: GPL-3.0-or-later
// Device: the base of every hal role. It owns the property model, the lifecycle (construct -> set
// pre-initialisation properties -> initialize -> use -> shutdown), busy/wait with finite deadlines and
// the acquisition lock. Back ends (drivers/, simulators/) derive from a role class and override the
// on_* hooks. Thread-safe: any thread may call any public method; calls that reach the hardware are
// serialised per device.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/hal/property.hpp"

namespace lithoscan::hal {

enum class Role : std::uint8_t {
  laser_source,
  objective_turret,
  scan_head,
  focus_drive,
  detector,
  camera,
  laser_scanner,
  auxiliary,  // a device outside the roles above (a stage heater, a register-mapped controller): properties only
  xy_stage,   // the sample stage: x/y travel under the objective (tile scans)
};
std::string_view role_name(Role r) noexcept;  // "laser_source", ...
std::optional<Role> parse_role(std::string_view name) noexcept;
std::vector<Role> all_roles();

using Milliseconds = std::chrono::milliseconds;

// One monotonic counter of a device, for run reports and the daemon's /metrics
// ("frames_completed", "modbus_retries" ...): snake_case names, unique per device.
struct DeviceCounter {
  std::string name;
  std::uint64_t value = 0;
  std::string description;
};

// One value of a device's fail-safe state (docs/safety.md).
struct SafeSetting {
  std::string property;
  PropertyValue value;
};

class Device {
 public:
  Device(std::string name, Role role, std::string backend);
  virtual ~Device();
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;

  [[nodiscard]] const std::string& name() const noexcept { return name_; }
  [[nodiscard]] Role role() const noexcept { return role_; }
  [[nodiscard]] const std::string& backend() const noexcept { return backend_; }

  // Connects and pushes every current property value to the hardware. After this, properties marked
  // pre_init_only refuse changes.
  Result<void> initialize();
  Result<void> shutdown();
  [[nodiscard]] bool initialized() const;

  // Snapshot of every property, in declaration order, with current values (refreshed through on_get).
  [[nodiscard]] std::vector<Property> properties() const;
  [[nodiscard]] Result<PropertySpec> spec(std::string_view property) const;
  [[nodiscard]] Result<PropertyValue> get(std::string_view property) const;
  // Validates, then (when initialised) applies to the hardware, then stores. Before initialisation the
  // value is only stored; initialize() applies it. Nothing changes when the value is refused.
  Result<void> set(std::string_view property, const PropertyValue& value);
  // Validation only (no side effects): the canonical value, or the error set() would give.
  [[nodiscard]] Result<PropertyValue> check(std::string_view property, const PropertyValue& value) const;

  // True while the device is moving or acquiring.
  [[nodiscard]] virtual bool busy() const { return false; }
  // busy() for back ends that ask the hardware: an error says why the state cannot be known (no reply,
  // the controller reports a fault), and wait_until_ready() fails with it at once. Defaults to busy().
  [[nodiscard]] virtual Result<bool> poll_busy() const { return busy(); }
  // Waits until poll_busy() reports false. Without a timeout the device's timeout_ms property applies;
  // expiry is an Errc::timeout naming the device, `operation` and the limit.
  Result<void> wait_until_ready(std::string_view operation, std::optional<Milliseconds> timeout = {}) const;
  [[nodiscard]] Milliseconds default_timeout() const;

  // While locked (a run is using the device) set() refuses with Errc::busy.
  void lock_for_run(bool locked);
  [[nodiscard]] bool locked_for_run() const;

  // The fail-safe state (docs/safety.md): what the device stops and the property values it takes when
  // a run is aborted or fails, the daemon stops or dies, or a device disconnects. A role declares its
  // default (a laser source: emission off; a focus drive: stopped where it is); a profile's
  // `safe_state:` map adds values or replaces them, property by property.
  [[nodiscard]] std::vector<SafeSetting> safe_settings() const;
  // What apply_safe_state() stops, in words ("motion stopped where it is"); empty when nothing.
  [[nodiscard]] virtual std::string safe_action() const { return {}; }
  // Merges profile values into the declared safe state. An unknown or read-only property, or a value
  // its spec refuses, is an error naming the device and the property; nothing changes then.
  Result<void> declare_safe_state(const std::vector<SafeSetting>& settings);
  // Stops what the device is doing (on_safe_state), then applies every safe setting. Works while a run
  // holds the device (the run lock does not apply) and from any thread; before initialisation it only
  // stores the values, which initialize() then pushes. Every step is tried; the first error is returned.
  Result<void> apply_safe_state();

  // Counters for /metrics and run reports.
  [[nodiscard]] std::uint64_t error_count() const noexcept;
  // Every counter of the device: "errors" (error_count()) first, then the back end's own. Any thread.
  [[nodiscard]] virtual std::vector<DeviceCounter> counters() const;

 protected:
  void add_property(PropertySpec spec);
  // For back ends: updates a value without validation or side effects (read-only reports).
  void update_value(std::string_view property, const PropertyValue& value);
  // Typed reads of current values for back ends and role classes (property must exist).
  [[nodiscard]] PropertyValue value(std::string_view property) const;
  void note_error() const noexcept;

  // A role's default safe state (from its constructor).
  void add_safe_setting(std::string property, PropertyValue value);
  // Stops motion, a scan or a sweep now, from any thread, without waiting for the thread that runs it
  // (which then sees Errc::aborted). Only called once initialised.
  virtual Result<void> on_safe_state() { return {}; }

  virtual Result<void> on_initialize() { return {}; }
  virtual Result<void> on_shutdown() { return {}; }
  // Applies a validated value to the hardware (only called once initialised).
  virtual Result<void> on_set(const PropertySpec& spec, const PropertyValue& value) {
    (void)spec;
    (void)value;
    return {};
  }
  // Refreshes a value from the hardware on get(); the default returns the stored value.
  virtual PropertyValue on_get(const PropertySpec& spec, const PropertyValue& stored) const {
    (void)spec;
    return stored;
  }

 private:
  [[nodiscard]] std::size_t index_of(std::string_view property) const;  // npos when missing
  [[nodiscard]] Error unknown(std::string_view property) const;

  const std::string name_;
  const Role role_;
  const std::string backend_;
  mutable std::mutex mutex_;     // guards properties_, initialized_, locked_
  mutable std::mutex io_mutex_;  // serialises hardware access (on_initialize, on_set, on_shutdown)
  std::vector<Property> properties_;
  std::vector<SafeSetting> safe_;  // guarded by mutex_
  bool initialized_ = false;
  bool locked_ = false;
  mutable std::atomic<std::uint64_t> errors_{0};
};

}  // namespace lithoscan::hal
