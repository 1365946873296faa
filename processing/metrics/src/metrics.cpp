// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/metrics.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <unordered_map>

#include <Eigen/Geometry>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::metrics {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kInf = std::numeric_limits<double>::infinity();

// Surface area of an ellipsoid, Knud Thomsen's approximation (within about 1 %): for sizing samples only.
double ellipsoid_area(const Eigen::Vector3d& s) {
  constexpr double p = 1.6075;
  const double a = std::pow(s.x(), p), b = std::pow(s.y(), p), c = std::pow(s.z(), p);
  return 4.0 * kPi * std::pow((a * b + a * c + b * c) / 3.0, 1.0 / p);
}

// A uniform grid of items given by bounding boxes: offsets_/items_ in CSR form.
struct GridBuilder {
  Eigen::Vector3d origin;
  double cell;
  std::array<int, 3> dims;
  [[nodiscard]] std::array<int, 3> cell_of(const Eigen::Vector3d& p) const {
    std::array<int, 3> c{};
    for (int i = 0; i < 3; ++i) {
      c[static_cast<std::size_t>(i)] = std::clamp(static_cast<int>(std::floor((p[i] - origin[i]) / cell)), 0, dims[static_cast<std::size_t>(i)] - 1);
    }
    return c;
  }
  [[nodiscard]] std::size_t index(int x, int y, int z) const {
    return (static_cast<std::size_t>(z) * static_cast<std::size_t>(dims[1]) + static_cast<std::size_t>(y)) * static_cast<std::size_t>(dims[0]) +
           static_cast<std::size_t>(x);
  }
  [[nodiscard]] std::size_t cells() const { return static_cast<std::size_t>(dims[0]) * dims[1] * dims[2]; }
};

// Chooses a cell size >= `wanted` that keeps the grid to at most `max_cells` cells.
GridBuilder make_grid(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double wanted, double max_cells = 3.2e7) {
  GridBuilder g{lo, std::max(wanted, 1e-6), {1, 1, 1}};
  const Eigen::Vector3d span = (hi - lo).cwiseMax(Eigen::Vector3d::Constant(1e-9));
  while ((span / g.cell).array().ceil().prod() > max_cells) g.cell *= 1.25;
  for (int i = 0; i < 3; ++i) g.dims[static_cast<std::size_t>(i)] = std::max(1, static_cast<int>(std::ceil(span[i] / g.cell)));
  return g;
}

template <class BoxOf>
void fill_grid(const GridBuilder& g, std::size_t count, BoxOf&& box_of, std::vector<std::uint32_t>& offsets,
               std::vector<std::uint32_t>& items) {
  offsets.assign(g.cells() + 1, 0);
  auto for_cells = [&](std::size_t i, auto&& fn) {
    const auto [lo, hi] = box_of(i);
    const auto c0 = g.cell_of(lo), c1 = g.cell_of(hi);
    for (int z = c0[2]; z <= c1[2]; ++z)
      for (int y = c0[1]; y <= c1[1]; ++y)
        for (int x = c0[0]; x <= c1[0]; ++x) fn(g.index(x, y, z));
  };
  for (std::size_t i = 0; i < count; ++i) for_cells(i, [&](std::size_t c) { ++offsets[c + 1]; });
  std::partial_sum(offsets.begin(), offsets.end(), offsets.begin());
  items.resize(offsets.back());
  // Each cell's start is its cursor while filling (no copy of the offsets: up to 128 MB), so afterwards
  // offsets[c] is where cell c + 1 starts; shifted back by one, the starts again.
  for (std::size_t i = 0; i < count; ++i) for_cells(i, [&](std::size_t c) { items[offsets[c]++] = static_cast<std::uint32_t>(i); });
  std::copy_backward(offsets.begin(), offsets.end() - 2, offsets.end() - 1);
  offsets[0] = 0;
}

double weighted_quantile(std::vector<std::pair<double, double>>& dw, double q) {
  if (dw.empty()) return 0.0;
  std::sort(dw.begin(), dw.end());
  double total = 0;
  for (const auto& x : dw) total += x.second;
  double acc = 0;
  for (const auto& x : dw) {
    acc += x.second;
    if (acc >= q * total) return x.first;
  }
  return dw.back().first;
}

}  // namespace

