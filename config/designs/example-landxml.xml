<?xml version="1.0" encoding="UTF-8"?>
<!-- SPDX-License-Identifier: GPL-3.0-or-later -->
<!-- An example tunnel axis as LandXML 1.2 (docs/processing-tunnel.md, "Axis from LandXML"): 20 m of straight,
     a 40 m clothoid into a 150 m left-hand curve and 20 m of that curve, in a local site grid; a +1.2 % grade
     into a crest curve of 30 m and -0.8 % after it. Used by config/designs/example-landxml.yaml. -->
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
  <Units><Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="decimal degrees"/></Units>
  <Alignments name="example">
    <Alignment name="Tunnel" staStart="1000" length="80.0000">
      <CoordGeom>
        <Line length="20.0000"><Start>1000.0000 2000.0000</Start><End>1017.3205 2010.0000</End></Line>
        <Spiral length="40.0000" radiusStart="INF" radiusEnd="150.0000" rot="ccw" spiType="clothoid"><Start>1017.3205 2010.0000</Start><PI>1034.6410 2020.0000</PI><End>1052.7878 2028.4268</End></Spiral>
        <Curve rot="ccw" radius="150.0000" length="20.0000"><Start>1052.7878 2028.4268</Start><Center>1109.8528 1889.7056</Center><End>1071.7357 2034.7817</End></Curve>
      </CoordGeom>
      <Profile name="Tunnel">
        <ProfAlign name="FG">
          <PVI>1000 350.000</PVI>
          <ParaCurve length="30">1040 350.480</ParaCurve>
          <PVI>1080.0000 350.1600</PVI>
        </ProfAlign>
      </Profile>
    </Alignment>
  </Alignments>
</LandXML>
