// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/sets/stereonet.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

#include <fmt/format.h>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::sets {
namespace {

constexpr Rgb kInk{20, 20, 20};

// Density bands (multiples of the uniform density) and their fills, light to dark.
constexpr double kLevels[] = {1.0, 2.0, 4.0, 8.0, 16.0, 32.0};
constexpr Rgb kBands[] = {{255, 255, 255}, {255, 246, 204}, {254, 227, 145}, {254, 196, 79}, {254, 153, 41}, {236, 112, 20}, {204, 76, 2}};

int band_of(double mud) {
  int b = 0;
  for (double l : kLevels) b += mud >= l ? 1 : 0;
  return b;
}

}  // namespace

Eigen::Vector2d project_line(const Eigen::Vector3d& direction, const NetGeometry& net) {
  Eigen::Vector3d d = direction.normalized();
  if (d.z() > 0) d = -d;
  // theta from straight down; the horizontal part gives the trend.
  const double theta = std::acos(std::clamp(-d.z(), -1.0, 1.0));
  const double r = net.radius * std::sqrt(2.0) * std::sin(theta / 2.0);
  const double h = std::hypot(d.x(), d.y());
  const double ex = h > 0 ? d.x() / h : 0.0, ny = h > 0 ? d.y() / h : 0.0;
  return {net.cx + r * ex, net.cy - r * ny};
}

Eigen::Vector2d project_pole(double dip_deg, double dip_direction_deg, const NetGeometry& net) {
  // The pole is the downward normal: trend dip direction + 180, plunge 90 - dip.
  return project_line(-normal_of(dip_deg, dip_direction_deg), net);
}

std::optional<Eigen::Vector3d> unproject(const Eigen::Vector2d& pixel, const NetGeometry& net) {
  const double x = (pixel.x() - net.cx) / net.radius, y = (net.cy - pixel.y()) / net.radius;
  const double rho = std::hypot(x, y);
  if (rho > 1.0) return std::nullopt;
  const double theta = 2.0 * std::asin(std::clamp(rho / std::sqrt(2.0), 0.0, 1.0));
  const double s = std::sin(theta);
  const double ex = rho > 0 ? x / rho : 0.0, ny = rho > 0 ? y / rho : 0.0;
  return Eigen::Vector3d(s * ex, s * ny, -std::cos(theta));
}

