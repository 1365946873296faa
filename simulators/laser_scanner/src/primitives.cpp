// SPDX-License-Identifier: GPL-3.0-or-later
// Ray intersections of the clutter primitives (boxes, capped cylinders, spheres) and the per-ray hash.
#include <cmath>
#include <limits>

#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"

namespace lithoscan::sim {

std::uint64_t hash64(std::uint64_t x) noexcept {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

double hash_uniform(std::uint64_t x) noexcept { return static_cast<double>(hash64(x) >> 11) * 0x1.0p-53; }

bool Primitive::intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max, double& t_out,
                          Eigen::Vector3d& normal) const noexcept {
  constexpr double eps = 1e-9;
  switch (kind) {
    case Kind::sphere: {
      const Eigen::Vector3d w = o - center;
      const double b = w.dot(d);
      const double c = w.squaredNorm() - radius * radius;
      const double disc = b * b - c;
      if (disc < 0.0 || c < 0.0) return false;  // missed, or the origin is inside
      const double t = -b - std::sqrt(disc);
      if (t <= eps || t >= t_max) return false;
      t_out = t;
      normal = (o + t * d - center).normalized();
      return true;
    }
    case Kind::box: {
      const Eigen::Vector3d lo = axes.transpose() * (o - center);
      const Eigen::Vector3d ld = axes.transpose() * d;
      double t0 = -std::numeric_limits<double>::max(), t1 = std::numeric_limits<double>::max();
      int axis_in = -1;
      double sign_in = 0.0;
      for (int i = 0; i < 3; ++i) {
        if (std::fabs(ld[i]) < 1e-15) {
          if (std::fabs(lo[i]) > half[i]) return false;
          continue;
        }
        double a = (-half[i] - lo[i]) / ld[i];
        double b = (half[i] - lo[i]) / ld[i];
        double s = -1.0;  // entering through the -half face
        if (a > b) {
          std::swap(a, b);
          s = 1.0;
        }
        if (a > t0) {
          t0 = a;
          axis_in = i;
          sign_in = s;
        }
        t1 = std::min(t1, b);
        if (t0 > t1) return false;
      }
      if (axis_in < 0 || t0 <= eps || t0 >= t_max) return false;
      t_out = t0;
      normal = sign_in * axes.col(axis_in);
      return true;
    }
    case Kind::cylinder: {
      const Eigen::Vector3d w = o - center;
      const double wa = w.dot(axis);
      const double da = d.dot(axis);
      const Eigen::Vector3d wp = w - wa * axis;
      const Eigen::Vector3d dp = d - da * axis;
      double best = t_max;
      bool hit = false;
      const double A = dp.squaredNorm();
      if (A > 1e-15) {
        const double B = wp.dot(dp);
        const double C = wp.squaredNorm() - radius * radius;
        const double disc = B * B - A * C;
        if (disc >= 0.0) {
          const double t = (-B - std::sqrt(disc)) / A;
          const double h = wa + t * da;
          if (t > eps && t < best && h >= 0.0 && h <= length) {
            best = t;
            normal = (wp + t * dp).normalized();
            hit = true;
          }
        }
      }
      if (std::fabs(da) > 1e-15) {
        for (double cap : {0.0, length}) {
          const double t = (cap - wa) / da;
          if (t <= eps || t >= best) continue;
          if ((wp + t * dp).squaredNorm() <= radius * radius) {
            best = t;
            normal = cap == 0.0 ? Eigen::Vector3d(-axis) : axis;
            hit = true;
          }
        }
      }
      if (hit) t_out = best;
      return hit;
    }
  }
  return false;
}

}  // namespace lithoscan::sim
