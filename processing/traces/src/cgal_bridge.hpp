// SPDX-License-Identifier: GPL-3.0-or-later
// The only door to CGAL in the trace pipeline (cgal_bridge.cpp): CGAL's headers cost minutes and
// gigabytes per translation unit, so everything else passes plain vectors through here.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"

namespace lithoscan::processing::traces::detail {

// Delaunay triangulation of 2D points (CGAL Delaunay_triangulation_2, exact predicates): faces
// counter-clockwise as point indices. Duplicate points get no vertex of their own: `duplicate_of[i]` is
// the index of the point that represents point i (i itself when it is a vertex).
Result<std::vector<std::array<std::uint32_t, 3>>> delaunay_2d(const std::vector<Eigen::Vector2d>& points,
                                                               std::vector<std::uint32_t>& duplicate_of);

// Least squares conformal map (CGAL Surface_mesh_parameterization::LSCM_parameterizer_3) of a connected
// mesh with at least one border (indices compact: every vertex used). UV per vertex, unscaled.
Result<std::vector<Eigen::Vector2d>> lscm_cgal(const std::vector<Eigen::Vector3d>& vertices,
                                               const std::vector<std::array<std::uint32_t, 3>>& faces);

}  // namespace lithoscan::processing::traces::detail
