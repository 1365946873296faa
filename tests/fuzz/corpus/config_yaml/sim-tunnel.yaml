# Simulated terrestrial laser scanner in a tunnel under construction (paper 001): a FARO Focus-like
# scanner at two stations in the issue's example design, with over/under-break, clutter and ground
# truth. `lithoscan scan --profile config/sim-tunnel.yaml --out DIR` runs the `scan:` plan below.
# Every key is documented in docs/hardware.md (back end) and docs/configuration.md (plan).
name: Simulated tunnel scanner
kind: laser_scanner
devices:
  - name: scanner
    role: laser_scanner
    backend: sim-laser-scanner
    settings: {h_step_deg: 0.3, v_step_deg: 0.3, v_min_deg: -60, v_max_deg: 90, range_noise_m: 0.003,
               points_per_second: 488000, sector_deg: 10, max_range_m: 120}
backends:
  sim-laser-scanner:
    seed: 2023
    time_scale: 0              # 1 = real instrument timing, 0 = as fast as possible
    dropout: {base: 0.001, min_strength: 0.003, range_half_m: 40}
    scene:
      type: tunnel
      design_file: designs/example-circular.yaml
      excavation: {smooth_rms_m: 0.04, smooth_wavelength_m: 3.0, blocks_per_100m2: 3, block_size_m: [0.4, 1.6],
                   block_depth_m: [0.04, 0.14], max_abs_m: 0.2, mean_m: 0.03}
      clutter: {scaffolding: 2, people: 3, vehicles: 1, stray_fraction: 0.002}
      openings:
        - {chainage_m: 26.0, angle_deg: 20, width_m: 2.0, height_m: 2.5, depth_m: 1.5}
      floor_roughness_m: 0.03
      face_offset_m: 0.6
      extend_start_m: 3.0
    # faults: {timeout_at_sector: 5, disconnect_at_sector: 7, extra_sector_ms: 0}
scan:
  kind: laser_scan
  stations:
    - {x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}    # chainage 8, 1.5 m above the floor
    - {x: 28.4621, y: 18.0153, z: 54.6419, heading_deg: 67.5}    # chainage 32
