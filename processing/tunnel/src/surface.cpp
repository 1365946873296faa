// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/surface.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <numeric>

#include <Eigen/Geometry>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/core/clock.hpp"

namespace lithoscan::processing::tunnel {
namespace {

using Clock = std::chrono::steady_clock;

inline std::size_t next_he(std::size_t e) { return e % 3 == 2 ? e - 2 : e + 1; }

}  // namespace

bool EvidenceGrid::at(double s, double u) const noexcept {
  if (ns == 0 || nu == 0) return false;
  const int i = static_cast<int>(std::floor((s - s0) / cell)), j = static_cast<int>(std::floor((u - u0) / cell));
  if (i < 0 || j < 0 || i >= ns || j >= nu) return false;
  return outside[static_cast<std::size_t>(i) * static_cast<std::size_t>(nu) + static_cast<std::size_t>(j)] != 0;
}

void EvidenceGrid::mark(double s, double u) noexcept {
  const int i = static_cast<int>(std::floor((s - s0) / cell)), j = static_cast<int>(std::floor((u - u0) / cell));
  if (i < 0 || j < 0 || i >= ns || j >= nu) return;
  outside[static_cast<std::size_t>(i) * static_cast<std::size_t>(nu) + static_cast<std::size_t>(j)] = 1;
}

nlohmann::json SurfaceResult::to_json() const {
  return {{"delaunay_triangles", delaunay_triangles}, {"alpha_faces", alpha_faces},
          {"faces", mesh.faces.size()},              {"vertices", mesh.vertices.size()},
          {"holes", holes},                          {"holes_filled", holes_filled},
          {"holes_left_open_openings", holes_open_openings}, {"holes_left_open_too_large", holes_open_too_large},
          {"inserted_points", inserted_points},      {"bowtie_vertices_split", bowties_split},
          {"triangulate_s", triangulate_s},          {"alpha_s", alpha_s},
          {"optimize_s", optimize_s}};
}

namespace {

struct Domain {
  std::vector<Eigen::Vector2d> uv;       // (s, u) of every triangulated point (with seam copies)
  std::vector<std::uint32_t> original;   // index of the point each entry stands for
  std::size_t primary = 0;               // entries [0, primary) are the points themselves
  double period = 0.0;                   // > 0 for closed profiles
};

Domain make_domain(std::span<const float> s, std::span<const float> u, double period, double band) {
  Domain d;
  d.period = period;
  const std::size_t n = s.size();
  d.uv.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    d.uv.emplace_back(static_cast<double>(s[i]), static_cast<double>(u[i]));
    d.original.push_back(static_cast<std::uint32_t>(i));
  }
  d.primary = n;
  if (period > 0.0) {
    // Copies across the seam so that the triangulation is the same on both sides of u = 0 = period.
    for (std::size_t i = 0; i < n; ++i) {
      const double uu = static_cast<double>(u[i]);
      if (uu < band) {
        d.uv.emplace_back(static_cast<double>(s[i]), uu + period);
        d.original.push_back(static_cast<std::uint32_t>(i));
      }
      if (uu > period - band) {
        d.uv.emplace_back(static_cast<double>(s[i]), uu - period);
        d.original.push_back(static_cast<std::uint32_t>(i));
      }
    }
  }
  return d;
}

// Triangles of the primary domain (centroid u in [0, period) when periodic) as original indices.
struct Tri {
  std::array<std::uint32_t, 3> v;   // original point indices, counter-clockwise in (s, u)
  std::array<std::int32_t, 3> nb;   // neighbouring kept-domain triangle across edge k (v[k] -> v[k+1]), -1 none
  double r3 = 0.0;                  // 3D circumradius
  bool hull = false;                // touches the triangulation's hull (or the seam band's edge)
};

std::vector<Tri> primary_triangles(const Domain& dom, const Delaunay2D& dt, std::span<const Eigen::Vector3d> pts) {
  const std::size_t nt = dt.size();
  std::vector<std::int32_t> map(nt, -1);
  std::vector<Tri> tris;
  tris.reserve(nt);
  for (std::size_t t = 0; t < nt; ++t) {
    const auto a = dt.triangles[3 * t], b = dt.triangles[3 * t + 1], c = dt.triangles[3 * t + 2];
    if (dom.period > 0.0) {
      const double cu = (dom.uv[a].y() + dom.uv[b].y() + dom.uv[c].y()) / 3.0;
      if (cu < 0.0 || cu >= dom.period) continue;
    }
    map[t] = static_cast<std::int32_t>(tris.size());
    Tri tr;
    tr.v = {dom.original[a], dom.original[b], dom.original[c]};
    tr.nb = {-1, -1, -1};
    tris.push_back(tr);
  }
  // Neighbours through the half-edges; across the seam a twin's triangle may be a copy (centroid
  // outside the primary range): its primary twin is found by matching original vertices.
  std::vector<std::array<std::int64_t, 3>> seam_edges;  // (lo vertex, hi vertex, tri*3+k) for unmatched edges
  for (std::size_t t = 0; t < nt; ++t) {
    if (map[t] < 0) continue;
    Tri& tr = tris[static_cast<std::size_t>(map[t])];
    for (int k = 0; k < 3; ++k) {
      const std::int32_t tw = dt.halfedges[3 * t + static_cast<std::size_t>(k)];
      if (tw < 0) {
        tr.hull = true;
        continue;
      }
      const std::int32_t nt2 = map[static_cast<std::size_t>(tw) / 3];
      if (nt2 >= 0) {
        tr.nb[static_cast<std::size_t>(k)] = nt2;
      } else {
        const auto va = tr.v[static_cast<std::size_t>(k)], vb = tr.v[static_cast<std::size_t>((k + 1) % 3)];
        seam_edges.push_back({std::min(va, vb), std::max(va, vb), static_cast<std::int64_t>(map[t]) * 3 + k});
      }
    }
  }
  std::sort(seam_edges.begin(), seam_edges.end());
  for (std::size_t i = 0; i + 1 < seam_edges.size(); ++i) {
    if (seam_edges[i][0] == seam_edges[i + 1][0] && seam_edges[i][1] == seam_edges[i + 1][1]) {
      const auto x = seam_edges[i][2], y = seam_edges[i + 1][2];
      tris[static_cast<std::size_t>(x / 3)].nb[static_cast<std::size_t>(x % 3)] = static_cast<std::int32_t>(y / 3);
      tris[static_cast<std::size_t>(y / 3)].nb[static_cast<std::size_t>(y % 3)] = static_cast<std::int32_t>(x / 3);
      ++i;
    }
  }
  for (auto& tr : tris) {
    for (int k = 0; k < 3; ++k) {
      if (tr.nb[static_cast<std::size_t>(k)] < 0) tr.hull = true;  // an unmatched seam edge is a border too
    }
  }
  parallel_for(0, tris.size(), [&](std::size_t i) {
    auto& tr = tris[i];
    tr.r3 = mesh::circumradius(pts[tr.v[0]], pts[tr.v[1]], pts[tr.v[2]]);
  });
  return tris;
}

}  // namespace

