# The design of the issue's example: a straight 40.2 m section with a circular profile of radius 5 m, cut
# 3 m below the axis, open at the bottom (the floor is not part of the design). Schema:
# docs/processing-tunnel.md.
units: m
allowable_error_m: 0.150
axis:
  type: straight
  start: [16.2366, -11.5335, 56.5541]
  end: [31.6181, 25.6433, 56.0357]
  up: [0.0, 0.0, 1.0]
profile:
  type: circular          # circle x^2 + y^2 = radius_m^2, only where y >= bottom_y_m
  radius_m: 5.0
  bottom_y_m: -3.0
  open_bottom: true
