// SPDX-License-Identifier: GPL-3.0-or-later
// The one translation unit that includes CGAL (see cgal.hpp).
#include "lithoscan/processing/cgal.hpp"

#include <algorithm>
#include <cmath>
#include <optional>
#include <span>
#include <unordered_map>
#include <unordered_set>

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/orient_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>
#include <CGAL/Polygon_mesh_processing/border.h>
#include <CGAL/Polygon_mesh_processing/triangulate_hole.h>
#include <CGAL/Subdivision_method_3/subdivision_methods_3.h>
#include <CGAL/Surface_mesh.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/processing/mesh.hpp"

namespace lithoscan::processing::mesh {
namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
using VertexIndex = SurfaceMesh::Vertex_index;
using FaceIndex = SurfaceMesh::Face_index;
using HalfedgeIndex = SurfaceMesh::Halfedge_index;
namespace PMP = CGAL::Polygon_mesh_processing;

Point to_cgal(const Eigen::Vector3d& p) { return {p.x(), p.y(), p.z()}; }
Eigen::Vector3d from_cgal(const Point& p) { return {p.x(), p.y(), p.z()}; }

// The whole mesh as a CGAL surface mesh, made orientable (non-manifold vertices are duplicated).
SurfaceMesh to_surface_mesh(const TriangleMesh& m) {
  std::vector<Point> points;
  points.reserve(m.vertices.size());
  for (const auto& v : m.vertices) points.push_back(to_cgal(v));
  std::vector<std::array<std::size_t, 3>> polygons;
  polygons.reserve(m.faces.size());
  for (const auto& f : m.faces) polygons.push_back({f[0], f[1], f[2]});
  PMP::orient_polygon_soup(points, polygons);
  SurfaceMesh sm;
  PMP::polygon_soup_to_polygon_mesh(points, polygons, sm);
  return sm;
}

TriangleMesh from_surface_mesh(SurfaceMesh& sm, const std::string& unit) {
  sm.collect_garbage();
  TriangleMesh m;
  m.unit = unit;
  m.vertices.reserve(sm.number_of_vertices());
  for (auto v : sm.vertices()) m.vertices.push_back(from_cgal(sm.point(v)));
  m.faces.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) {
    std::array<std::uint32_t, 3> t{};
    std::size_t k = 0;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) {
      if (k < 3) t[k] = static_cast<std::uint32_t>(v.idx());
      ++k;
    }
    if (k == 3) m.faces.push_back(t);
  }
  return m;
}

// Eqs. 2-6 for the boundary vertices of one hole, then the tangent-plane blend of the new vertices.
void place_with_paper_weights(TriangleMesh& m, const std::vector<std::uint32_t>& loop, const std::vector<Eigen::Vector3d>& normals,
                              const std::vector<double>& curvature, std::span<const std::uint32_t> new_vertices,
                              const HoleFillParams& p) {
  const std::size_t n = loop.size();
  Eigen::Vector3d c = Eigen::Vector3d::Zero(), n_avg = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    c += m.vertices[loop[i]];
    n_avg += normals[i];
  }
  c /= static_cast<double>(n);
  n_avg.normalize();
  double r_mean = 0, l_mean = 0;
  std::vector<double> len(n);
  for (std::size_t i = 0; i < n; ++i) {
    r_mean += (m.vertices[loop[i]] - c).norm();
    len[i] = (m.vertices[loop[(i + 1) % n]] - m.vertices[loop[i]]).norm();
    l_mean += len[i];
  }
  r_mean = std::max(r_mean / static_cast<double>(n), 1e-12);
  l_mean = std::max(l_mean / static_cast<double>(n), 1e-12);
  std::vector<double> w(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double wk = p.lambda_k * curvature[i];                                    // eq. 2
    const double wn = p.lambda_n * (1.0 - normals[i].dot(n_avg));                   // eq. 3
    const double wd = p.lambda_d * (m.vertices[loop[i]] - c).norm() / r_mean;       // eq. 4
    const double wl = p.lambda_l * (len[i] + len[(i + n - 1) % n]) / l_mean;        // eq. 5, both boundary edges at v
    w[i] = std::max(wk + wn + wd + wl, 1e-6);                                       // eq. 6
  }
  for (int it = 0; it < 3; ++it) {
    for (auto v : new_vertices) {
      const Eigen::Vector3d x = m.vertices[v];
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      double wsum = 0;
      for (std::size_t i = 0; i < n; ++i) {
        const Eigen::Vector3d& b = m.vertices[loop[i]];
        const Eigen::Vector3d proj = x - (x - b).dot(normals[i]) * normals[i];
        const double omega = w[i] / ((x - b).squaredNorm() + 1e-6 * l_mean * l_mean);
        sum += omega * proj;
        wsum += omega;
      }
      if (wsum > 0) m.vertices[v] = sum / wsum;
    }
  }
}

}  // namespace

