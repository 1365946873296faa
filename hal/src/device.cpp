// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/hal/device.hpp"

#include <array>
#include <atomic>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::hal {
namespace {

constexpr std::size_t npos = static_cast<std::size_t>(-1);

constexpr std::array<std::pair<Role, std::string_view>, 9> kRoles{{
    {Role::laser_source, "laser_source"},
    {Role::objective_turret, "objective_turret"},
    {Role::scan_head, "scan_head"},
    {Role::focus_drive, "focus_drive"},
    {Role::detector, "detector"},
    {Role::camera, "camera"},
    {Role::laser_scanner, "laser_scanner"},
    {Role::auxiliary, "auxiliary"},
    {Role::xy_stage, "xy_stage"},
}};

}  // namespace

std::string_view role_name(Role r) noexcept {
  for (const auto& [role, name] : kRoles) {
    if (role == r) return name;
  }
  return "unknown";
}

std::optional<Role> parse_role(std::string_view name) noexcept {
  for (const auto& [role, n] : kRoles) {
    if (n == name) return role;
  }
  return std::nullopt;
}

std::vector<Role> all_roles() {
  std::vector<Role> out;
  for (const auto& [role, name] : kRoles) out.push_back(role);
  return out;
}

Device::Device(std::string name, Role role, std::string backend)
    : name_(std::move(name)), role_(role), backend_(std::move(backend)) {
  add_property(integer_property("timeout_ms", "ms", 5000, 1, 600000,
                                "Deadline of one operation (a move, a frame, a reply) before it is an error"));
}

Device::~Device() = default;

void Device::add_property(PropertySpec spec) {
  std::lock_guard lock(mutex_);
  PropertyValue initial = spec.initial;
  for (auto& p : properties_) {
    if (p.spec.name == spec.name) {  // a role or back end refines a property declared earlier
      p.spec = std::move(spec);
      p.value = std::move(initial);
      return;
    }
  }
  properties_.push_back(Property{std::move(spec), std::move(initial)});
}

std::size_t Device::index_of(std::string_view property) const {
  for (std::size_t i = 0; i < properties_.size(); ++i) {
    if (properties_[i].spec.name == property) return i;
  }
  return npos;
}

Error Device::unknown(std::string_view property) const {
  std::string names;
  for (const auto& p : properties_) names += (names.empty() ? "" : ", ") + p.spec.name;
  return Error{Errc::unknown_property, fmt::format("{}: no property '{}' (properties: {})", name_, property, names)};
}

Result<void> Device::initialize() {
  std::lock_guard io(io_mutex_);
  {
    std::lock_guard lock(mutex_);
    if (initialized_) return {};
  }
  auto r = on_initialize();
  if (!r) {
    note_error();
    return fail(r.error().with_context(fmt::format("{}: initialise", name_)));
  }
  std::lock_guard lock(mutex_);
  initialized_ = true;
  return {};
}

Result<void> Device::shutdown() {
  std::lock_guard io(io_mutex_);
  {
    std::lock_guard lock(mutex_);
    if (!initialized_) return {};
  }
  auto r = on_shutdown();
  std::lock_guard lock(mutex_);
  initialized_ = false;
  locked_ = false;
  return r;
}

bool Device::initialized() const {
  std::lock_guard lock(mutex_);
  return initialized_;
}

std::vector<Property> Device::properties() const {
  std::vector<Property> out;
  {
    std::lock_guard lock(mutex_);
    out = properties_;
  }
  for (auto& p : out) p.value = on_get(p.spec, p.value);
  return out;
}

Result<PropertySpec> Device::spec(std::string_view property) const {
  std::lock_guard lock(mutex_);
  const auto i = index_of(property);
  if (i == npos) return fail(unknown(property));
  return properties_[i].spec;
}

Result<PropertyValue> Device::get(std::string_view property) const {
  Property p;
  {
    std::lock_guard lock(mutex_);
    const auto i = index_of(property);
    if (i == npos) return fail(unknown(property));
    p = properties_[i];
  }
  return on_get(p.spec, p.value);
}

Result<PropertyValue> Device::check(std::string_view property, const PropertyValue& v) const {
  std::lock_guard lock(mutex_);
  const auto i = index_of(property);
  if (i == npos) return fail(unknown(property));
  const auto& spec = properties_[i].spec;
  if (spec.read_only) {
    return fail(Errc::read_only, "{}: {} is read-only ({})", name_, spec.name, to_string(properties_[i].value));
  }
  if (spec.pre_init_only && initialized_) {
    return fail(Errc::pre_init_only, "{}: {} can only change before the device is initialised", name_, spec.name);
  }
  if (locked_) {
    return fail(Errc::busy, "{}: a run is using the device; {} cannot change until it ends", name_, spec.name);
  }
  return spec.validate(v, name_);
}