double distance_to_ellipsoid(const Ellipsoid& e, const Eigen::Vector3d& p, Eigen::Vector3d* nearest) {
  // Local frame, first octant; the closest point is x_i = a_i^2 y_i / (t + a_i^2) with t the root of
  // F(t) = sum (a_i y_i / (t + a_i^2))^2 - 1, convex and decreasing on (-a_min^2, inf). Newton from a point
  // left of the root (F >= 0) converges monotonically.
  const Eigen::Vector3d q = e.axes.transpose() * (p - e.center);
  Eigen::Vector3d y, a = e.semi_axes;
  for (int i = 0; i < 3; ++i) y[i] = std::max(std::fabs(q[i]), 1e-10 * a[i]);
  int imin = 0;
  a.minCoeff(&imin);
  const double amin = a[imin];
  const bool outside = (q.array() / a.array()).square().sum() > 1.0;
  double t = -amin * amin + amin * y[imin];
  if (outside) t = std::max(t, 0.0);
  for (int it = 0; it < 60; ++it) {
    double f = -1.0, df = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double d = t + a[i] * a[i];
      const double r = a[i] * y[i] / d;
      f += r * r;
      df += -2.0 * r * r / d;
    }
    if (f <= 0.0 || df == 0.0) break;  // at the root (or a rounding step past it)
    const double step = f / df;         // negative: Newton moves right
    t -= step;
    if (std::fabs(step) <= 1e-15 * (std::fabs(t) + amin * amin)) break;
  }
  Eigen::Vector3d x;
  for (int i = 0; i < 3; ++i) x[i] = a[i] * a[i] * y[i] / (t + a[i] * a[i]);
  // Project onto the surface exactly (the last Newton step leaves it a hair off) and restore signs.
  const double k = std::sqrt((x.array() / a.array()).square().sum());
  if (k > 0.0) x /= k;
  for (int i = 0; i < 3; ++i) x[i] = std::copysign(x[i], q[i]);
  const Eigen::Vector3d world = e.center + e.axes * x;
  if (nearest) *nearest = world;
  return (world - p).norm();
}

Eigen::Vector3d closest_point_on_triangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                          const Eigen::Vector3d& c) {
  // Voronoi regions of the vertices, edges and face (Ericson, Real-Time Collision Detection, 5.1.5).
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) return a;
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0.0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) return a + (d1 / (d1 - d3)) * ab;
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0.0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) return a + (d2 / (d2 - d6)) * ac;
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  const double denom = va + vb + vc;
  if (denom == 0.0) return a;
  const double v = vb / denom, w = vc / denom;
  return a + ab * v + ac * w;
}

double SurfaceSamples::area() const { return std::accumulate(weights.begin(), weights.end(), 0.0); }

SurfaceSamples sample_truth_surface(const PoreModel& truth, double h) {
  SurfaceSamples out;
  const auto& ext = truth.extent_um;
  auto inside_extent = [&](const Eigen::Vector3d& p) {
    for (int i = 0; i < 3; ++i) {
      if (p[i] < 0.0 || p[i] > ext[static_cast<std::size_t>(i)]) return false;
    }
    return true;
  };
  const auto& E = truth.ellipsoids;
  std::vector<SurfaceSamples> per(E.size());
  parallel_for(0, E.size(), [&](std::size_t k) {
    const Ellipsoid& e = E[k];
    const double a = e.semi_axes.x(), b = e.semi_axes.y(), c = e.semi_axes.z();
    const int rings = std::max(4, static_cast<int>(std::ceil(kPi * e.semi_axes.maxCoeff() / h)));
    const double dtheta = kPi / rings;
    auto& s = per[k];
    for (int i = 0; i < rings; ++i) {
      const double th = (i + 0.5) * dtheta;
      const double st = std::sin(th), ct = std::cos(th);
      const int around = std::max(3, static_cast<int>(std::ceil(2.0 * kPi * std::max(a, b) * st / h)));
      const double dphi = 2.0 * kPi / around;
      for (int j = 0; j < around; ++j) {
        const double ph = (j + 0.5 * (1 + (i % 2))) * dphi;
        const double sp = std::sin(ph), cp = std::cos(ph);
        const Eigen::Vector3d local(a * st * cp, b * st * sp, c * ct);
        const Eigen::Vector3d d_th(a * ct * cp, b * ct * sp, -c * st);
        const Eigen::Vector3d d_ph(-a * st * sp, b * st * cp, 0.0);
        const double w = d_th.cross(d_ph).norm() * dtheta * dphi;
        const Eigen::Vector3d p = e.center + e.axes * local;
        if (!inside_extent(p)) continue;
        bool covered = false;
        for (auto o : truth.candidates(p)) {
          if (static_cast<std::size_t>(o) != k && E[static_cast<std::size_t>(o)].implicit(p) < 0.0) {
            covered = true;
            break;
          }
        }
        if (covered) continue;
        s.points.push_back(p);
        s.weights.push_back(static_cast<float>(w));
        s.ellipsoid.push_back(static_cast<std::int32_t>(k));
      }
    }
  });
  for (auto& s : per) {
    out.points.insert(out.points.end(), s.points.begin(), s.points.end());
    out.weights.insert(out.weights.end(), s.weights.begin(), s.weights.end());
    out.ellipsoid.insert(out.ellipsoid.end(), s.ellipsoid.begin(), s.ellipsoid.end());
  }
  return out;
}