formats::Canvas draw_stereonet(const SetsResult& result, const StereonetOptions& options) {
  const int size = std::max(300, options.size_px);
  const int legend = 380, top = 50;
  formats::Canvas cv(size + legend, size + top + 20);
  NetGeometry net;
  net.radius = (size - 90) / 2.0;
  net.cx = 45 + net.radius;
  net.cy = top + 20 + net.radius;
  cv.text(20, 14, options.title, 2);

  // Density of the area-weighted poles (Fisher kernel), in multiples of the uniform density, on a coarse
  // grid, then per pixel by bilinear interpolation.
  std::vector<Pole> poles;
  double total = 0.0;
  for (const auto& f : result.facets.facets) {
    poles.push_back({f.normal, f.area_m2});
    total += f.area_m2;
  }
  const double b = options.contour_bandwidth_deg * kDeg, kappa = 1.0 / (b * b);
  const int G = 121;
  std::vector<double> grid(static_cast<std::size_t>(G * G), 0.0);
  if (total > 0) {
    const double norm = kappa / ((1.0 - std::exp(-kappa)) * total);  // the axial kernel's integral is 4 pi (1 - e^-k) / k
    parallel_for(0, static_cast<std::size_t>(G), [&](std::size_t gy) {
      for (int gx = 0; gx < G; ++gx) {
        // Grid nodes cover the net's square; nodes just outside the circle use the rim direction.
        Eigen::Vector2d p(net.cx - net.radius + 2.0 * net.radius * gx / (G - 1), net.cy - net.radius + 2.0 * net.radius * static_cast<double>(gy) / (G - 1));
        const Eigen::Vector2d rel = p - Eigen::Vector2d(net.cx, net.cy);
        if (rel.norm() > net.radius) p = Eigen::Vector2d(net.cx, net.cy) + rel.normalized() * net.radius;
        const auto d = unproject(p, net);
        grid[gy * G + static_cast<std::size_t>(gx)] = d ? pole_density(poles, *d, kappa) * norm : 0.0;
      }
    });
  }
  std::vector<int> band(static_cast<std::size_t>(size) * static_cast<std::size_t>(size), -1);
  const int x0 = static_cast<int>(net.cx - net.radius), y0 = static_cast<int>(net.cy - net.radius);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      const double px = x0 + x + 0.5, py = y0 + y + 0.5;
      if (std::hypot(px - net.cx, py - net.cy) > net.radius) continue;
      const double gx = (px - (net.cx - net.radius)) / (2.0 * net.radius) * (G - 1);
      const double gy = (py - (net.cy - net.radius)) / (2.0 * net.radius) * (G - 1);
      const int ix = std::clamp(static_cast<int>(gx), 0, G - 2), iy = std::clamp(static_cast<int>(gy), 0, G - 2);
      const double fx = gx - ix, fy = gy - iy;
      auto at = [&](int i, int j) { return grid[static_cast<std::size_t>(j * G + i)]; };
      const double v = (1 - fx) * (1 - fy) * at(ix, iy) + fx * (1 - fy) * at(ix + 1, iy) + (1 - fx) * fy * at(ix, iy + 1) + fx * fy * at(ix + 1, iy + 1);
      const int bnd = band_of(v);
      band[static_cast<std::size_t>(y) * static_cast<std::size_t>(size) + static_cast<std::size_t>(x)] = bnd;
      cv.set(x0 + x, y0 + y, kBands[bnd]);
    }
  }
  // Contour lines where the band changes.
  for (int y = 0; y + 1 < size; ++y) {
    for (int x = 0; x + 1 < size; ++x) {
      const int c = band[static_cast<std::size_t>(y) * static_cast<std::size_t>(size) + static_cast<std::size_t>(x)];
      if (c < 0) continue;
      const int r = band[static_cast<std::size_t>(y) * static_cast<std::size_t>(size) + static_cast<std::size_t>(x + 1)];
      const int d = band[static_cast<std::size_t>(y + 1) * static_cast<std::size_t>(size) + static_cast<std::size_t>(x)];
      if ((r >= 0 && r != c) || (d >= 0 && d != c)) cv.set(x0 + x, y0 + y, {120, 80, 40});
    }
  }
  // The net: rim, ticks every 10 deg, the centre, north.
  for (int k = 0; k < 720; ++k) {
    const double a0 = k * std::numbers::pi / 360.0, a1 = (k + 1) * std::numbers::pi / 360.0;
    cv.line(net.cx + net.radius * std::sin(a0), net.cy - net.radius * std::cos(a0), net.cx + net.radius * std::sin(a1),
            net.cy - net.radius * std::cos(a1), kInk, 2.0);
  }
  for (int deg = 0; deg < 360; deg += 10) {
    const double a = deg * kDeg, len = deg % 90 == 0 ? 14.0 : 6.0;
    cv.line(net.cx + net.radius * std::sin(a), net.cy - net.radius * std::cos(a), net.cx + (net.radius + len) * std::sin(a),
            net.cy - (net.radius + len) * std::cos(a), kInk, 1.0);
  }
  cv.line(net.cx - 6, net.cy, net.cx + 6, net.cy, kInk);
  cv.line(net.cx, net.cy - 6, net.cx, net.cy + 6, kInk);
  cv.text(static_cast<int>(net.cx) - 5, static_cast<int>(net.cy - net.radius) - 34, "N", 2);

  // Poles, coloured by set.
  for (const auto& f : result.facets.facets) {
    const Eigen::Vector2d p = project_line(f.normal, net);
    cv.disc(p.x(), p.y(), 2.6, set_colour(f.set));
  }
  // Each set's mean great circle and mean pole with its label.
  for (std::size_t k = 0; k < result.sets.size(); ++k) {
    const auto& s = result.sets[k];
    const Eigen::Vector3d n = s.fisher.mean.normalized();
    const Eigen::Vector3d a = n.unitOrthogonal(), c = n.cross(a).normalized();
    Eigen::Vector2d prev;
    bool have = false;
    for (int t = 0; t <= 720; ++t) {
      Eigen::Vector3d v = std::cos(t * std::numbers::pi / 360.0) * a + std::sin(t * std::numbers::pi / 360.0) * c;
      if (v.z() > 0) {
        have = false;  // the upper half: its lower-hemisphere twin is drawn from the other half
        continue;
      }
      const Eigen::Vector2d p = project_line(v, net);
      if (have) cv.line(prev.x(), prev.y(), p.x(), p.y(), s.colour, 2.5);
      prev = p;
      have = true;
    }
    const Eigen::Vector2d p = project_line(n, net);
    cv.disc(p.x(), p.y(), 7.0, kInk);
    cv.disc(p.x(), p.y(), 5.0, s.colour);
    cv.text(static_cast<int>(p.x()) + 9, static_cast<int>(p.y()) - 18, fmt::format("S{}", s.id), 2, kInk);
  }

  // Legend.
  int lx = size + 10, ly = top + 20;
  cv.text(lx, ly, "LEGEND", 2);
  ly += 26;
  for (const auto& s : result.sets) {
    cv.rect(lx, ly, lx + 18, ly + 18, s.colour);
    cv.text(lx + 26, ly + 2, fmt::format("S{}  {:02.0f}/{:03.0f}", s.id, s.orientation.dip_deg, s.orientation.dip_direction_deg), 2);
    ly += 22;
    cv.text(lx + 26, ly, fmt::format("K {:.0f}  A95 {:.1f}  N {}", std::min(s.fisher.k, 99999.0), s.fisher.alpha95_deg, s.facets), 1);
    ly += 12;
    cv.text(lx + 26, ly, fmt::format("AREA {:.2f} M2  SPACING {:.3f} M", s.area_m2, s.spacing.mean_m), 1);
    ly += 20;
  }
  std::size_t unassigned = 0;
  for (const auto& f : result.facets.facets) unassigned += f.set < 0 ? 1 : 0;
  cv.disc(lx + 9, ly + 8, 4.0, set_colour(-1));
  cv.text(lx + 26, ly + 4, fmt::format("UNASSIGNED FACETS: {}", unassigned), 1);
  ly += 22;
  if (result.sets.empty()) {
    cv.text(lx, ly, "NO SET FOUND", 2, {200, 0, 0});
    ly += 24;
  }
  cv.text(lx, ly, "POLES: DIP/DIP DIRECTION (DEG)", 1);
  ly += 12;
  cv.text(lx, ly, fmt::format("{} FACETS, {:.2f} M2", result.facets.facets.size(), total), 1);
  ly += 12;
  cv.text(lx, ly, "GREAT CIRCLES: SET MEAN PLANES", 1);
  ly += 20;
  cv.text(lx, ly, fmt::format("FISHER DENSITY ({:.0f} DEG), X UNIFORM:", options.contour_bandwidth_deg), 1);
  ly += 14;
  for (std::size_t i = 0; i < std::size(kLevels); ++i) {
    cv.rect(lx, ly, lx + 16, ly + 10, kBands[i + 1]);
    cv.text(lx + 22, ly + 2, fmt::format(">= {:g}", kLevels[i]), 1);
    ly += 13;
  }
  return cv;
}

