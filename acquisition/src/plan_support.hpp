// SPDX-License-Identifier: GPL-3.0-or-later
// What the z-stack and the laser-scan plan parsers share. Internal to the acquisition module.
#pragma once

#include <string>

#include <fmt/format.h>

#include "lithoscan/core/config.hpp"

namespace lithoscan::acquisition::detail {

// "plan.yaml:4": where a key of a plan was given, for the instrument's range errors.
inline std::string location_of(const ConfigNode& node) {
  const int line = node.line();
  return line > 0 ? fmt::format("{}:{}", node.source(), line) : node.source();
}

}  // namespace lithoscan::acquisition::detail