nlohmann::json HoleFillParams::to_json() const {
  return {{"max_boundary_edges", max_boundary_edges},
          {"max_diameter", max_diameter},
          {"rings", rings},
          {"weights", weights == HoleWeights::paper ? "paper" : "cgal"},
          {"lambda", {{"k", lambda_k}, {"n", lambda_n}, {"d", lambda_d}, {"l", lambda_l}}},
          {"cut_distance", cut_distance},
          {"cut_share", cut_share}};
}

nlohmann::json HoleFillReport::to_json() const {
  return {{"boundary_loops", loops}, {"volume_cuts", volume_cuts}, {"holes_before", holes}, {"filled", filled},
          {"left_open_too_large", left_open}, {"failed", failed}, {"degenerate_loops", degenerate}, {"holes_after", holes - filled},
          {"faces_added", faces_added}, {"vertices_added", vertices_added}};
}

Result<HoleFillReport> fill_holes(TriangleMesh& m, const HoleFillParams& p, const Topology* topology) {
  HoleFillReport rep;
  auto logger = log::get("mesh");
  m.normals.clear();
  m.colors.clear();
  m.scalars.clear();
  std::optional<Topology> own;
  if (!topology) topology = &own.emplace(m);
  const VertexFaces& vf = topology->vf;
  const auto loops = boundary_loops(*topology);
  rep.loops = loops.size();
  const std::size_t faces_before = m.faces.size();
  std::vector<std::array<std::uint32_t, 3>> added;

  auto on_volume_face = [&](const Eigen::Vector3d& v) {
    if (p.volume.isEmpty()) return false;
    for (int i = 0; i < 3; ++i) {
      if (std::fabs(v[i] - p.volume.min()[i]) <= p.cut_distance || std::fabs(v[i] - p.volume.max()[i]) <= p.cut_distance) return true;
    }
    return false;
  };

  for (const auto& loop : loops) {
    if (loop.size() < 3) {
      // Not a polygon (a slit between two faces on one edge pair, or an open chain at a non-manifold
      // vertex): nothing to triangulate, but a hole in the surface all the same.
      ++rep.holes;
      ++rep.degenerate;
      continue;
    }
    const auto on_face = static_cast<double>(std::count_if(loop.begin(), loop.end(), [&](std::uint32_t v) { return on_volume_face(m.vertices[v]); }));
    if (on_face >= p.cut_share * static_cast<double>(loop.size())) {
      ++rep.volume_cuts;
      continue;
    }
    ++rep.holes;
    double diameter = 0;
    if (p.max_diameter > 0) {
      Eigen::AlignedBox3d box;
      for (auto v : loop) box.extend(m.vertices[v]);
      diameter = box.diagonal().norm();
    }
    if (loop.size() > p.max_boundary_edges || (p.max_diameter > 0 && diameter > p.max_diameter)) {
      ++rep.left_open;
      continue;
    }
    // The hole's neighbourhood: faces within `rings` rings of its boundary.
    std::unordered_set<std::uint32_t> faces_near;
    std::vector<std::uint32_t> frontier(loop.begin(), loop.end());
    std::unordered_set<std::uint32_t> seen(loop.begin(), loop.end());
    for (int r = 0; r < std::max(1, p.rings); ++r) {
      std::vector<std::uint32_t> next;
      for (auto v : frontier) {
        for (auto f : vf.of(v)) {
          if (!faces_near.insert(f).second) continue;
          for (auto w : m.faces[f]) {
            if (seen.insert(w).second) next.push_back(w);
          }
        }
      }
      frontier = std::move(next);
    }
    SurfaceMesh sm;
    std::unordered_map<std::uint32_t, VertexIndex> local;
    std::vector<std::uint32_t> global_of;
    auto local_of = [&](std::uint32_t g) {
      auto it = local.find(g);
      if (it != local.end()) return it->second;
      const VertexIndex v = sm.add_vertex(to_cgal(m.vertices[g]));
      local.emplace(g, v);
      global_of.push_back(g);
      return v;
    };
    std::vector<std::uint32_t> sorted_faces(faces_near.begin(), faces_near.end());
    std::sort(sorted_faces.begin(), sorted_faces.end());
    for (auto f : sorted_faces) {
      const auto& t = m.faces[f];
      (void)sm.add_face(local_of(t[0]), local_of(t[1]), local_of(t[2]));  // a non-manifold face is skipped
    }
    const std::size_t local_vertices = sm.number_of_vertices();
    // The border halfedge of this hole: the faces walk loop[0] -> loop[1], the hole runs the other way.
    HalfedgeIndex border;
    bool found = false;
    if (local.count(loop[0]) && local.count(loop[1])) {
      const auto h = sm.halfedge(local[loop[1]], local[loop[0]]);
      if (h.is_valid() && sm.is_border(h)) {
        // The local border must be this hole exactly: faces skipped as non-manifold would widen it, and a
        // patch over a wider border would overlap the mesh.
        std::size_t length = 0;
        bool same = true;
        std::unordered_set<std::uint32_t> members(loop.begin(), loop.end());
        HalfedgeIndex e = h;
        do {
          ++length;
          if (!members.count(global_of[sm.target(e).idx()])) same = false;
          e = sm.next(e);
        } while (e != h && length <= loop.size());
        if (same && length == loop.size()) {
          border = h;
          found = true;
        }
      }
    }
    std::vector<FaceIndex> new_faces;
    std::vector<VertexIndex> new_vertices;
    if (found) {
      try {
        if (p.weights == HoleWeights::cgal) {
          std::get<0>(PMP::triangulate_refine_and_fair_hole(sm, border, std::back_inserter(new_faces), std::back_inserter(new_vertices),
                                                            CGAL::parameters::use_delaunay_triangulation(true)));
        } else {
          PMP::triangulate_and_refine_hole(sm, border, std::back_inserter(new_faces), std::back_inserter(new_vertices),
                                           CGAL::parameters::use_delaunay_triangulation(true));
        }
      } catch (const std::exception& e) {
        logger->debug("hole of {} edges: CGAL: {}", loop.size(), e.what());
        new_faces.clear();
      }
    }
    if (new_faces.empty()) {
      ++rep.failed;
      continue;
    }
    // Back to the mesh: new vertices appended, faces translated.
    std::unordered_map<std::uint32_t, std::uint32_t> global_new;
    std::vector<std::uint32_t> created;
    auto global_index = [&](VertexIndex v) -> std::uint32_t {
      if (v.idx() < local_vertices) return global_of[v.idx()];
      auto it = global_new.find(static_cast<std::uint32_t>(v.idx()));
      if (it != global_new.end()) return it->second;
      const auto g = static_cast<std::uint32_t>(m.vertices.size());
      m.vertices.push_back(from_cgal(sm.point(v)));
      global_new.emplace(static_cast<std::uint32_t>(v.idx()), g);
      created.push_back(g);
      return g;
    };
    std::size_t before = added.size();
    const std::size_t vertices_before = m.vertices.size();
    for (auto f : new_faces) {
      std::array<std::uint32_t, 3> t{};
      std::size_t k = 0;
      for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) {
        if (k < 3) t[k] = global_index(v);
        ++k;
      }
      if (k == 3) added.push_back(t);
    }
    // A patch must not repeat an edge the mesh already has between two of its old vertices (outside the
    // neighbourhood CGAL saw): that edge would get a third face. Such a hole stays open.
    std::unordered_set<std::uint64_t> boundary;
    for (std::size_t i = 0; i < loop.size(); ++i) {
      const auto a = loop[i], b = loop[(i + 1) % loop.size()];
      boundary.insert(a < b ? (std::uint64_t{a} << 32) | b : (std::uint64_t{b} << 32) | a);
    }
    bool clash = false;
    for (std::size_t i = before; i < added.size() && !clash; ++i) {
      // The same triangle as an existing face (a three-edge "hole" that is the other side of a face).
      const auto& t = added[i];
      if (t[0] < vf.offsets.size() - 1 && t[1] < vf.offsets.size() - 1 && t[2] < vf.offsets.size() - 1) {
        for (auto g : vf.of(t[0])) {
          const auto& u = m.faces[g];
          const bool has1 = u[0] == t[1] || u[1] == t[1] || u[2] == t[1];
          const bool has2 = u[0] == t[2] || u[1] == t[2] || u[2] == t[2];
          if (has1 && has2) clash = true;
        }
      }
      for (int e = 0; e < 3 && !clash; ++e) {
        const auto a = added[i][static_cast<std::size_t>(e)], b = added[i][static_cast<std::size_t>((e + 1) % 3)];
        if (a >= vertices_before || b >= vertices_before || a >= vf.offsets.size() - 1 || b >= vf.offsets.size() - 1) continue;
        if (boundary.count(a < b ? (std::uint64_t{a} << 32) | b : (std::uint64_t{b} << 32) | a)) continue;
        for (auto g : vf.of(a)) {
          const auto& u = m.faces[g];
          if (u[0] == b || u[1] == b || u[2] == b) {
            clash = true;
            break;
          }
        }
      }
    }
    if (clash) {
      added.resize(before);
      m.vertices.resize(vertices_before);
      ++rep.failed;
      continue;
    }
    if (p.weights == HoleWeights::paper && !created.empty()) {
      std::vector<Eigen::Vector3d> normals(loop.size());
      std::vector<double> curvature(loop.size());
      for (std::size_t i = 0; i < loop.size(); ++i) {
        Eigen::Vector3d n = Eigen::Vector3d::Zero(), mean = Eigen::Vector3d::Zero();
        double len = 0;
        std::size_t count = 0;
        for (auto f : vf.of(loop[i])) {
          const auto& t = m.faces[f];
          n += (m.vertices[t[1]] - m.vertices[t[0]]).cross(m.vertices[t[2]] - m.vertices[t[0]]);
          for (auto w : t) {
            if (w == loop[i]) continue;
            mean += m.vertices[w];
            len += (m.vertices[w] - m.vertices[loop[i]]).norm();
            ++count;
          }
        }
        normals[i] = n.normalized();
        // Umbrella-operator curvature, in units of the local edge length (dimensionless).
        curvature[i] = count ? (mean / static_cast<double>(count) - m.vertices[loop[i]]).norm() / std::max(len / static_cast<double>(count), 1e-12) : 0.0;
      }
      place_with_paper_weights(m, loop, normals, curvature, created, p);
    }
    rep.faces_added += added.size() - before;
    rep.vertices_added += created.size();
    ++rep.filled;
  }
  m.faces.insert(m.faces.end(), added.begin(), added.end());
  rep.patch_faces.assign(m.faces.size(), 0);
  std::fill(rep.patch_faces.begin() + static_cast<std::ptrdiff_t>(faces_before), rep.patch_faces.end(), 1);
  return rep;
}

