// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan devices: every device of a profile with its properties, current values, units and the
// allowed values or limits.
#include <nlohmann/json.hpp>

#include "common.hpp"

namespace lithoscan::cli {
namespace {

struct DevicesOptions {
  InstrumentOptions instrument;
  bool json = false;
};

nlohmann::json value_json(const hal::PropertyValue& v) {
  return std::visit([](const auto& x) { return nlohmann::json(x); }, v);
}

int run_devices(const DevicesOptions& o) {
  auto inst = open_instrument(o.instrument);
  if (!inst) return report(inst.error());
  if (o.json) {
    nlohmann::json out;
    out["instrument"] = inst->name;
    out["profile"] = inst->source;
    out["devices"] = nlohmann::json::array();
    for (const auto& d : inst->devices->devices()) {
      nlohmann::json dev{{"name", d->name()}, {"role", hal::role_name(d->role())}, {"backend", d->backend()}};
      dev["properties"] = nlohmann::json::array();
      for (const auto& p : d->properties()) {
        nlohmann::json prop{{"name", p.spec.name},
                            {"type", hal::property_type_name(p.spec.type)},
                            {"value", value_json(p.value)},
                            {"unit", p.spec.unit},
                            {"read_only", p.spec.read_only},
                            {"pre_init_only", p.spec.pre_init_only},
                            {"description", p.spec.description}};
        if (!p.spec.allowed.empty()) {
          prop["allowed"] = nlohmann::json::array();
          for (const auto& a : p.spec.allowed) prop["allowed"].push_back(value_json(a));
        }
        if (p.spec.lower) prop["lower"] = *p.spec.lower;
        if (p.spec.upper) prop["upper"] = *p.spec.upper;
        dev["properties"].push_back(prop);
      }
      out["devices"].push_back(dev);
    }
    fmt::print("{}\n", out.dump(2));
    return kExitOk;
  }
  fmt::print("Instrument: {} ({})\n", inst->name, inst->source);
  for (const auto& d : inst->devices->devices()) {
    fmt::print("\n{} ({}, back end {})\n", d->name(), hal::role_name(d->role()), d->backend());
    fmt::print("  {:<20} {:<12} {:<6} {:<8} {}\n", "property", "value", "unit", "type", "allowed values or limits");
    for (const auto& p : d->properties()) {
      std::string flags;
      if (p.spec.read_only) flags = " [read-only]";
      if (p.spec.pre_init_only) flags += " [before initialisation only]";
      const std::string constraint = p.spec.read_only ? std::string("-") : p.spec.constraint_text();
      fmt::print("  {:<20} {:<12} {:<6} {:<8} {}{}\n", p.spec.name, hal::to_string(p.value), p.spec.unit,
                 hal::property_type_name(p.spec.type), constraint, flags);
    }
  }
  return kExitOk;
}

const RegisterCommand registered_devices([](CLI::App& app, int& exit_code) {
  auto options = std::make_shared<DevicesOptions>();
  auto* cmd = app.add_subcommand("devices", "List the devices of an instrument with their properties");
  options->instrument.add_to(*cmd);
  cmd->add_flag("--json", options->json, "Print JSON instead of a table");
  cmd->callback([options, &exit_code] { exit_code = run_devices(*options); });
});

}  // namespace
}  // namespace lithoscan::cli