TruthDistance::TruthDistance(const PoreModel& truth, const SurfaceSamples& samples) : truth_(truth), samples_(samples) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(kInf), hi = Eigen::Vector3d::Constant(-kInf);
  for (const auto& p : samples.points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  if (samples.points.empty()) lo = hi = Eigen::Vector3d::Zero();
  // About 4 samples a cell side.
  const double area = std::max(samples.area(), 1e-9);
  const double spacing = std::sqrt(area / std::max<double>(1.0, static_cast<double>(samples.points.size())));
  const auto g = make_grid(lo, hi, 4.0 * spacing);
  origin_ = g.origin;
  cell_ = g.cell;
  dims_ = g.dims;
  fill_grid(g, samples.points.size(), [&](std::size_t i) { return std::pair{samples.points[i], samples.points[i]}; }, offsets_, items_);
}

TruthDistance::Hit TruthDistance::query(const Eigen::Vector3d& p) const {
  Hit hit{kInf, -1};
  if (samples_.points.empty()) return hit;
  // Exact distances to the ellipsoids near p, where the closest point lies on the union's boundary. That
  // is the answer when it is within the index's padding (every ellipsoid that near is a candidate) and no
  // nearer candidate had its closest point inside another ellipsoid (the union's boundary may then pass
  // nearer, on a part of that ellipsoid or on another one).
  bool exact = true;
  auto try_ellipsoid = [&](std::int32_t k) {
    Eigen::Vector3d q;
    const double d = distance_to_ellipsoid(truth_.ellipsoids[static_cast<std::size_t>(k)], p, &q);
    if (d >= hit.distance) return;
    for (auto o : truth_.candidates(q)) {
      if (o != k && truth_.ellipsoids[static_cast<std::size_t>(o)].implicit(q) < -1e-9) {
        exact = false;
        return;
      }
    }
    hit.distance = d;
    hit.ellipsoid = k;
  };
  for (auto k : truth_.candidates(p)) try_ellipsoid(k);
  if (hit.ellipsoid >= 0 && exact && hit.distance <= truth_.index_padding()) return hit;
  // Otherwise the nearest surface sample too, by rings of cells outward until the ring is farther than
  // the best so far. (Taking the candidates' answer when it was not exact put model pieces inside a
  // cluster of overlapping pores hundreds of micrometres from the truth: the far side of a large one.)
  const GridBuilder g{origin_, cell_, dims_};
  const auto c = g.cell_of(p);
  double best2 = hit.ellipsoid >= 0 ? hit.distance * hit.distance : kInf;
  std::int64_t best_i = -1;
  const int max_ring = std::max({dims_[0], dims_[1], dims_[2]});
  for (int r = 0; r <= max_ring; ++r) {
    for (int z = c[2] - r; z <= c[2] + r; ++z) {
      if (z < 0 || z >= dims_[2]) continue;
      for (int y = c[1] - r; y <= c[1] + r; ++y) {
        if (y < 0 || y >= dims_[1]) continue;
        for (int x = c[0] - r; x <= c[0] + r; ++x) {
          if (x < 0 || x >= dims_[0]) continue;
          if (std::max({std::abs(x - c[0]), std::abs(y - c[1]), std::abs(z - c[2])}) != r) continue;
          const std::size_t cell = g.index(x, y, z);
          for (std::uint32_t k = offsets_[cell]; k < offsets_[cell + 1]; ++k) {
            const double d2 = (samples_.points[items_[k]] - p).squaredNorm();
            if (d2 < best2) {
              best2 = d2;
              best_i = items_[k];
            }
          }
        }
      }
    }
    // Cells of ring r + 1 are at least r * cell away (the point may sit anywhere in its own cell).
    if (best2 < kInf && std::sqrt(best2) <= r * cell_) break;
  }
  if (best_i < 0) return hit;  // no sample nearer than the candidates' answer
  hit.distance = std::sqrt(best2);
  hit.ellipsoid = samples_.ellipsoid[static_cast<std::size_t>(best_i)];
  try_ellipsoid(hit.ellipsoid);
  return hit;
}

