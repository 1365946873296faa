// SPDX-License-Identifier: GPL-3.0-or-later
// A processing step as a plan, the API or the command line names it: the step's name and its parameters
// as written (`processing: [summary, {reconstruct: {method: gp3, tau: 2}}]`). Plain data in the
// vocabulary of every module: acquisition keeps it in its plans, the processing runner turns the
// parameters into the step's own parameter struct (and refuses the keys it does not know).
#pragma once

#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

class ConfigNode;

struct StepSpec {
  std::string name;
  // key -> value as text, in the order written; a list is its items joined by ',' and a boolean is
  // "true" or "false". Keys are the step's option names (`z_mean_max`, or `z-mean-max` as on the CLI).
  std::vector<std::pair<std::string, std::string>> params;
  std::string location;  // "plan.yaml:7" for messages; empty when the step did not come from a file

  [[nodiscard]] const std::string* param(std::string_view key) const {
    for (const auto& [k, v] : params) {
      if (k == key) return &v;
    }
    return nullptr;
  }
  void set(const std::string& key, std::string value) {
    for (auto& [k, v] : params) {
      if (k == key) {
        v = std::move(value);
        return;
      }
    }
    params.emplace_back(key, std::move(value));
  }
};

// The names of a list of steps, in order.
inline std::vector<std::string> step_names(const std::vector<StepSpec>& steps) {
  std::vector<std::string> out;
  out.reserve(steps.size());
  for (const auto& s : steps) out.push_back(s.name);
  return out;
}

// A `processing:` list: each item a step's name (its defaults) or a map of one key, the name, to the
// step's parameters. Errors name the file and line. The names are not checked here (the caller knows
// which steps it has).
Result<std::vector<StepSpec>> parse_steps(const ConfigNode& list);

}  // namespace lithoscan
