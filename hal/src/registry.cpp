// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/hal/registry.hpp"

#include <algorithm>
#include <set>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/hal/roles.hpp"
#include "lithoscan/hal/stage_calibration.hpp"

namespace lithoscan::hal {

void Registry::add(BackendInfo info, DeviceFactory factory) {
  entries_.push_back(Entry{std::move(info), std::move(factory)});
}

bool Registry::has(std::string_view backend, Role role) const { return info(backend, role) != nullptr; }

const BackendInfo* Registry::info(std::string_view backend, Role role) const {
  for (const auto& e : entries_) {
    if (e.info.backend == backend && e.info.role == role) return &e.info;
  }
  return nullptr;
}

std::vector<BackendInfo> Registry::list() const {
  std::vector<BackendInfo> out;
  for (const auto& e : entries_) out.push_back(e.info);
  return out;
}

Result<std::unique_ptr<Device>> Registry::create(const DeviceConfig& config, BackendContext& context) const {
  for (const auto& e : entries_) {
    if (e.info.backend == config.backend && e.info.role == config.role) return e.factory(config, context);
  }
  std::set<std::string> backends;
  for (const auto& e : entries_) {
    if (e.info.role == config.role) backends.insert(e.info.backend);
  }
  std::string list;
  for (const auto& b : backends) list += (list.empty() ? "" : ", ") + b;
  return fail(config.node.error(Errc::not_found,
                                fmt::format("no back end '{}' for role {} in this build (available: {})", config.backend,
                                            role_name(config.role), list.empty() ? "none" : list)));
}

DeviceSet::~DeviceSet() { shutdown_all(); }

Device* DeviceSet::find(std::string_view name) const {
  for (const auto& d : devices_) {
    if (d->name() == name) return d.get();
  }
  return nullptr;
}

std::vector<Device*> DeviceSet::with_role(Role role) const {
  std::vector<Device*> out;
  for (const auto& d : devices_) {
    if (d->role() == role) out.push_back(d.get());
  }
  return out;
}

BackendContext* DeviceSet::context(std::string_view backend) const {
  auto it = contexts_.find(backend);
  return it == contexts_.end() ? nullptr : it->second.get();
}

Result<void> DeviceSet::initialize_all() {
  for (const auto& d : devices_) LITHOSCAN_TRY(d->initialize());
  return {};
}

namespace {
// Emission first, then what moves or scans, then the rest.
int safe_state_order(Role r) {
  switch (r) {
    case Role::laser_source: return 0;
    case Role::laser_scanner: return 1;
    case Role::scan_head: return 2;
    case Role::camera: return 3;
    case Role::focus_drive: return 4;
    case Role::xy_stage: return 4;
    case Role::objective_turret: return 5;
    default: return 6;
  }
}
}  // namespace

std::string SafeStateReport::describe() const {
  std::vector<std::string> parts;
  if (!action.empty()) parts.push_back(action);
  for (const auto& s : settings) parts.push_back(fmt::format("{} = {}", s.property, to_string(s.value)));
  std::string text = fmt::format("{}: {}", device, parts.empty() ? std::string("nothing to do") : fmt::format("{}", fmt::join(parts, ", ")));
  if (error) text += fmt::format(" (FAILED: {})", error->describe());
  return text;
}

std::vector<SafeStateReport> DeviceSet::apply_safe_state() const {
  std::vector<Device*> all;
  for (const auto& d : devices_) all.push_back(d.get());
  return hal::apply_safe_state(std::move(all));
}

std::vector<SafeStateReport> apply_safe_state(std::vector<Device*> order) {
  std::stable_sort(order.begin(), order.end(),
                   [](const Device* a, const Device* b) { return safe_state_order(a->role()) < safe_state_order(b->role()); });
  std::vector<SafeStateReport> out;
  for (auto* d : order) {
    SafeStateReport r{d->name(), d->safe_action(), d->safe_settings(), std::nullopt};
    if (auto applied = d->apply_safe_state(); !applied) r.error = applied.error();
    out.push_back(std::move(r));
  }
  return out;
}

void DeviceSet::shutdown_all() {
  // An instrument shut down is left in its safe state (docs/safety.md).
  for (const auto& r : apply_safe_state()) {
    if (r.error) log::get("hal")->warn("safe state: {}", r.describe());
  }
  for (auto it = devices_.rbegin(); it != devices_.rend(); ++it) {
    if (auto r = (*it)->shutdown(); !r) log::get("hal")->warn("{}", r.error().describe());
  }
}

Result<DeviceSet> build_devices(const Registry& registry, const ConfigNode& profile) {
  DeviceSet set;
  // `scan`: the default laser-scan plan of a scanner profile (read by acquisition, not here);
  // `runs`: the run policy (retries, resume) read by acquisition.
  LITHOSCAN_TRY(profile.check_keys({"name", "description", "kind", "devices", "backends", "runs", "scan"}));
  set.profile_name_ = profile.get_or<std::string>("name", "instrument").value_or("instrument");
  auto devices = profile.child("devices");
  if (!devices) return fail(devices.error());
  auto entries = devices->elements();
  if (!entries) return fail(entries.error());
  if (entries->empty()) return fail(devices->error(Errc::parse_error, "the profile lists no devices"));
  const auto backends = profile.optional_child("backends");

  for (const auto& entry : *entries) {
    DeviceConfig config;
    config.node = entry;
    auto name = entry.get<std::string>("name");
    if (!name) return fail(name.error());
    auto role_text = entry.get<std::string>("role");
    if (!role_text) return fail(role_text.error());
    auto role = parse_role(*role_text);
    if (!role) {
      std::string roles;
      for (auto r : all_roles()) roles += (roles.empty() ? "" : ", ") + std::string(role_name(r));
      return fail(entry.child("role")->error(Errc::parse_error, fmt::format("unknown role '{}' (roles: {})", *role_text, roles)));
    }
    auto backend = entry.get<std::string>("backend");
    if (!backend) return fail(backend.error());
    if (set.find(*name) != nullptr) {
      return fail(entry.child("name")->error(Errc::parse_error, fmt::format("a device named '{}' already exists", *name)));
    }
    config.name = *name;
    config.role = *role;
    config.backend = *backend;
    config.find_device = [&set](std::string_view device) { return set.find(device); };
    if (auto s = entry.optional_child("settings")) config.settings = *s;

    std::vector<std::string> known{"name", "role", "backend", "settings", "safe_state"};
    if (config.role == Role::xy_stage) known.emplace_back("calibration");  // stage_calibration.hpp
    if (const auto* info = registry.info(config.backend, config.role)) {
      known.insert(known.end(), info->keys.begin(), info->keys.end());
    }
    LITHOSCAN_TRY(entry.check_keys(known));

    auto& ctx = set.contexts_[config.backend];
    if (!ctx) {
      ctx = std::make_unique<BackendContext>();
      ctx->backend = config.backend;
      if (backends) {
        if (auto section = backends->optional_child(config.backend)) ctx->section = *section;
      }
    }
    auto device = registry.create(config, *ctx);
    if (!device) return fail(device.error());

    if (config.settings.defined()) {
      if (!config.settings.is_map()) return fail(config.settings.error(Errc::parse_error, "settings must be a map"));
      for (const auto& key : config.settings.keys()) {
        auto node = config.settings.child(key);
        if (!node) return fail(node.error());  // `key:` with no value
        auto text = node->as<std::string>();
        if (!text) return fail(text.error());
        auto spec = (*device)->spec(key);
        if (!spec) return fail(node->error(Errc::parse_error, spec.error().message));
        auto v = spec->parse(*text, config.name);
        if (!v) return fail(node->error(Errc::invalid_argument, v.error().message));
        if (auto r = (*device)->set(key, *v); !r) return fail(node->error(r.error().code, r.error().message));
      }
    }
    if (auto safe = entry.optional_child("safe_state")) {
      if (!safe->is_map()) return fail(safe->error(Errc::parse_error, "safe_state must be a map of property: value"));
      std::vector<SafeSetting> settings;
      for (const auto& key : safe->keys()) {
        auto node = safe->child(key);
        if (!node) return fail(node.error());  // `key:` with no value
        auto text = node->as<std::string>();
        if (!text) return fail(text.error());
        auto spec = (*device)->spec(key);
        if (!spec) return fail(node->error(Errc::invalid_argument, "safe_state: " + spec.error().message));
        auto v = spec->parse(*text, config.name);
        if (!v) return fail(node->error(Errc::invalid_argument, "safe_state: " + v.error().message));
        settings.push_back(SafeSetting{key, *v});
      }
      if (auto r = (*device)->declare_safe_state(settings); !r) return fail(safe->error(r.error().code, r.error().message));
    }
    if (auto* stage = dynamic_cast<XyStage*>(device->get())) {
      auto calibration = profile_stage_calibration(entry);
      if (!calibration) return fail(calibration.error());
      stage->set_calibration(*calibration);
    }
    set.devices_.push_back(std::move(*device));
  }
  return set;
}

}  // namespace lithoscan::hal