MeshDistance::MeshDistance(const TriangleMesh& mesh, double cell_um) : mesh_(mesh) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(kInf), hi = Eigen::Vector3d::Constant(-kInf);
  for (const auto& v : mesh.vertices) {
    lo = lo.cwiseMin(v);
    hi = hi.cwiseMax(v);
  }
  if (mesh.vertices.empty()) lo = hi = Eigen::Vector3d::Zero();
  const auto g = make_grid(lo, hi, cell_um);
  origin_ = g.origin;
  cell_ = g.cell;
  dims_ = g.dims;
  fill_grid(
      g, mesh.faces.size(),
      [&](std::size_t i) {
        const auto& f = mesh.faces[i];
        const auto& a = mesh.vertices[f[0]];
        const auto& b = mesh.vertices[f[1]];
        const auto& c = mesh.vertices[f[2]];
        return std::pair{Eigen::Vector3d(a.cwiseMin(b).cwiseMin(c)), Eigen::Vector3d(a.cwiseMax(b).cwiseMax(c))};
      },
      offsets_, items_);
}

double MeshDistance::query(const Eigen::Vector3d& p, double radius) const {
  if (mesh_.faces.empty()) return kInf;
  const GridBuilder g{origin_, cell_, dims_};
  const Eigen::Vector3d r = Eigen::Vector3d::Constant(radius);
  // Outside the grid by more than the radius: nothing can be that near.
  for (int i = 0; i < 3; ++i) {
    if (p[i] + radius < origin_[i] || p[i] - radius > origin_[i] + dims_[static_cast<std::size_t>(i)] * cell_) return kInf;
  }
  const auto c0 = g.cell_of(p - r), c1 = g.cell_of(p + r);
  double best2 = radius * radius;
  bool found = false;
  for (int z = c0[2]; z <= c1[2]; ++z)
    for (int y = c0[1]; y <= c1[1]; ++y)
      for (int x = c0[0]; x <= c1[0]; ++x) {
        const std::size_t cell = g.index(x, y, z);
        for (std::uint32_t k = offsets_[cell]; k < offsets_[cell + 1]; ++k) {
          const auto& f = mesh_.faces[items_[k]];
          const Eigen::Vector3d q = closest_point_on_triangle(p, mesh_.vertices[f[0]], mesh_.vertices[f[1]], mesh_.vertices[f[2]]);
          const double d2 = (q - p).squaredNorm();
          if (d2 <= best2) {
            best2 = d2;
            found = true;
          }
        }
      }
  return found ? std::sqrt(best2) : kInf;
}

