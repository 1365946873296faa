# Simulated terrestrial laser scanner in front of a rock slope (paper 002): a face of planar facets from
# three discontinuity sets meeting in ridges and valleys, mottled and shaded rock colour, thin colour-only
# traces across flat facets, scanned from two stations with range noise. The face is georeferenced
# (UTM-like coordinates, ~662610 E, 5103320 N) like real surveys.
# `lithoscan scan --profile config/sim-slope.yaml --out DIR` runs the `scan:` plan below; then
# `lithoscan traces DIR/scan.ply --out DIR/traces`. DIR/truth-traces.csv holds the true traces.
# Every key is documented in docs/hardware.md (back end), docs/configuration.md (plan) and
# docs/processing-traces.md (the slope scene).
name: Simulated slope scanner
kind: laser_scanner
devices:
  - name: scanner
    role: laser_scanner
    backend: sim-laser-scanner
    # 0.05 deg is ~2.5 cm between points at 28 m (about 0.5 M points over both stations, a few seconds);
    # 0.02 deg gives ~1 cm (about 3 M points).
    settings: {h_step_deg: 0.05, v_step_deg: 0.05, h_fov_deg: 54, v_min_deg: -7, v_max_deg: 15, range_noise_m: 0.003,
               points_per_second: 488000, sector_deg: 5, max_range_m: 120}
backends:
  sim-laser-scanner:
    seed: 2019
    time_scale: 0              # 1 = real instrument timing, 0 = as fast as possible
    dropout: {base: 0.001, min_strength: 0.003, range_half_m: 60}
    scene:
      type: slope
      centre_m: [662610.0, 5103320.0, 520.0]
      width_m: 20
      height_m: 10
      facing_deg: 180          # the face looks south; the sets' poles are flipped to this side
      sets:
        - {dip_deg: 75, dip_direction_deg: 150, scatter_deg: 4}
        - {dip_deg: 70, dip_direction_deg: 235, scatter_deg: 4}
        - {dip_deg: 35, dip_direction_deg: 185, scatter_deg: 4}
      block_size_m: 3.0
      relief_m: 0.3
      rock_colour: [150, 134, 116]
      mottle: 0.16
      facet_tint: 0.05
      sun_azimuth_deg: 200
      sun_elevation_deg: 35
      ambient: 0.45
      colour_traces: 14
      trace_width_m: 0.03      # an open joint as the scanner's camera sees it: a few points wide
      trace_min_length_m: 0.6
      trace_max_length_m: 2.2
      trace_darkness: 0.45
scan:
  kind: laser_scan
  stations:
    # 22 m in front of the face's foot, 1.7 m up, looking at its centre (headings: degrees from +x, east)
    - {x: 662605.7527, y: 5103295.4466, z: 517.6398, heading_deg: 80.2}
    - {x: 662614.6210, y: 5103293.9126, z: 517.6398, heading_deg: 100.0}
