# SPDX-License-Identifier: GPL-3.0-or-later
# The design of the tunnel that lithoscan-vlp16-sim fires into, in the project frame of
# config/tunnel-vlp16.yaml (sensor at 0,0,1.2, heading 0: the tunnel axis along +x through the sensor):
# a 3 m lining around the sensor's axis and a flat invert 1.6 m below it. Use it to try the lidar
# path end to end without a sensor:
#   lithoscan scan --profile config/tunnel-vlp16.yaml --out run --tunnel config/designs/vlp16-sim-tunnel.yaml &
#   lithoscan-vlp16-sim --port 2368 --seconds 3
units: m
allowable_error_m: 0.05
axis:
  type: straight
  start: [-30.0, 0.0, 1.2]
  end: [30.0, 0.0, 1.2]
  up: [0.0, 0.0, 1.0]
profile:
  type: circular
  radius_m: 3.0
  bottom_y_m: -1.5          # the invert (floor) at -1.6 is not design surface: the open bottom drops it
  open_bottom: true