nlohmann::json Metrics::to_json() const {
  return {{"RA", ra},
          {"MC", mc},
          {"GE_um", ge_um},
          {"precision", precision},
          {"recall", recall},
          {"f_score", f_score},
          {"tau_um", tau_um},
          {"model_to_truth_um", {{"mean", mean_abs_um}, {"median", median_abs_um}, {"p95", p95_abs_um}, {"max", max_abs_um}}},
          {"truth_to_model_mean_um", truth_to_model_mean_um},
          {"recall_pores", recall_pores},
          {"recall_fractures", recall_fractures},
          {"truth_area_pores_um2", truth_area_pores_um2},
          {"truth_area_fractures_um2", truth_area_fractures_um2},
          {"truth_area_um2", truth_area_um2},
          {"model_area_um2", model_area_um2},
          {"samples", {{"model", model_samples}, {"truth", truth_samples}}},
          {"spacing_um", {{"model", spacing_model_um}, {"truth", spacing_truth_um}}},
          {"seconds", seconds},
          {"definitions",
           "RA = area-weighted mean over the model of max(0, 1 - |d| / D), d the distance to the true surface and D the "
           "equivalent radius of the true pore it is nearest (eq. 12); MC = share of the true surface area within tau of "
           "the model (eq. 13, = recall); GE = RMS of d over the model (eq. 15); precision = share of the model area within "
           "tau of the true surface; F = 2 P R / (P + R) (Tanks and Temples)"}};
}

