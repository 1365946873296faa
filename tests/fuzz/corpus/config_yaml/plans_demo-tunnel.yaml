# SPDX-License-Identifier: GPL-3.0-or-later
# The laser-scan demo plan for lithoscand (config/lithoscand-tunnel.yaml: the simulated tunnel scanner):
# the two stations of config/sim-tunnel.yaml at 0.5 degree steps (2 x 36 sectors), the deviation map
# built as the sectors are stored. `lithoscan submit config/plans/demo-tunnel.yaml`.
kind: laser_scan
name: demo tunnel
settings: {h_step_deg: 0.5, v_step_deg: 0.5}
stations:
  - {x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}    # chainage 8, 1.5 m above the floor
  - {x: 28.4621, y: 18.0153, z: 54.6419, heading_deg: 67.5}    # chainage 32
processing:
  - tunnel: {design: designs/example-circular.yaml}             # relative to the profile's folder (config/)
time_scale: 0
