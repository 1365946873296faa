// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/stages.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <tuple>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::tunnel {

void ModelFilterCounts::add(const ModelFilterCounts& o) {
  input += o.input;
  kept += o.kept;
  outside_span += o.outside_span;
  open_bottom += o.open_bottom;
  too_far_inside += o.too_far_inside;
  too_far_outside += o.too_far_outside;
}

ModelFilterCounts model_filter(const TunnelDesign& design, std::span<const Eigen::Vector3d> points, double threshold_m,
                               std::vector<LocatedPoint>& located, std::vector<FilterReason>& reasons, unsigned workers) {
  const std::size_t n = points.size();
  located.assign(n, LocatedPoint{});
  reasons.assign(n, FilterReason::kept);
  const auto& curve = design.profile.design();
  const double length = design.length();
  const bool open = design.profile.open_bottom() && design.profile.bottom_y().has_value();
  const double bottom = open ? *design.profile.bottom_y() : -std::numeric_limits<double>::max();
  const std::size_t block = 4096;
  const std::size_t blocks = (n + block - 1) / block;
  parallel_for(
      0, blocks,
      [&](std::size_t b) {
        const std::size_t end = std::min(n, (b + 1) * block);
        for (std::size_t i = b * block; i < end; ++i) {
          const auto loc = design.axis.local(points[i]);
          LocatedPoint& lp = located[i];
          lp.s = static_cast<float>(loc.s);
          if (loc.s < 0.0 || loc.s > length) {
            reasons[i] = FilterReason::outside_span;
            continue;
          }
          const Eigen::Vector2d q(loc.x, loc.y);
          const auto bound = curve.signed_lower_bound(q);
          if (bound.side < 0 && bound.distance > threshold_m) {
            // Far inside (clutter): no exact nearest point needed (its deviation is a lower bound).
            // Points far outside get the exact one: they are the evidence of openings in the wall.
            lp.deviation = static_cast<float>(bound.side * bound.distance);
            reasons[i] = bound.side > 0 ? FilterReason::too_far_outside : FilterReason::too_far_inside;
            if (open && loc.y < bottom) reasons[i] = FilterReason::open_bottom;
            continue;
          }
          const ProfileHit hit = curve.nearest(q);
          lp.deviation = static_cast<float>(hit.distance);
          lp.u = static_cast<float>(hit.u);
          lp.angle_deg = static_cast<float>(profile_angle_deg(hit.foot));
          lp.curvature = static_cast<float>(hit.curvature);
          if (open && hit.foot.y() <= bottom + 1e-9) reasons[i] = FilterReason::open_bottom;
          else if (hit.distance > threshold_m) reasons[i] = FilterReason::too_far_outside;
          else if (hit.distance < -threshold_m) reasons[i] = FilterReason::too_far_inside;
        }
      },
      workers == 0 ? default_worker_count() : workers);
  ModelFilterCounts c;
  c.input = n;
  for (auto r : reasons) {
    switch (r) {
      case FilterReason::kept: ++c.kept; break;
      case FilterReason::outside_span: ++c.outside_span; break;
      case FilterReason::open_bottom: ++c.open_bottom; break;
      case FilterReason::too_far_inside: ++c.too_far_inside; break;
      case FilterReason::too_far_outside: ++c.too_far_outside; break;
    }
  }
  return c;
}

namespace {

// LSD radix sort of (key, index) pairs on the low `bits` bits of the key, 16 bits a pass.
void radix_sort(std::vector<std::pair<std::uint64_t, std::uint32_t>>& v, int bits) {
  std::vector<std::pair<std::uint64_t, std::uint32_t>> tmp(v.size());
  std::vector<std::uint32_t> count(1 << 16);
  for (int shift = 0; shift < bits; shift += 16) {
    std::fill(count.begin(), count.end(), 0);
    for (const auto& e : v) ++count[(e.first >> shift) & 0xFFFF];
    std::uint32_t sum = 0;
    for (auto& c : count) {
      const std::uint32_t t = c;
      c = sum;
      sum += t;
    }
    for (const auto& e : v) tmp[count[(e.first >> shift) & 0xFFFF]++] = e;
    v.swap(tmp);
  }
}

}  // namespace

VoxelResult improved_voxel_filter(std::span<const Eigen::Vector3d> points, double leaf, VoxelAnchor anchor) {
  if (points.empty()) return {};
  Eigen::Vector3d lo = points[0];
  for (const auto& p : points) lo = lo.cwiseMin(p);
  return improved_voxel_filter(points, leaf, anchor, lo);
}

