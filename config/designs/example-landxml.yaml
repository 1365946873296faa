# SPDX-License-Identifier: GPL-3.0-or-later
# A design whose axis is a LandXML alignment (example-landxml.xml: straight, clothoid, arc; grades and a
# crest curve), with a circular profile of radius 5 m cut 3 m below the axis. Chainage is the alignment's
# station (1000 at the start). Schema: docs/processing-tunnel.md, "Axis from LandXML".
units: m
allowable_error_m: 0.15
axis:
  type: landxml
  file: example-landxml.xml
  alignment: Tunnel
  origin: [2000.0, 1000.0, 350.0]   # subtracted from (easting, northing, elevation): the project frame
profile:
  type: circular
  radius_m: 5.0
  bottom_y_m: -3.0
  open_bottom: true
