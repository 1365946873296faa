// SPDX-License-Identifier: GPL-3.0-or-later
// Two laser-scanner back ends (hal::LaserScanner), registered by name for instrument profiles:
//  - "sim-laser-scanner": casts one ray per angular step from the station into a ScanScene (the profile's
//    `backends: sim-laser-scanner: scene:`), with range noise, intensity from reflectance, incidence and
//    range, dropped returns, sector-by-sector delivery at the instrument's point rate times a time scale
//    (1 = real, 0 = as fast as possible) and fault injection; it exports per-point and scene ground truth.
//  - "replay": plays a recorded cloud file (any format formats/point_cloud_io.hpp reads) as if it were
//    being scanned, sector by sector in azimuth about the station.
// Keys and properties: docs/hardware.md.
#pragma once

#include "lithoscan/hal/registry.hpp"

namespace lithoscan::backends {

void register_sim_laser_scanner(hal::Registry& registry);
void register_replay_scanner(hal::Registry& registry);

}  // namespace lithoscan::backends
