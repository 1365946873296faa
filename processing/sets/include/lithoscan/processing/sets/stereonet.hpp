// SPDX-License-Identifier: GPL-3.0-or-later
// The figures of the sets analysis, drawn with formats::Canvas: the equal-area (Schmidt) lower-hemisphere
// stereonet of the facet poles with Fisher density contours, each set's mean great circle and label, and
// a legend; the rose diagram of trace strikes. The projection functions are exposed so that the tests
// can check known poles at known pixels.
//
// Threads: reentrant.
#pragma once

#include <numbers>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"
#include "lithoscan/formats/canvas.hpp"
#include "lithoscan/processing/sets/sets.hpp"

namespace lithoscan::processing::sets {

// Degrees to radians.
inline constexpr double kDeg = std::numbers::pi / 180.0;

// The net: a circle of `radius` pixels centred at (cx, cy), north up, east right.
struct NetGeometry {
  double cx = 400.0, cy = 400.0, radius = 340.0;
};

// Equal-area lower-hemisphere projection of a line (the direction is flipped downwards first): the point
// at r = R sqrt(2) sin(theta / 2) from the centre, theta the angle from straight down, towards the line's
// trend (x = east to the right, y = north up; pixel rows grow downwards).
Eigen::Vector2d project_line(const Eigen::Vector3d& direction, const NetGeometry& net);
// The pole of a plane of this dip / dip direction (trend = dip direction + 180, plunge = 90 - dip).
Eigen::Vector2d project_pole(double dip_deg, double dip_direction_deg, const NetGeometry& net);
// The inverse: the downward unit direction at a pixel, none outside the net.
std::optional<Eigen::Vector3d> unproject(const Eigen::Vector2d& pixel, const NetGeometry& net);

struct StereonetOptions {
  int size_px = 800;          // the net's square; the legend goes to the right
  double contour_bandwidth_deg = 8.0;
  std::string title = "EQUAL-AREA LOWER HEMISPHERE";
};
// The stereonet of `result` (its facets' poles, its sets).
formats::Canvas draw_stereonet(const SetsResult& result, const StereonetOptions& options = {});
// The rose of trace strikes (length-weighted, 10 deg petals); of facet strikes (area-weighted) when there
// are no traces, which the title says.
formats::Canvas draw_rose(const SetsResult& result, int size_px = 640);

}  // namespace lithoscan::processing::sets