Result<void> loop_subdivide_all(TriangleMesh& m, int iterations) {
  if (iterations <= 0 || m.faces.empty()) return {};
  try {
    SurfaceMesh sm = to_surface_mesh(m);
    CGAL::Subdivision_method_3::Loop_subdivision(sm, CGAL::parameters::number_of_iterations(static_cast<unsigned>(iterations)));
    m = from_surface_mesh(sm, m.unit);
  } catch (const std::exception& e) {
    return fail(Errc::internal, "Loop subdivision (CGAL): {}", e.what());
  }
  return {};
}

Result<void> isotropic_remesh(TriangleMesh& m, const RemeshParams& p) {
  if (m.faces.empty()) return {};
  if (!(p.target_edge > 0)) return fail(Errc::invalid_argument, "isotropic remeshing: target edge length must be positive");
  try {
    SurfaceMesh sm = to_surface_mesh(m);
    auto constrained = sm.add_property_map<SurfaceMesh::Edge_index, bool>("e:constrained", false).first;
    if (p.protect_boundary) {
      std::vector<HalfedgeIndex> border;
      PMP::border_halfedges(faces(sm), sm, std::back_inserter(border));
      for (auto h : border) constrained[sm.edge(h)] = true;
    }
    PMP::isotropic_remeshing(faces(sm), p.target_edge, sm,
                             CGAL::parameters::number_of_iterations(static_cast<unsigned>(std::max(1, p.iterations)))
                                 .edge_is_constrained_map(constrained)
                                 .protect_constraints(p.protect_boundary));
    m = from_surface_mesh(sm, m.unit);
  } catch (const std::exception& e) {
    return fail(Errc::internal, "isotropic remeshing (CGAL): {}", e.what());
  }
  return {};
}

}  // namespace lithoscan::processing::mesh
