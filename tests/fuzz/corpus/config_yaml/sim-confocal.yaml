# SPDX-License-Identifier: GPL-3.0-or-later
# Simulated laser scanning confocal microscope (a Leica TCS SP5 II as paper 000 describes it), imaging a
# seeded procedural rock phantom. Every key is documented in docs/configuration.md.
name: Simulated confocal microscope
kind: confocal
devices:
  - {name: laser, role: laser_source, backend: sim-confocal, settings: {power_pct: 20}}
  - {name: objectives, role: objective_turret, backend: sim-confocal}
  - {name: scanner, role: scan_head, backend: sim-confocal}
  - {name: focus, role: focus_drive, backend: sim-confocal, settings: {speed_um_s: 1000, settle_ms: 5}}
  - {name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}
  - {name: reflection, role: detector, backend: sim-confocal, channel: reflection}
  - {name: transmission, role: detector, backend: sim-confocal, channel: transmission}
backends:
  sim-confocal:
    seed: 20240607
    time_scale: 1.0            # 1 = real instrument timing, 0 = as fast as possible
    focus_range_um: [-100, 800]
    phantom:
      size_um: [2400, 2400, 800]
      porosity: 0.12
      pore_radius_median_um: 14
      fractures_per_mm3: 12
    imaging:
      photons_pore: 30         # resin-filled pores at the surface, per voxel
      photons_matrix: 4        # mineral autofluorescence, per voxel
      attenuation_length_um: 150
      bleach_per_slice: 0.002
      vignetting: 0.25
    # faults: {disconnect_at_slice: 12, scan_timeout_at_slice: 5, stuck_focus_at_move: 3,
    #          corrupt_frame_at_slice: 7, extra_scan_ms: 0}
runs:
  # A slice whose scan times out or whose device disconnects is tried again (lithoscand).
  retry: {attempts: 3, backoff_ms: 200, backoff_factor: 2.0, max_backoff_ms: 5000}
  stop_on_failure: false     # lithoscand: after a failed run, go on with the queue