Result<void> Device::set(std::string_view property, const PropertyValue& v) {
  std::lock_guard io(io_mutex_);
  auto canonical = check(property, v);
  if (!canonical) return fail(canonical.error());
  PropertySpec spec;
  bool init = false;
  {
    std::lock_guard lock(mutex_);
    spec = properties_[index_of(property)].spec;
    init = initialized_;
  }
  if (init) {
    auto applied = on_set(spec, *canonical);
    if (!applied) {
      note_error();
      return fail(applied.error().with_context(fmt::format("{}: set {} = {}", name_, spec.name, to_string(*canonical))));
    }
  }
  std::lock_guard lock(mutex_);
  properties_[index_of(property)].value = *canonical;
  return {};
}

void Device::update_value(std::string_view property, const PropertyValue& v) {
  std::lock_guard lock(mutex_);
  const auto i = index_of(property);
  if (i != npos) properties_[i].value = v;
}

PropertyValue Device::value(std::string_view property) const {
  std::lock_guard lock(mutex_);
  const auto i = index_of(property);
  if (i == npos) return PropertyValue{};
  return properties_[i].value;
}

Milliseconds Device::default_timeout() const { return Milliseconds(as_integer(value("timeout_ms"))); }

Result<void> Device::wait_until_ready(std::string_view operation, std::optional<Milliseconds> timeout) const {
  const Milliseconds limit = timeout.value_or(default_timeout());
  const auto deadline = std::chrono::steady_clock::now() + limit;
  auto pause = std::chrono::microseconds(50);
  while (true) {
    auto is_busy = poll_busy();
    if (!is_busy) {
      note_error();
      return fail(is_busy.error().with_context(fmt::format("{}: {}", name_, operation)));
    }
    if (!*is_busy) break;
    if (std::chrono::steady_clock::now() >= deadline) {
      note_error();
      return fail(Errc::timeout, "{}: {} did not finish within {} ms", name_, operation, limit.count());
    }
    std::this_thread::sleep_for(pause);
    pause = std::min(pause * 2, std::chrono::microseconds(2000));
  }
  return {};
}

std::vector<SafeSetting> Device::safe_settings() const {
  std::lock_guard lock(mutex_);
  return safe_;
}

void Device::add_safe_setting(std::string property, PropertyValue v) {
  std::lock_guard lock(mutex_);
  for (auto& s : safe_) {
    if (s.property == property) {
      s.value = std::move(v);
      return;
    }
  }
  safe_.push_back(SafeSetting{std::move(property), std::move(v)});
}

Result<void> Device::declare_safe_state(const std::vector<SafeSetting>& settings) {
  std::vector<SafeSetting> canonical;
  {
    std::lock_guard lock(mutex_);
    for (const auto& s : settings) {
      const auto i = index_of(s.property);
      if (i == npos) return fail(Errc::invalid_argument, "safe_state: {}", unknown(s.property).message);
      const auto& spec = properties_[i].spec;
      if (spec.read_only) return fail(Errc::invalid_argument, "safe_state: {}: {} is read-only", name_, spec.name);
      auto v = spec.validate(s.value, name_);
      if (!v) return fail(Errc::invalid_argument, "safe_state: {}", v.error().message);
      canonical.push_back(SafeSetting{s.property, *v});
    }
  }
  for (auto& s : canonical) add_safe_setting(std::move(s.property), std::move(s.value));
  return {};
}

Result<void> Device::apply_safe_state() {
  std::optional<Error> first;
  auto note = [&](Error e) {
    note_error();
    if (!first) first = std::move(e);
  };
  // Stopping comes first and does not wait for io_mutex_: a move or a scan in progress is what it stops.
  if (initialized()) {
    if (auto r = on_safe_state(); !r) note(r.error().with_context(fmt::format("{}: safe state", name_)));
  }
  std::lock_guard io(io_mutex_);
  for (const auto& s : safe_settings()) {
    PropertySpec spec;
    bool init = false;
    {
      std::lock_guard lock(mutex_);
      const auto i = index_of(s.property);
      if (i == npos) continue;  // validated by declare_safe_state; a role default always exists
      spec = properties_[i].spec;
      init = initialized_;
    }
    if (init) {
      if (auto r = on_set(spec, s.value); !r) {
        note(r.error().with_context(fmt::format("{}: safe state {} = {}", name_, spec.name, to_string(s.value))));
        continue;
      }
    }
    std::lock_guard lock(mutex_);
    properties_[index_of(s.property)].value = s.value;
  }
  if (first) return fail(std::move(*first));
  return {};
}

void Device::lock_for_run(bool locked) {
  std::lock_guard lock(mutex_);
  locked_ = locked;
}

bool Device::locked_for_run() const {
  std::lock_guard lock(mutex_);
  return locked_;
}

std::uint64_t Device::error_count() const noexcept { return errors_.load(); }

std::vector<DeviceCounter> Device::counters() const {
  return {DeviceCounter{"errors", error_count(), "Operations of this device that failed"}};
}

void Device::note_error() const noexcept { errors_.fetch_add(1); }

}  // namespace lithoscan::hal
