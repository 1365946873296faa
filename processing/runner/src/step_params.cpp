// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/runner/step_params.hpp"

#include <algorithm>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <fmt/ranges.h>

namespace lithoscan::processing {
namespace {

std::string dashed(std::string key) {
  std::replace(key.begin(), key.end(), '_', '-');
  return key;
}

bool listed(const std::vector<std::string>& names, const std::string& name) {
  return std::find(names.begin(), names.end(), name) != names.end();
}

}  // namespace

std::vector<std::string> step_param_names(const CLI::App& options, const std::vector<std::string>& file_only) {
  std::vector<std::string> out;
  for (const CLI::Option* opt : options.get_options()) {
    for (const auto& name : opt->get_lnames()) {
      if (name == "help" || listed(file_only, name)) continue;
      out.push_back(dashed(name));
    }
  }
  return out;
}

Result<void> parse_step_params(CLI::App& options, const StepSpec& spec, const std::vector<std::string>& file_only) {
  const std::string where = spec.location.empty() ? std::string() : spec.location + ": ";
  std::vector<std::string> args;
  for (const auto& [key, value] : spec.params) {
    const std::string name = dashed(key);
    const CLI::Option* opt = name == "help" || listed(file_only, name) ? nullptr : options.get_option_no_throw("--" + name);
    if (opt == nullptr) {
      const auto allowed = step_param_names(options, file_only);
      return fail(Errc::invalid_argument, "{}processing '{}': unknown parameter '{}' (allowed: {})", where, spec.name, key,
                  allowed.empty() ? std::string("none") : fmt::format("{}", fmt::join(allowed, ", ")));
    }
    if (opt->get_items_expected_max() == 0) {
      if (value != "true" && value != "false") {
        return fail(Errc::invalid_argument, "{}processing '{}': {}: expected true or false, got '{}'", where, spec.name, key, value);
      }
      args.push_back(fmt::format("--{}={}", name, value));
    } else {
      args.push_back("--" + name);
      args.push_back(value);
    }
  }
  std::reverse(args.begin(), args.end());  // CLI11 takes the arguments last first
  try {
    options.parse(args);
  } catch (const CLI::ParseError& e) {
    return fail(Errc::invalid_argument, "{}processing '{}': {}", where, spec.name, e.what());
  }
  return {};
}

}  // namespace lithoscan::processing
