// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/instrument.hpp"

#include <fmt/format.h>

namespace lithoscan::acquisition {

Result<Instrument> open_instrument(const ConfigNode& profile, const hal::Registry& registry, bool initialize) {
  auto devices = hal::build_devices(registry, profile);
  if (!devices) return fail(devices.error());
  Instrument inst;
  inst.name = devices->profile_name();
  inst.source = profile.source();
  inst.devices = std::make_unique<hal::DeviceSet>(std::move(*devices));
  if (initialize) LITHOSCAN_TRY(inst.devices->initialize_all());
  if (!inst.devices->with_role(hal::Role::scan_head).empty()) {
    auto m = hal::ConfocalMicroscope::assemble(*inst.devices);
    if (!m) return fail(m.error().with_context(profile.source()));
    inst.microscope = *m;
  }
  return inst;
}

Result<RunPolicy> parse_run_policy(const ConfigNode& profile) {
  RunPolicy policy;
  auto runs = profile.optional_child("runs");
  if (!runs) return policy;
  LITHOSCAN_TRY(runs->check_keys({"retry", "stop_on_failure"}));
  auto stop = runs->get_or<bool>("stop_on_failure", false);
  if (!stop) return fail(stop.error());
  policy.stop_on_failure = *stop;
  if (auto r = runs->optional_child("retry")) {
    LITHOSCAN_TRY(r->check_keys({"attempts", "backoff_ms", "backoff_factor", "max_backoff_ms"}));
    auto attempts = r->get_or<std::int64_t>("attempts", 1);
    if (!attempts) return fail(attempts.error());
    if (*attempts < 1 || *attempts > 100) {
      return fail(r->child("attempts")->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 1 to 100)", *attempts)));
    }
    auto backoff = r->get_or<std::int64_t>("backoff_ms", 200);
    if (!backoff) return fail(backoff.error());
    auto factor = r->get_or<double>("backoff_factor", 2.0);
    if (!factor) return fail(factor.error());
    auto max_backoff = r->get_or<std::int64_t>("max_backoff_ms", 10000);
    if (!max_backoff) return fail(max_backoff.error());
    if (*backoff < 0 || *backoff > 600000 || *max_backoff < 0 || *max_backoff > 600000) {
      return fail(r->error(Errc::invalid_argument, "backoff_ms and max_backoff_ms must be between 0 and 600000"));
    }
    if (*factor < 1.0 || *factor > 10.0) {
      return fail(r->child("backoff_factor")->error(Errc::invalid_argument, fmt::format("{:g} is out of range (limits: 1 to 10)", *factor)));
    }
    policy.retry.attempts = static_cast<std::uint32_t>(*attempts);
    policy.retry.backoff = std::chrono::milliseconds(*backoff);
    policy.retry.backoff_factor = *factor;
    policy.retry.max_backoff = std::chrono::milliseconds(*max_backoff);
  }
  return policy;
}

Result<hal::LaserScanner*> find_laser_scanner(const Instrument& instrument, std::string_view device) {
  for (auto* d : instrument.devices->with_role(hal::Role::laser_scanner)) {
    if (device.empty() || d->name() == device) {
      if (auto* scanner = dynamic_cast<hal::LaserScanner*>(d)) return scanner;
    }
  }
  if (device.empty()) return fail(Errc::invalid_argument, "{}: the instrument has no laser scanner", instrument.source);
  return fail(Errc::invalid_argument, "{}: no laser scanner named '{}'", instrument.source, device);
}

}  // namespace lithoscan::acquisition
