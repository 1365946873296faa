// SPDX-License-Identifier: GPL-3.0-or-later
// Stage 2b: the texture map, the normal map and the triangle-id + barycentric buffers, by scan-converting
// every triangle in UV space (pixel centres, top-left fill rule so that shared edges are drawn once).
#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Geometry>
#include <fmt/format.h>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {

RasterSize plan_raster(const Eigen::Vector2d& uv_min, const Eigen::Vector2d& uv_max, const RasterParams& params, bool colour) {
  RasterSize r;
  const Eigen::Vector2d ext = (uv_max - uv_min).cwiseMax(1e-9);
  const int inner = std::max(1, params.image_size - 2 * params.margin_px);
  r.pixel_m = std::max(ext.x(), ext.y()) / inner;
  r.width = static_cast<int>(std::ceil(ext.x() / r.pixel_m - 1e-9)) + 2 * params.margin_px;
  r.height = static_cast<int>(std::ceil(ext.y() / r.pixel_m - 1e-9)) + 2 * params.margin_px;
  // Bytes per pixel at the pipeline's peak: id + barycentrics (12), mask (1), normal map (12), texture (3),
  // the filter's input, guide, intermediate and output planes (4 x 12), gradients and edge maps (~20).
  const std::uint64_t per_pixel = colour ? 100 : 96;
  r.bytes = static_cast<std::uint64_t>(r.width) * static_cast<std::uint64_t>(r.height) * per_pixel;
  return r;
}

Eigen::Vector2d uv_to_pixel(const Raster& raster, const Eigen::Vector2d& uv) {
  return {(uv.x() - raster.uv_origin.x()) / raster.pixel_m, raster.height - (uv.y() - raster.uv_origin.y()) / raster.pixel_m};
}

