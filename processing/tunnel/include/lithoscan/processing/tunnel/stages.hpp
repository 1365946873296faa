// SPDX-License-Identifier: GPL-3.0-or-later
// The point stages of paper 001 as pure functions: the model filter (distance to the design computed
// directly), the improved voxel filter (per voxel the original point nearest the centroid) and the
// over/under-excavation colour ramp. TunnelConsumer (tunnel.hpp) chains them; tests and benchmarks call
// them one by one. Every function is re-entrant; the ones that take a `workers` count split their loop
// over that many threads with results independent of the split.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/geometry.hpp"
#include "lithoscan/models/tunnel_design.hpp"

namespace lithoscan::processing::tunnel {

// ---- Model filter ---------------------------------------------------------------------------------
// A point is kept when its chainage lies on the design (0 <= s <= length), its nearest profile point is
// on the design surface (not on an open bottom) and |deviation| <= threshold (the paper: 1.5 x the
// allowable error). pcl::ModelOutlierRemoval's cylinder cannot express a horseshoe and keeps everything
// without normals, so the distance is computed from the design itself.
enum class FilterReason : std::uint8_t { kept, outside_span, open_bottom, too_far_inside, too_far_outside };

struct ModelFilterCounts {
  std::uint64_t input = 0, kept = 0, outside_span = 0, open_bottom = 0, too_far_inside = 0, too_far_outside = 0;
  void add(const ModelFilterCounts& o);
};

struct LocatedPoint {
  float s = 0, u = 0, angle_deg = 0, deviation = 0, curvature = 0;
};

// Locates every point; `reasons[i]` says why point i is kept or dropped. `located[i]` is filled for
// every point (deviation is meaningful only where the reason is kept or too_far_*).
ModelFilterCounts model_filter(const TunnelDesign& design, std::span<const Eigen::Vector3d> points, double threshold_m,
                               std::vector<LocatedPoint>& located, std::vector<FilterReason>& reasons, unsigned workers = 0);

// ---- Improved voxel filter --------------------------------------------------------------------------
// The paper's steps 1-7: bounding box, voxel index h = hx + hy Dx + hz Dx Dy with hi = floor((xi - min)/r),
// group by h, centroid per voxel, keep the original point nearest to it. Dx = floor(lx / r) + 1 (the
// paper's floor alone would let the last layer of voxels wrap onto the next row).
enum class VoxelAnchor : std::uint8_t {
  bounding_box,  // the paper: voxels start at the cloud's minimum corner
  origin,        // pcl::VoxelGrid: voxels start at multiples of r from the coordinate origin
};

struct VoxelResult {
  std::vector<std::uint32_t> kept;  // indices into the input, one per occupied voxel, in voxel order
  std::uint64_t voxels = 0;
};

VoxelResult improved_voxel_filter(std::span<const Eigen::Vector3d> points, double leaf_m, VoxelAnchor anchor = VoxelAnchor::bounding_box);
// The same with the grid's minimum corner given (at most every point's coordinates): a chainage tile
// (tiler.hpp) passes the whole cloud's corner, so that its voxels, centroids and kept points are the
// untiled run's.
VoxelResult improved_voxel_filter(std::span<const Eigen::Vector3d> points, double leaf_m, VoxelAnchor anchor, const Eigen::Vector3d& lo);

// ---- Colour ramp -----------------------------------------------------------------------------------
// Under-excavation from blue (0,0,255) at the minimum to light blue (0,255,255) just below zero;
// over-excavation from yellow (255,255,0) at zero to red (255,0,0) at the maximum; zero is yellow.
// Values beyond the limits take the end colours.
struct ColourRamp {
  double min = -0.1;  // <= 0
  double max = 0.1;   // >= 0
  [[nodiscard]] Rgb operator()(double deviation) const noexcept;
};

enum class RampLimits : std::uint8_t { min_max, percentile };
// The ramp's limits from the data: the extremes (the paper) or the `low`/`high` percentiles, which an
// outlier cannot skew (the paper notes that construction stages missing from the design do).
ColourRamp ramp_limits(std::span<const float> deviations, RampLimits mode, double low_pct = 1.0, double high_pct = 99.0);

// Percentile (0..100) of values by nth_element on a copy; NaN when empty.
double percentile(std::vector<float> values, double pct);

}  // namespace lithoscan::processing::tunnel
