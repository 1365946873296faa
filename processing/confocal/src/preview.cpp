// SPDX-License-Identifier: GPL-3.0-or-later
// preview.png: a small z-buffer rasteriser (plain C++), four views of the pore surface, flat shaded.
#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Geometry>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/confocal.hpp"

namespace lithoscan::processing::confocal {
namespace {

// Rows of the rotation: screen right, screen down, away from the viewer.
Eigen::Matrix3d view_rotation(int view) {
  Eigen::Matrix3d r;
  switch (view) {
    case 0:  // top: looking into the sample along +z (x right, y down)
      r << 1, 0, 0, 0, 1, 0, 0, 0, 1;
      break;
    case 1:  // front: looking along +y (x right, depth down)
      r << 1, 0, 0, 0, 0, 1, 0, -1, 0;
      break;
    case 2:  // side: looking along -x (y right, depth down)
      r << 0, 1, 0, 0, 0, 1, 1, 0, 0;
      break;
    default: {  // oblique: azimuth 35 degrees, elevation 30 degrees above the polished surface
      const Eigen::Matrix3d az = Eigen::AngleAxisd(35.0 * 3.14159265358979 / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      const Eigen::Matrix3d el = Eigen::AngleAxisd(-60.0 * 3.14159265358979 / 180.0, Eigen::Vector3d::UnitX()).toRotationMatrix();
      r = el * az;
      break;
    }
  }
  return r;
}

// Two ways to draw, chosen per view by the mean edge length on screen:
// - Faces under 0.75 px on screen (a marching-cubes model of a whole stack: about 0.55 px at 753 x 753 on
//   a 480 px panel) are drawn as their vertices: each vertex of a face that is in front takes its pixel,
//   and the pixels are shaded once at the end from the vertex normals and colours. A surface then has a
//   few vertices per pixel, and the vertices are half the number of faces, with one projection each
//   instead of three. (`used`: the vertices of some face; a vertex of none is not drawn.)
// - Otherwise the faces are rasterised (flat shaded), each face's corners projected as it goes rather than
//   kept as a projected copy of the vertices: four views at once would hold four copies (576 MB for a 12
//   M-face model), and on a host where fresh memory is slow to touch that cost seconds at the end of a
//   reconstruction (BENCHMARKS.md).
void render_view(const TriangleMesh& m, const std::vector<std::uint8_t>& used, int view, std::uint32_t n, std::vector<std::uint8_t>& rgb) {
  rgb.assign(std::size_t{n} * n * 3, 30);
  if (m.faces.empty()) return;
  const Eigen::Matrix3d r = view_rotation(view);
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (const auto& v : m.vertices) {
    const Eigen::Vector3d q = r * v;
    lo = lo.cwiseMin(q);
    hi = hi.cwiseMax(q);
  }
  const double span = std::max({hi.x() - lo.x(), hi.y() - lo.y(), 1e-9});
  const double scale = 0.94 * n / span;
  const double ox = 0.5 * (n - scale * (hi.x() - lo.x())), oy = 0.5 * (n - scale * (hi.y() - lo.y()));
  auto project = [&](std::uint32_t i) {
    Eigen::Vector3d q = r * m.vertices[i];
    q.x() = ox + (q.x() - lo.x()) * scale;
    q.y() = oy + (q.y() - lo.y()) * scale;
    q.z() = (q.z() - lo.z()) * scale;  // in pixels too, so that the screen-space normal is the true one
    return q;
  };
  std::vector<float> depth(std::size_t{n} * n, std::numeric_limits<float>::infinity());
  const Eigen::Vector3d light = Eigen::Vector3d(-0.3, -0.4, -1.0).normalized();  // from the viewer, upper left
  const bool colours = m.colors.size() == m.vertices.size();
  // The colour of a surface with unit normal `nrm` (screen frame) and grey level `grey` (0-255 summed
  // over `count` corners).
  auto colour = [&](const Eigen::Vector3d& nrm, double grey, double count, std::uint8_t* out) {
    const double lambert = 0.25 + 0.75 * std::fabs(nrm.dot(light));
    const double tex = colours ? 0.45 + 0.55 * grey / (count * 255.0) : 1.0;
    const double base[3] = {0.95, 0.62, 0.30};
    for (int k = 0; k < 3; ++k) out[k] = static_cast<std::uint8_t>(std::clamp(255.0 * base[k] * lambert * tex, 0.0, 255.0));
  };
  double edge_px = 0.0;
  std::size_t sampled = 0;
  for (std::size_t f = 0; f < m.faces.size(); f += 61, ++sampled) {
    const auto& t = m.faces[f];
    edge_px += (m.vertices[t[1]] - m.vertices[t[0]]).norm();
  }
  edge_px *= scale / static_cast<double>(sampled);
  if (edge_px < 0.75 && m.normals.size() == m.vertices.size()) {
    std::vector<std::uint32_t> front(std::size_t{n} * n, std::numeric_limits<std::uint32_t>::max());
    for (std::uint32_t v = 0; v < m.vertices.size(); ++v) {
      if (!used[v]) continue;
      const Eigen::Vector3d q = project(v);
      if (!(q.x() >= 0.0 && q.y() >= 0.0 && q.x() < n && q.y() < n)) continue;
      const std::size_t i = static_cast<std::size_t>(q.y()) * n + static_cast<std::size_t>(q.x());
      if (static_cast<float>(q.z()) >= depth[i]) continue;
      depth[i] = static_cast<float>(q.z());
      front[i] = v;
    }
    for (std::size_t i = 0; i < front.size(); ++i) {
      const auto v = front[i];
      if (v == std::numeric_limits<std::uint32_t>::max()) continue;
      const Eigen::Vector3d nrm = (r * m.normals[v].cast<double>()).normalized();
      colour(nrm, colours ? m.colors[v][0] : 0.0, 1.0, &rgb[3 * i]);
    }
    return;
  }
  auto shade = [&](std::size_t f, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& d,
                   std::array<std::uint8_t, 3>& out) {
    const auto& t = m.faces[f];
    const double grey = colours ? m.colors[t[0]][0] + m.colors[t[1]][0] + m.colors[t[2]][0] : 0.0;
    colour((b - a).cross(d - a).normalized(), grey, 3.0, out.data());
  };
  auto plot = [&](int x, int y, double z, const std::array<std::uint8_t, 3>& c) {
    if (x < 0 || y < 0 || x >= static_cast<int>(n) || y >= static_cast<int>(n)) return;
    const std::size_t i = static_cast<std::size_t>(y) * n + static_cast<std::size_t>(x);
    if (static_cast<float>(z) >= depth[i]) return;
    depth[i] = static_cast<float>(z);
    std::copy(c.begin(), c.end(), rgb.begin() + static_cast<std::ptrdiff_t>(3 * i));
  };
  std::array<std::uint8_t, 3> c{};
  for (std::size_t f = 0; f < m.faces.size(); ++f) {
    const auto& t = m.faces[f];
    const Eigen::Vector3d a = project(t[0]), b = project(t[1]), d = project(t[2]);
    const double x0 = std::min({a.x(), b.x(), d.x()}), x1 = std::max({a.x(), b.x(), d.x()});
    const double y0 = std::min({a.y(), b.y(), d.y()}), y1 = std::max({a.y(), b.y(), d.y()});
    if (x1 < 0 || y1 < 0 || x0 >= n || y0 >= n) continue;
    if (x1 - x0 < 1.5 && y1 - y0 < 1.5) {  // smaller than a pixel: a splat, shaded only when in front
      const Eigen::Vector3d g = (a + b + d) / 3.0;
      const int gx = static_cast<int>(g.x()), gy = static_cast<int>(g.y());
      if (gx < 0 || gy < 0 || gx >= static_cast<int>(n) || gy >= static_cast<int>(n)) continue;
      if (static_cast<float>(g.z()) >= depth[static_cast<std::size_t>(gy) * n + static_cast<std::size_t>(gx)]) continue;
      shade(f, a, b, d, c);
      plot(gx, gy, g.z(), c);
      continue;
    }
    shade(f, a, b, d, c);
    const double area = (b.x() - a.x()) * (d.y() - a.y()) - (b.y() - a.y()) * (d.x() - a.x());
    if (std::fabs(area) < 1e-12) continue;
    for (int y = std::max(0, static_cast<int>(y0)); y <= std::min(static_cast<int>(n) - 1, static_cast<int>(y1)); ++y) {
      for (int x = std::max(0, static_cast<int>(x0)); x <= std::min(static_cast<int>(n) - 1, static_cast<int>(x1)); ++x) {
        const double px = x + 0.5, py = y + 0.5;
        const double w0 = ((b.x() - px) * (d.y() - py) - (b.y() - py) * (d.x() - px)) / area;
        const double w1 = ((d.x() - px) * (a.y() - py) - (d.y() - py) * (a.x() - px)) / area;
        const double w2 = 1.0 - w0 - w1;
        if (w0 < 0 || w1 < 0 || w2 < 0) continue;
        plot(x, y, w0 * a.z() + w1 * b.z() + w2 * d.z(), c);
      }
    }
  }
}

}  // namespace

Picture render_preview(const TriangleMesh& mesh, std::uint32_t panel) {
  Picture pic;
  const std::uint32_t gap = 4;
  pic.width = pic.height = 2 * panel + 3 * gap;
  pic.rgb.assign(std::size_t{pic.width} * pic.height * 3, 12);
  std::array<std::vector<std::uint8_t>, 4> views;
  std::vector<std::uint8_t> used(mesh.vertices.size(), 0);
  for (const auto& f : mesh.faces) {
    for (auto v : f) used[v] = 1;
  }
  parallel_for(0, 4, [&](std::size_t v) { render_view(mesh, used, static_cast<int>(v), panel, views[v]); });
  for (std::size_t v = 0; v < 4; ++v) {
    const std::uint32_t px = gap + static_cast<std::uint32_t>(v % 2) * (panel + gap), py = gap + static_cast<std::uint32_t>(v / 2) * (panel + gap);
    for (std::uint32_t y = 0; y < panel; ++y) {
      std::copy_n(views[v].begin() + static_cast<std::ptrdiff_t>(std::size_t{y} * panel * 3), std::size_t{panel} * 3,
                  pic.rgb.begin() + static_cast<std::ptrdiff_t>((std::size_t{py + y} * pic.width + px) * 3));
    }
  }
  return pic;
}

}  // namespace lithoscan::processing::confocal
