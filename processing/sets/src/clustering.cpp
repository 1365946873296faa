// SPDX-License-Identifier: GPL-3.0-or-later
// Sets: the facets' poles clustered on the sphere (kernel density peaks by mean shift, assignment by
// angle), Fisher statistics, and Palmstrom's block size.
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <numeric>

#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/sets/stereonet.hpp"

namespace lithoscan::processing::sets {
namespace {


double kappa_of(double bandwidth_deg) {
  const double b = bandwidth_deg * kDeg;
  return 1.0 / (b * b);
}

// One mean-shift run on the axial Fisher kernel from `x`.
Eigen::Vector3d shift(std::span<const Pole> poles, Eigen::Vector3d x, double kappa) {
  for (int it = 0; it < 100; ++it) {
    Eigen::Vector3d s = Eigen::Vector3d::Zero();
    for (const auto& p : poles) {
      const double c = x.dot(p.normal);
      s += p.weight * std::exp(kappa * (std::abs(c) - 1.0)) * (c < 0 ? Eigen::Vector3d(-p.normal) : p.normal);
    }
    if (s.norm() == 0) break;
    const Eigen::Vector3d y = s.normalized();
    const double moved = std::acos(std::clamp(y.dot(x), -1.0, 1.0));
    x = y;
    if (moved < 1e-5) break;
  }
  return x.z() < 0 ? Eigen::Vector3d(-x) : x;
}

// Nearest mean of each pole within max_angle (-1 otherwise).
std::vector<int> assign(std::span<const Pole> poles, const std::vector<Eigen::Vector3d>& means, double max_angle_deg) {
  std::vector<int> a(poles.size(), -1);
  for (std::size_t i = 0; i < poles.size(); ++i) {
    double best = max_angle_deg;
    for (std::size_t k = 0; k < means.size(); ++k) {
      const double ang = axial_angle_deg(poles[i].normal, means[k]);
      if (ang <= best) {
        best = ang;
        a[i] = static_cast<int>(k);
      }
    }
  }
  return a;
}

Eigen::Vector3d weighted_mean(std::span<const Pole> poles, const std::vector<int>& a, int k, const Eigen::Vector3d& fallback) {
  std::vector<Eigen::Vector3d> n;
  std::vector<double> w;
  for (std::size_t i = 0; i < poles.size(); ++i) {
    if (a[i] != k) continue;
    n.push_back(poles[i].normal);
    w.push_back(poles[i].weight);
  }
  return n.empty() ? fallback : mean_axis(n, w);
}

}  // namespace

Rgb set_colour(int set) {
  static constexpr Rgb kColours[] = {{228, 26, 28}, {55, 126, 184}, {77, 175, 74}, {152, 78, 163}, {255, 127, 0},
                                     {166, 86, 40}, {247, 129, 191}, {0, 160, 160}, {130, 130, 0}};
  if (set < 0) return {150, 150, 150};
  return kColours[static_cast<std::size_t>(set) % std::size(kColours)];
}

double pole_density(std::span<const Pole> poles, const Eigen::Vector3d& x, double kappa) {
  double f = 0.0;
  for (const auto& p : poles) f += p.weight * std::exp(kappa * (std::abs(x.dot(p.normal)) - 1.0));
  return f;
}

FisherStats fisher_stats(std::span<const Pole> poles) {
  FisherStats s;
  s.n = poles.size();
  if (poles.empty()) return s;
  std::vector<Eigen::Vector3d> n;
  std::vector<double> w;
  for (const auto& p : poles) {
    n.push_back(p.normal.normalized());
    w.push_back(p.weight);
  }
  s.mean = mean_axis(n, w);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero(), wsum = Eigen::Vector3d::Zero();
  double W = 0.0, W2 = 0.0;
  for (std::size_t i = 0; i < n.size(); ++i) {
    const Eigen::Vector3d v = n[i].dot(s.mean) < 0 ? Eigen::Vector3d(-n[i]) : n[i];
    sum += v;
    wsum += w[i] * v;
    W += w[i];
    W2 += w[i] * w[i];
  }
  const double N = static_cast<double>(s.n);
  s.resultant = sum.norm();
  // Fisher (1953): k = (N - 1) / (N - R); identical vectors have no finite estimate (reported as 1e9).
  constexpr double kCap = 1e9;
  s.k = s.n < 2 ? 0.0 : (N - s.resultant > (N - 1) / kCap ? (N - 1) / (N - s.resultant) : kCap);
  if (s.n >= 2 && s.resultant > 0) {
    const double c = 1.0 - (N - s.resultant) / s.resultant * (std::pow(20.0, 1.0 / (N - 1.0)) - 1.0);
    s.alpha95_deg = std::acos(std::clamp(c, -1.0, 1.0)) / kDeg;
  }
  if (W > 0 && s.n >= 2) {
    const double neff = W * W / W2;
    const double rbar = wsum.norm() / W;
    s.weighted_k = neff > 1 && rbar < 1 ? std::min(kCap, (neff - 1.0) / (neff * (1.0 - rbar))) : kCap;
  }
  return s;
}

Result<Clustering> cluster_poles(std::span<const Pole> poles, const ClusterParams& params) {
  if (params.sets < 0) return fail(Errc::invalid_argument, "--sets {} must not be negative", params.sets);
  if (params.sets > 0 && static_cast<std::size_t>(params.sets) > poles.size()) {
    return fail(Errc::invalid_argument, "--sets {} is more than the {} facets found", params.sets, poles.size());
  }
  if (!(params.bandwidth_deg > 0 && params.bandwidth_deg < 90)) {
    return fail(Errc::invalid_argument, "density bandwidth {} deg is out of range (0 to 90)", params.bandwidth_deg);
  }
  if (!(params.max_angle_deg > 0 && params.max_angle_deg <= 90)) {
    return fail(Errc::invalid_argument, "set angle {} deg is out of range (0 to 90)", params.max_angle_deg);
  }
  Clustering out;
  out.assignment.assign(poles.size(), -1);
  if (poles.empty()) return out;
  const double kappa = kappa_of(params.bandwidth_deg);
  // Mean shift from the heaviest poles (every set has heavy facets; the rest converge to the same peaks).
  std::vector<std::size_t> starts(poles.size());
  std::iota(starts.begin(), starts.end(), 0u);
  std::stable_sort(starts.begin(), starts.end(), [&](std::size_t a, std::size_t b) { return poles[a].weight > poles[b].weight; });
  if (starts.size() > 256) starts.resize(256);
  std::vector<std::pair<double, Eigen::Vector3d>> peaks;
  for (std::size_t s : starts) {
    const Eigen::Vector3d x = shift(poles, poles[s].normal.normalized(), kappa);
    const double f = pole_density(poles, x, kappa);
    bool merged = false;
    for (auto& p : peaks) {
      if (axial_angle_deg(p.second, x) < params.merge_deg) {
        if (f > p.first) p = {f, x};
        merged = true;
        break;
      }
    }
    if (!merged) peaks.emplace_back(f, x);
  }
  std::stable_sort(peaks.begin(), peaks.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
  for (const auto& p : peaks) {
    out.peaks.push_back(p.second);
    out.peak_density.push_back(p.first);
  }
  double total = 0.0;
  for (const auto& p : poles) total += p.weight;

  std::vector<Eigen::Vector3d> means;
  double max_angle = params.max_angle_deg;
  if (params.sets == 0) {
    for (const auto& p : peaks) means.push_back(p.second);
    // Drop peaks whose share of the weight is below min_share (weakest first, reassigning each time).
    while (!means.empty()) {
      const auto a = assign(poles, means, max_angle);
      std::vector<double> share(means.size(), 0.0);
      for (std::size_t i = 0; i < poles.size(); ++i)
        if (a[i] >= 0) share[static_cast<std::size_t>(a[i])] += poles[i].weight / total;
      std::size_t worst = 0;
      for (std::size_t k = 1; k < means.size(); ++k)
        if (share[k] < share[worst]) worst = k;
      if (share[worst] >= params.min_share) break;
      means.erase(means.begin() + static_cast<std::ptrdiff_t>(worst));
    }
  } else {
    const auto K = static_cast<std::size_t>(params.sets);
    for (std::size_t k = 0; k < std::min(K, peaks.size()); ++k) means.push_back(peaks[k].second);
    // Fewer peaks than asked for: farthest-first from the poles, by angle to the nearest mean.
    while (means.size() < K) {
      double best = -1.0;
      std::size_t arg = 0;
      for (std::size_t i = 0; i < poles.size(); ++i) {
        double d = 90.0;
        for (const auto& m : means) d = std::min(d, axial_angle_deg(poles[i].normal, m));
        if (d > best) {
          best = d;
          arg = i;
        }
      }
      Eigen::Vector3d m = poles[arg].normal.normalized();
      means.push_back(m.z() < 0 ? Eigen::Vector3d(-m) : m);
    }
    max_angle = 90.0;  // a forced number of sets takes every facet
  }
  // Refinement: assign by angle, recompute the area-weighted means.
  std::vector<int> a = assign(poles, means, max_angle);
  for (int it = 0; it < params.iterations; ++it) {
    for (std::size_t k = 0; k < means.size(); ++k) means[k] = weighted_mean(poles, a, static_cast<int>(k), means[k]);
    auto next = assign(poles, means, max_angle);
    if (next == a) break;
    a = std::move(next);
  }
  // Order the sets by their weight, largest first.
  std::vector<double> weight(means.size(), 0.0);
  for (std::size_t i = 0; i < poles.size(); ++i)
    if (a[i] >= 0) weight[static_cast<std::size_t>(a[i])] += poles[i].weight;
  std::vector<std::size_t> rank(means.size());
  std::iota(rank.begin(), rank.end(), 0u);
  std::stable_sort(rank.begin(), rank.end(), [&](std::size_t x, std::size_t y) { return weight[x] > weight[y]; });
  std::vector<int> new_index(means.size());
  for (std::size_t r = 0; r < rank.size(); ++r) {
    out.means.push_back(means[rank[r]]);
    new_index[rank[r]] = static_cast<int>(r);
  }
  for (std::size_t i = 0; i < poles.size(); ++i) out.assignment[i] = a[i] >= 0 ? new_index[static_cast<std::size_t>(a[i])] : -1;
  return out;
}

BlockSize block_size(std::span<const double> spacings_m, std::span<const Eigen::Vector3d> normals) {
  BlockSize b;
  std::vector<int> usable;
  for (std::size_t i = 0; i < spacings_m.size(); ++i) {
    if (spacings_m[i] > 0 && std::isfinite(spacings_m[i])) {
      b.jv_per_m3 += 1.0 / spacings_m[i];
      usable.push_back(static_cast<int>(i));
    }
  }
  if (usable.empty()) {
    b.method = "none";
    return b;
  }
  if (usable.size() >= 3) {
    std::stable_sort(usable.begin(), usable.end(), [&](int x, int y) { return spacings_m[static_cast<std::size_t>(x)] < spacings_m[static_cast<std::size_t>(y)]; });
    const auto i = static_cast<std::size_t>(usable[0]), j = static_cast<std::size_t>(usable[1]), k = static_cast<std::size_t>(usable[2]);
    auto sine = [&](std::size_t p, std::size_t q) { return normals[p].normalized().cross(normals[q].normalized()).norm(); };
    const double denom = sine(i, j) * sine(j, k) * sine(k, i);
    if (denom > 1e-6) {
      b.vb_m3 = spacings_m[i] * spacings_m[j] * spacings_m[k] / denom;
      b.method = "three sets";
      b.sets_used = {usable[0], usable[1], usable[2]};
      return b;
    }
  }
  // Fewer than three (independent) sets: Palmstrom's Vb = beta Jv^-3, beta = 36 for common blocks.
  b.beta = 36.0;
  b.vb_m3 = b.beta / std::pow(b.jv_per_m3, 3);
  b.method = "beta Jv^-3";
  return b;
}

}  // namespace lithoscan::processing::sets
