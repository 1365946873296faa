# SPDX-License-Identifier: GPL-3.0-or-later
# A laser-scan plan for the simulated slope (config/sim-slope.yaml): the profile's two stations at 0.1
# degree steps, then the discontinuity traces and, after them, the sets (which assign those traces).
# `lithoscan scan --profile config/sim-slope.yaml --plan config/plans/demo-slope.yaml --out DIR`;
# DIR/results/sets/ holds sets.csv, stereonet.png and the rest (docs/sets.md).
kind: laser_scan
name: demo slope
settings: {h_step_deg: 0.1, v_step_deg: 0.1}
stations:
  - {x: 662605.7527, y: 5103295.4466, z: 517.6398, heading_deg: 80.2}
  - {x: 662614.6210, y: 5103293.9126, z: 517.6398, heading_deg: 100.0}
processing:
  - traces: {image_size: 2048}
  - sets
