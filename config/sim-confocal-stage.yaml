# SPDX-License-Identifier: GPL-3.0-or-later
# The simulated confocal microscope with an xy stage, for tile scans (config/plans/demo-tiles.yaml).
# The stage's error model decides where it really goes; a tile scan writes the true positions into
# truth.json. Every key is documented in docs/configuration.md.
name: Simulated confocal microscope with xy stage
kind: confocal
devices:
  - {name: laser, role: laser_source, backend: sim-confocal, settings: {power_pct: 20}}
  - {name: objectives, role: objective_turret, backend: sim-confocal}
  - {name: scanner, role: scan_head, backend: sim-confocal}
  - {name: focus, role: focus_drive, backend: sim-confocal, settings: {speed_um_s: 1000, settle_ms: 5}}
  - {name: stage, role: xy_stage, backend: sim-confocal, settings: {speed_um_s: 5000, settle_ms: 50}}
  - {name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}
  - {name: reflection, role: detector, backend: sim-confocal, channel: reflection}
  - {name: transmission, role: detector, backend: sim-confocal, channel: transmission}
backends:
  sim-confocal:
    seed: 20240607
    time_scale: 1.0
    focus_range_um: [-100, 800]
    phantom:
      size_um: [2400, 2400, 800]
    stage:
      range_x_um: [-1200, 1200]
      range_y_um: [-1200, 1200]
      repeatability_um: 0.5
      backlash_um: 2.0
      drift_um_per_h: 1.0
      random_error_um: 10.0
      surface_offset_um: 4.0          # the sample is not mounted quite level (the focus map finds it)
      surface_tilt_um_per_mm: [6.0, -3.0]
runs:
  retry: {attempts: 3, backoff_ms: 200, backoff_factor: 2.0, max_backoff_ms: 5000}
