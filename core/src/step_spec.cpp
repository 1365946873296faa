// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/step_spec.hpp"

#include "lithoscan/core/config.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

namespace lithoscan {
namespace {

std::string location_of(const ConfigNode& node) {
  const int line = node.line();
  return line > 0 ? fmt::format("{}:{}", node.source(), line) : node.source();
}

// A parameter's value as text: a scalar as written, a list as its items joined by ','.
Result<std::string> param_text(const ConfigNode& node) {
  if (node.is_sequence()) {
    auto items = node.as_list<std::string>();
    if (!items) return fail(items.error());
    return fmt::format("{}", fmt::join(*items, ","));
  }
  if (node.is_map()) return fail(node.error(Errc::parse_error, "a step parameter is a value or a list of values, not a map"));
  return node.as<std::string>();
}

}  // namespace

Result<std::vector<StepSpec>> parse_steps(const ConfigNode& list) {
  auto items = list.elements();
  if (!items) return fail(list.error(Errc::parse_error, "processing must be a list of steps: [summary, {reconstruct: {method: mc}}]"));
  std::vector<StepSpec> out;
  for (const auto& item : *items) {
    StepSpec spec;
    spec.location = location_of(item);
    if (item.is_map()) {
      // {reconstruct: {method: gp3}}: one step with its parameters (an empty map or null: defaults).
      const auto keys = item.keys();
      if (keys.size() != 1) {
        return fail(item.error(Errc::parse_error, "a step with parameters is a map of one key: {reconstruct: {method: gp3}}"));
      }
      spec.name = keys.front();
      auto params = item.child(spec.name);
      if (!params) return fail(params.error());
      if (params->defined()) {
        if (!params->is_map()) {
          return fail(params->error(Errc::parse_error, fmt::format("the parameters of '{}' must be a map of key: value", spec.name)));
        }
        for (const auto& key : params->keys()) {
          auto param = params->child(key);
          if (!param) return fail(param.error());  // `key:` with no value
          auto text = param_text(*param);
          if (!text) return fail(text.error());
          spec.params.emplace_back(key, *text);
        }
      }
    } else {
      auto name = item.as<std::string>();
      if (!name) return fail(name.error());
      spec.name = *name;
    }
    out.push_back(std::move(spec));
  }
  return out;
}

}  // namespace lithoscan