Metrics evaluate(const TriangleMesh& model, const PoreModel& truth_in, const MetricsParams& params) {
  const auto started = std::chrono::steady_clock::now();
  Metrics m;
  m.tau_um = params.tau_um;
  // A private copy indexed with a padding: candidates(p) then lists every ellipsoid within 3 tau of p.
  PoreModel truth = truth_in;
  truth.build_index(3.0 * params.tau_um);
  std::unordered_map<std::int32_t, double> radius_of;
  for (const auto& c : truth.components) radius_of[c.id] = c.equivalent_radius_um;

  // Truth samples, spaced so that there are at most max_samples.
  double area_estimate = 0;
  for (const auto& e : truth.ellipsoids) area_estimate += ellipsoid_area(e.semi_axes);
  const double h0 = params.spacing_um > 0 ? params.spacing_um : params.tau_um / 2.0;
  const double ht = std::max(h0, std::sqrt(area_estimate / static_cast<double>(std::max<std::uint64_t>(params.max_samples, 1))));
  const SurfaceSamples truth_samples = sample_truth_surface(truth, ht);
  m.spacing_truth_um = ht;
  m.truth_samples = truth_samples.points.size();
  m.truth_area_um2 = truth_samples.area();

  // Model samples: a barycentric grid on each triangle fine enough for the spacing; every s-th face when
  // the mesh is larger than the sample budget.
  double model_area = 0;
  for (const auto& f : model.faces) {
    model_area += 0.5 * (model.vertices[f[1]] - model.vertices[f[0]]).cross(model.vertices[f[2]] - model.vertices[f[0]]).norm();
  }
  m.model_area_um2 = model_area;
  const double hm = std::max(params.spacing_um > 0 ? params.spacing_um : params.tau_um,
                             std::sqrt(model_area / static_cast<double>(std::max<std::uint64_t>(params.max_samples, 1))));
  m.spacing_model_um = hm;
  const std::size_t stride = std::max<std::size_t>(1, static_cast<std::size_t>(std::ceil(
                                                          static_cast<double>(model.faces.size()) / static_cast<double>(std::max<std::uint64_t>(params.max_samples, 1)))));
  std::vector<Eigen::Vector3d> mp;
  std::vector<double> mw;
  for (std::size_t fi = 0; fi < model.faces.size(); fi += stride) {
    const auto& f = model.faces[fi];
    const auto& a = model.vertices[f[0]];
    const auto& b = model.vertices[f[1]];
    const auto& c = model.vertices[f[2]];
    const double area = 0.5 * (b - a).cross(c - a).norm();
    if (!(area > 0)) continue;
    const double longest = std::max({(b - a).norm(), (c - b).norm(), (a - c).norm()});
    // One sample per spacing-sized piece (a marching-cubes triangle is about one).
    const int k = std::clamp(static_cast<int>(std::ceil(longest / (2.0 * hm))), 1, 16);
    const double w = area / (k * k) * static_cast<double>(stride);
    for (int i = 0; i < k; ++i) {
      for (int j = 0; i + j < k; ++j) {
        const double u = (i + 1.0 / 3.0) / k, v = (j + 1.0 / 3.0) / k;
        mp.push_back(a + u * (b - a) + v * (c - a));
        mw.push_back(w);
        if (i + j + 1 < k) {
          const double u2 = (i + 2.0 / 3.0) / k, v2 = (j + 2.0 / 3.0) / k;
          mp.push_back(a + u2 * (b - a) + v2 * (c - a));
          mw.push_back(w);
        }
      }
    }
  }
  m.model_samples = mp.size();

  // Model -> truth.
  const TruthDistance to_truth(truth, truth_samples);
  std::vector<double> d_model(mp.size());
  std::vector<std::int32_t> e_model(mp.size());
  parallel_for(0, mp.size(), [&](std::size_t i) {
    const auto hit = to_truth.query(mp[i]);
    d_model[i] = hit.distance;
    e_model[i] = hit.ellipsoid;
  });
  double wsum = 0, within = 0, ra = 0, sq = 0, abs_sum = 0;
  std::vector<std::pair<double, double>> dw;
  dw.reserve(mp.size());
  for (std::size_t i = 0; i < mp.size(); ++i) {
    const double d = d_model[i], w = mw[i];
    if (!std::isfinite(d)) continue;
    wsum += w;
    within += d <= params.tau_um ? w : 0.0;
    if (params.keep_errors && d > params.tau_um) m.model_far.push_back(mp[i]);
    double radius = 0.0;
    if (e_model[i] >= 0) {
      auto it = radius_of.find(truth.ellipsoids[static_cast<std::size_t>(e_model[i])].component);
      if (it != radius_of.end()) radius = it->second;
    }
    ra += radius > 0 ? w * std::max(0.0, 1.0 - d / radius) : 0.0;
    sq += w * d * d;
    abs_sum += w * d;
    m.max_abs_um = std::max(m.max_abs_um, d);
    dw.emplace_back(d, w);
  }
  if (wsum > 0) {
    m.precision = within / wsum;
    m.ra = ra / wsum;
    m.ge_um = std::sqrt(sq / wsum);
    m.mean_abs_um = abs_sum / wsum;
    m.median_abs_um = weighted_quantile(dw, 0.5);
    m.p95_abs_um = weighted_quantile(dw, 0.95);
  }

  // Truth -> model.
  double mean_edge = 0;
  for (std::size_t fi = 0; fi < model.faces.size(); fi += std::max<std::size_t>(1, model.faces.size() / 10000)) {
    const auto& f = model.faces[fi];
    mean_edge += (model.vertices[f[1]] - model.vertices[f[0]]).norm();
  }
  mean_edge /= std::max<std::size_t>(1, std::min<std::size_t>(model.faces.size(), 10000));
  const MeshDistance to_model(model, std::max(2.0 * params.tau_um, 2.0 * mean_edge));
  std::vector<double> d_truth(truth_samples.points.size());
  const double search = 4.0 * params.tau_um;
  parallel_for(0, d_truth.size(), [&](std::size_t i) { d_truth[i] = to_model.query(truth_samples.points[i], search); });
  double tw = 0, tin = 0, tnear = 0, tnear_w = 0;
  std::array<double, 2> kind_w{0, 0}, kind_in{0, 0};
  for (std::size_t i = 0; i < d_truth.size(); ++i) {
    const double w = truth_samples.weights[i];
    tw += w;
    const std::size_t kind = truth.ellipsoids[static_cast<std::size_t>(truth_samples.ellipsoid[i])].kind == PoreKind::fracture ? 1 : 0;
    kind_w[kind] += w;
    if (d_truth[i] <= params.tau_um) {
      tin += w;
      kind_in[kind] += w;
    } else if (params.keep_errors) {
      m.truth_missed.push_back(truth_samples.points[i]);
    }
    if (std::isfinite(d_truth[i])) {
      tnear += w * d_truth[i];
      tnear_w += w;
    }
  }
  m.recall = tw > 0 ? tin / tw : 0.0;
  m.recall_pores = kind_w[0] > 0 ? kind_in[0] / kind_w[0] : 0.0;
  m.recall_fractures = kind_w[1] > 0 ? kind_in[1] / kind_w[1] : 0.0;
  m.truth_area_pores_um2 = kind_w[0];
  m.truth_area_fractures_um2 = kind_w[1];
  m.mc = m.recall;
  m.truth_to_model_mean_um = tnear_w > 0 ? tnear / tnear_w : 0.0;
  m.f_score = m.precision + m.recall > 0 ? 2.0 * m.precision * m.recall / (m.precision + m.recall) : 0.0;
  m.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return m;
}

}  // namespace lithoscan::processing::metrics
