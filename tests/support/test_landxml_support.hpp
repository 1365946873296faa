// SPDX-License-Identifier: GPL-3.0-or-later
// A slow, independent reference for clothoids in the LandXML tests: the position integrated from the
// heading by composite Simpson's rule (no Fresnel integrals).
#pragma once

#include <algorithm>
#include <cmath>

#include <Eigen/Core>

namespace lithoscan::test {

// p0 + int_0^u (cos theta, sin theta) dx with theta(x) = a0 + k0 x + c x^2 / 2, in `panels` (even) steps.
inline Eigen::Vector2d clothoid_by_simpson(const Eigen::Vector2d& p0, double a0, double k0, double c, double u, int panels) {
  const int n = std::max(2, panels / 2 * 2);
  const double h = u / n;
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  for (int i = 0; i <= n; ++i) {
    const double x = i * h, w = (i == 0 || i == n) ? 1.0 : (i % 2 ? 4.0 : 2.0);
    const double a = a0 + k0 * x + 0.5 * c * x * x;
    sum += w * Eigen::Vector2d(std::cos(a), std::sin(a));
  }
  return p0 + sum * (h / 3.0);
}

}  // namespace lithoscan::test
