// SPDX-License-Identifier: GPL-3.0-or-later
// A small simulated confocal profile for tests, with optional faults and deadlines.
#pragma once

#include <string>

namespace lithoscan::test {

inline std::string sim_profile(const std::string& faults = "", double time_scale = 0.0, int scanner_timeout_ms = 5000,
                               int focus_timeout_ms = 5000, std::uint64_t seed = 77) {
  std::string p = R"(name: Test confocal
devices:
  - {name: laser, role: laser_source, backend: sim-confocal}
  - {name: objectives, role: objective_turret, backend: sim-confocal}
  - {name: scanner, role: scan_head, backend: sim-confocal, settings: {timeout_ms: )" +
                  std::to_string(scanner_timeout_ms) + R"(}}
  - {name: focus, role: focus_drive, backend: sim-confocal, settings: {timeout_ms: )" +
                  std::to_string(focus_timeout_ms) + R"(}}
  - {name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}
  - {name: reflection, role: detector, backend: sim-confocal, channel: reflection}
  - {name: transmission, role: detector, backend: sim-confocal, channel: transmission}
backends:
  sim-confocal:
    seed: )" + std::to_string(seed) + R"(
    time_scale: )" + std::to_string(time_scale) + R"(
    phantom: {size_um: [1000, 1000, 300]}
)";
  if (!faults.empty()) p += "    faults: {" + faults + "}\n";
  return p;
}

// `profile` (a sim_profile()) with a simulated xy stage device and its settings under sim-confocal
// (`stage_model`: "range_x_um: [-400, 400], ..., random_error_um: 5").
inline std::string with_stage(std::string profile, const std::string& stage_model) {
  const std::string devices = "devices:\n";
  profile.insert(profile.find(devices) + devices.size(), "  - {name: stage, role: xy_stage, backend: sim-confocal, settings: {settle_ms: 1}}\n");
  profile += "    stage: {" + stage_model + "}\n";
  return profile;
}

}  // namespace lithoscan::test
