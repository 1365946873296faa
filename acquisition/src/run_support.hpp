// SPDX-License-Identifier: GPL-3.0-or-later
// Pieces both engines (z-stack and laser scan) use for run folders: run ids, timing statistics and the
// device snapshot of run.json. Internal to the acquisition module.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <string>
#include <variant>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/hal/device.hpp"

namespace lithoscan::acquisition::detail {

inline double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

inline std::string new_run_id() {
  std::random_device rd;
  const std::uint64_t a = (static_cast<std::uint64_t>(rd()) << 32) ^ rd();
  return fmt::format("{:012x}", a & 0xFFFFFFFFFFFFULL);
}

// count, median, p99, max and mean of durations in seconds.
inline nlohmann::json timing_stats(std::vector<double> v) {
  if (v.empty()) return nlohmann::json{{"count", 0}};
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v[static_cast<std::size_t>(std::lround(p * static_cast<double>(v.size() - 1)))]; };
  double sum = 0;
  for (double x : v) sum += x;
  return nlohmann::json{{"count", v.size()}, {"median_s", q(0.5)}, {"p99_s", q(0.99)}, {"max_s", v.back()},
                        {"mean_s", sum / static_cast<double>(v.size())}};
}

// {name, role, backend, properties: {name: value}}
inline nlohmann::json device_json(const hal::Device& d) {
  nlohmann::json props = nlohmann::json::object();
  for (const auto& p : d.properties()) {
    std::visit([&](const auto& v) { props[p.spec.name] = v; }, p.value);
  }
  return {{"name", d.name()}, {"role", hal::role_name(d.role())}, {"backend", d.backend()}, {"properties", props}};
}

}  // namespace lithoscan::acquisition::detail