Result<Raster> rasterize(const WorkMesh& mesh, const UvMap& uvmap, const RasterParams& params) {
  if (params.image_size < 16) return fail(Errc::invalid_argument, "--image-size {} is too small (at least 16)", params.image_size);
  const auto& uv = uvmap.uv;
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (const auto& f : mesh.faces) {
    for (auto v : f) {
      lo = lo.cwiseMin(uv[v]);
      hi = hi.cwiseMax(uv[v]);
    }
  }
  const bool colour = mesh.colours.size() == mesh.vertices.size() && !mesh.colours.empty();
  const RasterSize size = plan_raster(lo, hi, params, colour);
  if (static_cast<std::uint64_t>(size.width) * static_cast<std::uint64_t>(size.height) > (1ULL << 31)) {
    return fail(Errc::invalid_argument, "a {} x {} pixel map is too large", size.width, size.height);
  }
  Raster r;
  r.width = size.width;
  r.height = size.height;
  r.pixel_m = size.pixel_m;
  r.uv_origin = lo - Eigen::Vector2d::Constant(params.margin_px * size.pixel_m);
  const std::size_t n = static_cast<std::size_t>(r.width) * static_cast<std::size_t>(r.height);
  r.triangle.assign(n, -1);
  r.bary1.assign(n, 0.0f);
  r.bary2.assign(n, 0.0f);
  r.mask = Mask(r.width, r.height, 1, 0);

  // Pixel coordinates of every vertex once.
  std::vector<Eigen::Vector2d> px(mesh.vertices.size());
  for (std::size_t i = 0; i < uv.size(); ++i) px[i] = uv_to_pixel(r, uv[i]);

  // Rows are split into bands, one per worker; the triangles are binned by the bands their rows touch
  // (in face order, so that overlaps resolve the same way whatever the number of workers).
  const unsigned workers = default_worker_count();
  std::vector<std::size_t> overlaps(workers, 0);
  const int band = (r.height + static_cast<int>(workers) - 1) / static_cast<int>(workers);
  std::vector<std::vector<std::uint32_t>> bins(workers);
  for (std::size_t fi = 0; fi < mesh.faces.size(); ++fi) {
    const auto& f = mesh.faces[fi];
    const double ylo = std::min({px[f[0]].y(), px[f[1]].y(), px[f[2]].y()}) - 0.5;
    const double yhi = std::max({px[f[0]].y(), px[f[1]].y(), px[f[2]].y()}) + 0.5;
    const int b0 = std::clamp(static_cast<int>(std::floor(ylo)) / band, 0, static_cast<int>(workers) - 1);
    const int b1 = std::clamp(static_cast<int>(std::ceil(yhi)) / band, 0, static_cast<int>(workers) - 1);
    for (int b = b0; b <= b1; ++b) bins[static_cast<std::size_t>(b)].push_back(static_cast<std::uint32_t>(fi));
  }
  parallel_for(0, workers, [&](std::size_t w) {
    const int y_lo = static_cast<int>(w) * band, y_hi = std::min(r.height, y_lo + band);
    for (const std::uint32_t fi : bins[w]) {
      const auto& f = mesh.faces[fi];
      std::array<int, 3> idx{0, 1, 2};
      Eigen::Vector2d a = px[f[0]], b = px[f[1]], c = px[f[2]];
      double area = (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
      if (area == 0) continue;
      if (area < 0) {  // make it counter-clockwise in pixel space (y down: clockwise on screen)
        std::swap(b, c);
        std::swap(idx[1], idx[2]);
        area = -area;
      }
      const int x0 = std::max(0, static_cast<int>(std::floor(std::min({a.x(), b.x(), c.x()}) - 0.5)));
      const int x1 = std::min(r.width - 1, static_cast<int>(std::ceil(std::max({a.x(), b.x(), c.x()}) - 0.5)));
      const int y0 = std::max(y_lo, static_cast<int>(std::floor(std::min({a.y(), b.y(), c.y()}) - 0.5)));
      const int y1 = std::min(y_hi - 1, static_cast<int>(std::ceil(std::max({a.y(), b.y(), c.y()}) - 0.5)));
      if (x0 > x1 || y0 > y1) continue;
      // Edge functions; an edge owns the pixel centres on it when it is a top or left edge.
      auto edge = [](const Eigen::Vector2d& p, const Eigen::Vector2d& q, double x, double y) {
        return (q.x() - p.x()) * (y - p.y()) - (q.y() - p.y()) * (x - p.x());
      };
      auto owns = [](const Eigen::Vector2d& p, const Eigen::Vector2d& q) {
        const Eigen::Vector2d d = q - p;
        return (d.y() == 0 && d.x() > 0) || d.y() < 0;
      };
      const bool own_a = owns(b, c), own_b = owns(c, a), own_c = owns(a, b);
      for (int y = y0; y <= y1; ++y) {
        const double yc = y + 0.5;
        for (int x = x0; x <= x1; ++x) {
          const double xc = x + 0.5;
          const double wa = edge(b, c, xc, yc), wb = edge(c, a, xc, yc), wc = edge(a, b, xc, yc);
          if (wa < 0 || wb < 0 || wc < 0) continue;
          if ((wa == 0 && !own_a) || (wb == 0 && !own_b) || (wc == 0 && !own_c)) continue;
          const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(r.width) + static_cast<std::size_t>(x);
          if (r.triangle[p] >= 0) {
            ++overlaps[w];
            continue;
          }
          std::array<double, 3> bc{};
          bc[static_cast<std::size_t>(idx[0])] = wa / area;
          bc[static_cast<std::size_t>(idx[1])] = wb / area;
          bc[static_cast<std::size_t>(idx[2])] = wc / area;
          r.triangle[p] = static_cast<std::int32_t>(fi);
          r.bary1[p] = static_cast<float>(bc[1]);
          r.bary2[p] = static_cast<float>(bc[2]);
          r.mask.data[p] = 1;
        }
      }
    }
  });
  for (auto o : overlaps) r.overlap_pixels += o;

  r.normal = ImageF(r.width, r.height, 3, 0.0f);
  if (colour) r.texture = Planes<std::uint8_t>(r.width, r.height, 3, 0);
  std::vector<std::size_t> covered(static_cast<std::size_t>(r.height), 0);
  parallel_for(0, static_cast<std::size_t>(r.height), [&](std::size_t y) {
    for (int x = 0; x < r.width; ++x) {
      const std::size_t p = y * static_cast<std::size_t>(r.width) + static_cast<std::size_t>(x);
      const std::int32_t t = r.triangle[p];
      if (t < 0) continue;
      ++covered[y];
      const auto& f = mesh.faces[static_cast<std::size_t>(t)];
      const float b1 = r.bary1[p], b2 = r.bary2[p], b0 = 1.0f - b1 - b2;
      Eigen::Vector3f nv;
      if (params.flat_normals) {
        nv = (mesh.vertices[f[1]] - mesh.vertices[f[0]]).cross(mesh.vertices[f[2]] - mesh.vertices[f[0]]).cast<float>();
        if (nv.dot(mesh.frame.normal.cast<float>()) < 0) nv = -nv;
      } else {
        nv = b0 * mesh.normals[f[0]] + b1 * mesh.normals[f[1]] + b2 * mesh.normals[f[2]];
      }
      const float len = nv.norm();
      if (len > 0) nv /= len;
      for (int c = 0; c < 3; ++c) r.normal.plane(c)[p] = nv[c];
      if (colour) {
        for (int c = 0; c < 3; ++c) {
          const float v = b0 * mesh.colours[f[0]][static_cast<std::size_t>(c)] + b1 * mesh.colours[f[1]][static_cast<std::size_t>(c)] +
                          b2 * mesh.colours[f[2]][static_cast<std::size_t>(c)];
          r.texture.plane(c)[p] = static_cast<std::uint8_t>(std::clamp(std::lround(v), 0L, 255L));
        }
      }
    }
  });
  for (auto c : covered) r.covered_pixels += c;
  return r;
}

Planes<std::uint8_t> encode_normal_map(const ImageF& normal, const Mask& mask) {
  Planes<std::uint8_t> out(normal.width, normal.height, 3, 0);
  for (int c = 0; c < 3; ++c) {
    const float* in = normal.plane(c);
    std::uint8_t* o = out.plane(c);
    for (std::size_t p = 0; p < normal.pixels(); ++p) {
      if (mask.data[p] == 0) continue;
      o[p] = static_cast<std::uint8_t>(std::clamp(std::lround((in[p] + 1.0f) * 0.5f * 255.0f), 0L, 255L));
    }
  }
  return out;
}

}  // namespace lithoscan::processing::traces
