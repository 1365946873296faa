// SPDX-License-Identifier: GPL-3.0-or-later
// Instrument: a profile's devices, built and initialised, with the confocal composite when the profile
// describes one. The CLI and the daemon open instruments through this, never through back-end classes.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/hal/laser_scanner.hpp"
#include "lithoscan/hal/microscope.hpp"
#include "lithoscan/hal/registry.hpp"

namespace lithoscan::acquisition {

struct Instrument {
  std::string name;       // the profile's name
  std::string source;     // where the profile came from (file path or "built-in")
  std::unique_ptr<hal::DeviceSet> devices;
  std::optional<hal::ConfocalMicroscope> microscope;  // when the devices make up a confocal
};

// Builds and initialises every device of `profile`. Profile errors name file, line and key.
Result<Instrument> open_instrument(const ConfigNode& profile, const hal::Registry& registry, bool initialize = true);

// The instrument's laser scanner: the one named `device`, or (empty) the first device with the
// laser_scanner role. Errors say what the instrument has. `lithoscan scan` and lithoscand use it.
Result<hal::LaserScanner*> find_laser_scanner(const Instrument& instrument, std::string_view device = {});

// What the profile's optional `runs` section says about unattended runs:
//   runs: {retry: {attempts: 3, backoff_ms: 200, backoff_factor: 2, max_backoff_ms: 10000}, stop_on_failure: false}
struct RunPolicy {
  RetryPolicy retry;              // device timeouts and disconnects while acquiring a slice
  bool stop_on_failure = false;   // daemon: hold the queue after a failed run instead of going on
};
Result<RunPolicy> parse_run_policy(const ConfigNode& profile);

// The built-in simulated confocal profile (config/sim-confocal.yaml, compiled in).
std::string_view builtin_sim_confocal_profile();

}  // namespace lithoscan::acquisition