VoxelResult improved_voxel_filter(std::span<const Eigen::Vector3d> points, double leaf, VoxelAnchor anchor, const Eigen::Vector3d& lo) {
  VoxelResult out;
  const std::size_t n = points.size();
  if (n == 0 || !(leaf > 0.0)) return out;
  // 1-4: bounding box (its minimum corner given) and grid size.
  Eigen::Vector3d hi = lo;
  for (const auto& p : points) hi = hi.cwiseMax(p);
  Eigen::Vector3d origin = lo;
  if (anchor == VoxelAnchor::origin) origin = (lo / leaf).array().floor().matrix() * leaf;
  const Eigen::Vector3d extent = hi - origin;
  std::array<std::uint64_t, 3> dims{};
  double cells = 1.0;
  for (int a = 0; a < 3; ++a) {
    dims[static_cast<std::size_t>(a)] =
        anchor == VoxelAnchor::origin ? static_cast<std::uint64_t>(std::floor(hi[a] / leaf) - std::floor(lo[a] / leaf)) + 1
                                      : static_cast<std::uint64_t>(std::floor(extent[a] / leaf)) + 1;
    cells *= static_cast<double>(dims[static_cast<std::size_t>(a)]);
  }
  // 5: the voxel index of every point (relative to the origin, so georeferenced clouds keep precision).
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keys(n);
  const double inv = 1.0 / leaf;
  const Eigen::Vector3d first_cell = (lo * inv).array().floor().matrix();
  auto cell_of = [&](const Eigen::Vector3d& p, int a) {
    // Anchored at the origin, index as pcl::VoxelGrid does: floor(p / r) - floor(min / r).
    const double f = anchor == VoxelAnchor::origin ? std::floor(p[a] * inv) - first_cell[a] : std::floor((p[a] - origin[a]) / leaf);
    const auto c = static_cast<std::uint64_t>(std::max(0.0, f));
    return std::min(c, dims[static_cast<std::size_t>(a)] - 1);
  };
  if (cells < 1.8e19) {
    for (std::size_t i = 0; i < n; ++i) {
      const auto& p = points[i];
      keys[i] = {cell_of(p, 0) + cell_of(p, 1) * dims[0] + cell_of(p, 2) * dims[0] * dims[1], static_cast<std::uint32_t>(i)};
    }
    int bits = 0;
    while (bits < 64 && (std::uint64_t{1} << bits) < static_cast<std::uint64_t>(cells)) ++bits;
    radix_sort(keys, std::max(16, (bits + 15) / 16 * 16));
  } else {
    // A grid too large for one 64-bit index: sort by the three indices instead.
    std::vector<std::array<std::uint64_t, 3>> idx(n);
    for (std::size_t i = 0; i < n; ++i) idx[i] = {cell_of(points[i], 2), cell_of(points[i], 1), cell_of(points[i], 0)};
    std::vector<std::uint32_t> order(n);
    for (std::size_t i = 0; i < n; ++i) order[i] = static_cast<std::uint32_t>(i);
    std::sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) { return idx[a] < idx[b]; });
    std::uint64_t run = 0;
    for (std::size_t k = 0; k < n; ++k) {
      if (k > 0 && idx[order[k]] != idx[order[k - 1]]) ++run;
      keys[k] = {run, order[k]};
    }
  }
  // 6-7: per voxel the centroid, then the original point nearest to it.
  out.kept.reserve(n / 4 + 1);
  for (std::size_t b = 0; b < n;) {
    std::size_t e = b + 1;
    while (e < n && keys[e].first == keys[b].first) ++e;
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (std::size_t k = b; k < e; ++k) c += points[keys[k].second] - origin;
    c /= static_cast<double>(e - b);
    std::uint32_t best = keys[b].second;
    double best_d2 = std::numeric_limits<double>::max();
    for (std::size_t k = b; k < e; ++k) {
      const double d2 = (points[keys[k].second] - origin - c).squaredNorm();
      if (d2 < best_d2 || (d2 == best_d2 && keys[k].second < best)) {
        best_d2 = d2;
        best = keys[k].second;
      }
    }
    out.kept.push_back(best);
    ++out.voxels;
    b = e;
  }
  return out;
}

Rgb ColourRamp::operator()(double d) const noexcept {
  if (!std::isfinite(d)) return Rgb{128, 128, 128};
  if (d < 0.0) {
    // Blue (0,0,255) at min to light blue (0,255,255) just below zero.
    const double t = min < 0.0 ? std::clamp(d / min, 0.0, 1.0) : 0.0;  // 1 at min, 0 at zero
    return Rgb{0, static_cast<std::uint8_t>(std::lround(255.0 * (1.0 - t))), 255};
  }
  // Yellow (255,255,0) at zero to red (255,0,0) at max.
  const double t = max > 0.0 ? std::clamp(d / max, 0.0, 1.0) : 0.0;
  return Rgb{255, static_cast<std::uint8_t>(std::lround(255.0 * (1.0 - t))), 0};
}

double percentile(std::vector<float> values, double pct) {
  std::erase_if(values, [](float v) { return !std::isfinite(v); });
  if (values.empty()) return std::numeric_limits<double>::quiet_NaN();
  const double pos = std::clamp(pct, 0.0, 100.0) / 100.0 * static_cast<double>(values.size() - 1);
  const auto k = static_cast<std::size_t>(std::floor(pos));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  const double a = static_cast<double>(values[k]);
  if (k + 1 >= values.size()) return a;
  const double b = static_cast<double>(*std::min_element(values.begin() + static_cast<std::ptrdiff_t>(k) + 1, values.end()));
  return a + (pos - static_cast<double>(k)) * (b - a);
}

ColourRamp ramp_limits(std::span<const float> deviations, RampLimits mode, double low_pct, double high_pct) {
  ColourRamp r{0.0, 0.0};
  if (deviations.empty()) return r;
  if (mode == RampLimits::min_max) {
    for (float v : deviations) {
      if (!std::isfinite(v)) continue;
      r.min = std::min(r.min, static_cast<double>(v));
      r.max = std::max(r.max, static_cast<double>(v));
    }
    return r;
  }
  std::vector<float> v(deviations.begin(), deviations.end());
  r.min = std::min(0.0, percentile(v, low_pct));
  r.max = std::max(0.0, percentile(std::move(v), high_pct));
  return r;
}

}  // namespace lithoscan::processing::tunnel