formats::Canvas draw_rose(const SetsResult& result, int size_px) {
  const int size = std::max(300, size_px);
  formats::Canvas cv(size, size + 40);
  const double cx = size / 2.0, cy = 40 + size / 2.0, R = size / 2.0 - 50;
  // Strikes (0-180, axial), weighted by length (traces) or area (facets).
  std::array<double, 18> petals{};
  std::string what;
  if (!result.traces.empty()) {
    for (const auto& line : result.traces) {
      if (line.size() < 2) continue;
      for (std::size_t i = 1; i < line.size(); ++i) {
        const Eigen::Vector3d d = line[i] - line[i - 1];
        const double h = std::hypot(d.x(), d.y());
        if (h <= 0) continue;
        double az = std::atan2(d.x(), d.y()) / kDeg;
        az = std::fmod(az + 360.0, 180.0);
        petals[std::min<std::size_t>(17, static_cast<std::size_t>(az / 10.0))] += h;
      }
    }
    what = fmt::format("ROSE OF TRACE STRIKES ({} TRACES, BY LENGTH)", result.traces.size());
  } else {
    for (const auto& f : result.facets.facets) {
      const double strike = std::fmod(f.orientation.dip_direction_deg + 270.0, 180.0);
      petals[std::min<std::size_t>(17, static_cast<std::size_t>(strike / 10.0))] += f.area_m2;
    }
    what = "NO TRACES: ROSE OF FACET STRIKES (BY AREA)";
  }
  cv.text(12, 12, what, 1);
  const double top = *std::max_element(petals.begin(), petals.end());
  for (int ring = 1; ring <= 4; ++ring) {
    const double r = R * ring / 4.0;
    for (int k = 0; k < 360; ++k) {
      const double a0 = k * kDeg, a1 = (k + 1) * kDeg;
      cv.line(cx + r * std::sin(a0), cy - r * std::cos(a0), cx + r * std::sin(a1), cy - r * std::cos(a1), {200, 200, 200});
    }
  }
  if (top > 0) {
    for (int mirror = 0; mirror < 2; ++mirror) {
      for (std::size_t b = 0; b < petals.size(); ++b) {
        const double r = R * petals[b] / top;
        const double a0 = (static_cast<double>(b) * 10.0 + mirror * 180.0) * kDeg, a1 = a0 + 10.0 * kDeg;
        // A filled wedge: rays from the centre every half degree.
        for (double a = a0; a <= a1; a += 0.25 * kDeg) cv.line(cx, cy, cx + r * std::sin(a), cy - r * std::cos(a), {55, 126, 184}, 1.5);
        cv.line(cx + r * std::sin(a0), cy - r * std::cos(a0), cx + r * std::sin(a1), cy - r * std::cos(a1), kInk);
      }
    }
  } else {
    cv.text(static_cast<int>(cx) - 60, static_cast<int>(cy) - 40, "NOTHING TO SHOW", 2, {200, 0, 0});
  }
  for (int k = 0; k < 360; ++k) {
    const double a0 = k * kDeg, a1 = (k + 1) * kDeg;
    cv.line(cx + R * std::sin(a0), cy - R * std::cos(a0), cx + R * std::sin(a1), cy - R * std::cos(a1), kInk, 2.0);
  }
  cv.text(static_cast<int>(cx) - 5, static_cast<int>(cy - R) - 26, "N", 2);
  cv.text(static_cast<int>(cx + R) + 8, static_cast<int>(cy) - 7, "E", 2);
  cv.text(static_cast<int>(cx) - 5, static_cast<int>(cy + R) + 10, "S", 2);
  cv.text(static_cast<int>(cx - R) - 22, static_cast<int>(cy) - 7, "W", 2);
  cv.text(12, size + 24, fmt::format("OUTER RING = {:.3g} {}", top, result.traces.empty() ? "M2" : "M"), 1);
  return cv;
}

}  // namespace lithoscan::processing::sets