SurfaceResult reconstruct_surface(const SurfaceInput& in, const SurfaceParams& prm) {
  SurfaceResult out;
  const std::size_t n = in.points.size();
  if (n < 3 || in.design == nullptr) return out;
  const double period = in.design->profile.periodic() ? in.design->profile.surface_length() : 0.0;
  const double band = std::max(1.0, 4.0 * prm.alpha_m);

  // Working copies (inserted points are appended).
  std::vector<Eigen::Vector3d> pts(in.points.begin(), in.points.end());
  std::vector<float> s(in.s.begin(), in.s.end()), u(in.u.begin(), in.u.end()), dev(in.deviation.begin(), in.deviation.end());

  auto t0 = Clock::now();
  Domain dom = make_domain(s, u, period, band);
  Delaunay2D dt = delaunay(dom.uv);
  std::vector<Tri> tris = primary_triangles(dom, dt, pts);
  out.triangulate_s = seconds_since(t0);
  out.delaunay_triangles = tris.size();
  t0 = Clock::now();
  std::vector<std::uint8_t> keep(tris.size());
  for (std::size_t i = 0; i < tris.size(); ++i) keep[i] = tris[i].r3 <= prm.alpha_m ? 1 : 0;
  out.alpha_faces = static_cast<std::uint64_t>(std::count(keep.begin(), keep.end(), 1));
  out.alpha_s = seconds_since(t0);

  if (prm.optimize) {
    t0 = Clock::now();
    // Holes: connected regions of rejected triangles that do not reach the border of the domain.
    std::vector<std::int32_t> comp(tris.size(), -1);
    std::vector<std::vector<std::uint32_t>> holes;
    std::vector<std::uint32_t> stack;
    for (std::size_t seed = 0; seed < tris.size(); ++seed) {
      if (keep[seed] || comp[seed] >= 0) continue;
      const auto id = static_cast<std::int32_t>(holes.size());
      holes.emplace_back();
      bool border = false;
      stack.assign(1, static_cast<std::uint32_t>(seed));
      comp[seed] = id;
      while (!stack.empty()) {
        const auto t = stack.back();
        stack.pop_back();
        holes.back().push_back(t);
        if (tris[t].hull) border = true;
        for (auto nb : tris[t].nb) {
          if (nb >= 0 && !keep[static_cast<std::size_t>(nb)] && comp[static_cast<std::size_t>(nb)] < 0) {
            comp[static_cast<std::size_t>(nb)] = id;
            stack.push_back(static_cast<std::uint32_t>(nb));
          }
        }
      }
      if (border) holes.back().clear();  // beyond the data's extent, not a hole
    }
    const double spacing = prm.refine_spacing_m > 0.0 ? prm.refine_spacing_m : 0.5 * prm.alpha_m;
    std::vector<Eigen::Vector3d> add_pts;
    std::vector<float> add_s, add_u, add_d;
    for (const auto& h : holes) {
      if (h.empty()) continue;
      ++out.holes;
      // Extent of the hole in the parameter domain (unwrapped around the first vertex for the seam).
      const double uref = static_cast<double>(u[tris[h[0]].v[0]]);
      auto unwrap = [&](double uu) { return period > 0.0 ? uref + std::remainder(uu - uref, period) : uu; };
      double smin = 1e300, smax = -1e300, umin = 1e300, umax = -1e300;
      for (auto t : h) {
        for (auto v : tris[t].v) {
          smin = std::min(smin, static_cast<double>(s[v]));
          smax = std::max(smax, static_cast<double>(s[v]));
          const double uu = unwrap(static_cast<double>(u[v]));
          umin = std::min(umin, uu);
          umax = std::max(umax, uu);
        }
      }
      if (smax - smin > prm.hole_max_m || umax - umin > prm.hole_max_m) {
        ++out.holes_open_too_large;
        continue;
      }
      // Samples on a grid inside the hole's triangles, with the deviation interpolated linearly.
      std::vector<Eigen::Vector3d> sp;  // (s, u, deviation)
      std::size_t seen_outside = 0;
      for (auto t : h) {
        const auto& tr = tris[t];
        Eigen::Vector2d q[3];
        double dv[3];
        for (int k = 0; k < 3; ++k) {
          q[k] = Eigen::Vector2d(s[tr.v[static_cast<std::size_t>(k)]], unwrap(static_cast<double>(u[tr.v[static_cast<std::size_t>(k)]])));
          dv[k] = static_cast<double>(dev[tr.v[static_cast<std::size_t>(k)]]);
        }
        const Eigen::Vector2d lo = q[0].cwiseMin(q[1]).cwiseMin(q[2]), hi = q[0].cwiseMax(q[1]).cwiseMax(q[2]);
        const double det = (q[1] - q[0]).x() * (q[2] - q[0]).y() - (q[1] - q[0]).y() * (q[2] - q[0]).x();
        if (std::fabs(det) < 1e-14) continue;
        for (double gs = std::ceil(lo.x() / spacing) * spacing; gs <= hi.x(); gs += spacing) {
          for (double gu = std::ceil(lo.y() / spacing) * spacing; gu <= hi.y(); gu += spacing) {
            const Eigen::Vector2d p(gs, gu);
            const double w1 = ((p - q[0]).x() * (q[2] - q[0]).y() - (p - q[0]).y() * (q[2] - q[0]).x()) / det;
            const double w2 = ((q[1] - q[0]).x() * (p - q[0]).y() - (q[1] - q[0]).y() * (p - q[0]).x()) / det;
            const double w0 = 1.0 - w1 - w2;
            if (w0 < 0 || w1 < 0 || w2 < 0) continue;
            // Keep clear of the measured points (no slivers next to them).
            bool near_vertex = false;
            for (int k = 0; k < 3; ++k) near_vertex |= (p - q[k]).norm() < 0.5 * spacing;
            if (near_vertex) continue;
            if (in.evidence && in.evidence->at(gs, period > 0.0 ? gu - period * std::floor(gu / period) : gu)) ++seen_outside;
            sp.emplace_back(gs, gu, w0 * dv[0] + w1 * dv[1] + w2 * dv[2]);
          }
        }
      }
      if (!sp.empty() && static_cast<double>(seen_outside) >= prm.opening_evidence * static_cast<double>(sp.size())) {
        ++out.holes_open_openings;
        continue;
      }
      ++out.holes_filled;
      for (const auto& p : sp) {
        const double uu = period > 0.0 ? p.y() - period * std::floor(p.y() / period) : p.y();
        add_pts.push_back(in.design->surface_point(p.x(), uu, p.z()));
        add_s.push_back(static_cast<float>(p.x()));
        add_u.push_back(static_cast<float>(uu));
        add_d.push_back(static_cast<float>(p.z()));
      }
      if (sp.empty()) {
        // A small hole: its Delaunay triangles are fine as they are.
        for (auto t : h) keep[t] = 2;
      }
    }
    if (!add_pts.empty()) {
      out.inserted_points = add_pts.size();
      // Small holes filled without new points stay filled after the new triangulation.
      std::vector<std::array<std::uint32_t, 3>> forced_tris;
      for (std::size_t t = 0; t < tris.size(); ++t) {
        if (keep[t] != 2) continue;
        auto key = tris[t].v;
        std::sort(key.begin(), key.end());
        forced_tris.push_back(key);
      }
      pts.insert(pts.end(), add_pts.begin(), add_pts.end());
      s.insert(s.end(), add_s.begin(), add_s.end());
      u.insert(u.end(), add_u.begin(), add_u.end());
      dev.insert(dev.end(), add_d.begin(), add_d.end());
      dom = make_domain(s, u, period, band);
      dt = delaunay(dom.uv);
      tris = primary_triangles(dom, dt, pts);
      keep.assign(tris.size(), 0);
      // Inserted points are spaced alpha/2 apart, so their triangles pass the alpha test; triangles
      // joining them to the hole's measured border points may be a little larger: allow them.
      for (std::size_t t = 0; t < tris.size(); ++t) {
        const bool inserted = tris[t].v[0] >= n || tris[t].v[1] >= n || tris[t].v[2] >= n;
        keep[t] = tris[t].r3 <= prm.alpha_m * (inserted ? 1.5 : 1.0) ? 1 : 0;
      }
      if (!forced_tris.empty()) {
        std::sort(forced_tris.begin(), forced_tris.end());
        for (std::size_t t = 0; t < tris.size(); ++t) {
          auto key = tris[t].v;
          std::sort(key.begin(), key.end());
          if (!keep[t] && std::binary_search(forced_tris.begin(), forced_tris.end(), key)) keep[t] = 1;
        }
      }
    }
    out.optimize_s = seconds_since(t0);
  }

  // The mesh: used vertices only; faces reversed so that normals face the tunnel axis.
  std::vector<std::int64_t> remap(pts.size(), -1);
  auto& mesh = out.mesh;
  auto& mesh_dev = mesh.scalars["deviation"];
  for (std::size_t t = 0; t < tris.size(); ++t) {
    if (!keep[t]) continue;
    std::array<std::uint32_t, 3> f{};
    for (int k = 0; k < 3; ++k) {
      const auto v = tris[t].v[static_cast<std::size_t>(k)];
      if (remap[v] < 0) {
        remap[v] = static_cast<std::int64_t>(mesh.vertices.size());
        mesh.vertices.push_back(pts[v]);
        mesh_dev.push_back(dev[v]);
        out.source.push_back(v < n ? static_cast<std::int64_t>(v) : -1);
      }
      f[static_cast<std::size_t>(k)] = static_cast<std::uint32_t>(remap[v]);
    }
    mesh.faces.push_back({f[0], f[2], f[1]});
  }
  {
    // Bow-tie vertices (two fans of faces meeting at one vertex: where two alpha-rejected triangles touch
    // at a corner) become one vertex per fan, so that even the plain alpha surface is a 2-manifold.
    std::vector<std::uint32_t> all(mesh.vertices.size());
    std::iota(all.begin(), all.end(), 0u);
    for (const auto v : mesh::split_fans(mesh.vertices.size(), mesh.faces, all)) {
      mesh.vertices.push_back(mesh.vertices[v]);
      mesh_dev.push_back(mesh_dev[v]);
      out.source.push_back(out.source[v]);
      ++out.bowties_split;
    }
  }
  return out;
}

}  // namespace lithoscan::processing::tunnel
