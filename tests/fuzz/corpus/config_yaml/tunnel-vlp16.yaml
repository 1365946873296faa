# SPDX-License-Identifier: GPL-3.0-or-later
# A tunnel lidar: a Velodyne VLP-16 on the udp-lidar back end (data packets on UDP port 2368). Every
# key is in docs/hardware.md. Without a sensor, send simulated packets to it:
#   lithoscan-vlp16-sim --port 2368 --seconds 10
# and, with the design of the simulated tunnel, process it live:
#   lithoscan scan --profile config/tunnel-vlp16.yaml --out run --tunnel config/designs/vlp16-sim-tunnel.yaml
name: Tunnel lidar (Velodyne VLP-16)
kind: laser_scan
devices:
  - name: lidar
    role: laser_scanner
    backend: udp-lidar
    settings:
      bind_address: 0.0.0.0      # where the sensor's packets arrive (it sends to 255.255.255.255 or this host)
      port: 2368
      sector_deg: 30
      revolutions: 10            # one scan = 10 turns (1 s at 600 rpm)
      min_range_m: 0.5
      max_range_m: 100
      reorder_window: 16
      timeout_ms: 2000
      station_x_m: 0.0           # the sensor's pose in the project frame
      station_y_m: 0.0
      station_z_m: 1.2
      heading_deg: 0.0           # azimuth 0 along the project's +x (the tunnel axis)
scan:                        # the default plan of `lithoscan scan`: one station at the sensor's pose
  kind: laser_scan
  stations:
    - {x: 0.0, y: 0.0, z: 1.2, heading_deg: 0.0}
