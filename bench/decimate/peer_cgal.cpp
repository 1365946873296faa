// SPDX-License-Identifier: GPL-3.0-or-later
// CGAL Surface_mesh_simplification::edge_collapse with Lindstrom-Turk cost and placement (the peer of
// processing/mesh/decimate.hpp). The only CGAL translation unit of bench_decimate.
#include "peer_cgal.hpp"

#include <chrono>

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/Constrained_placement.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/Count_stop_predicate.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/LindstromTurk_cost.h>
#include <CGAL/Surface_mesh_simplification/Policies/Edge_collapse/LindstromTurk_placement.h>
#include <CGAL/Surface_mesh_simplification/edge_collapse.h>

namespace lithoscan::bench {
namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
namespace SMS = CGAL::Surface_mesh_simplification;
using Clock = std::chrono::steady_clock;

// Border edges stay (as the bounded collapse keeps boundary vertices).
struct BorderIsConstrained {
  using key_type = SurfaceMesh::Edge_index;
  using value_type = bool;
  using reference = bool;
  using category = boost::readable_property_map_tag;
  const SurfaceMesh* sm = nullptr;
  friend bool get(const BorderIsConstrained& m, key_type e) { return m.sm->is_border(e); }
};

}  // namespace

CgalDecimation cgal_edge_collapse(const TriangleMesh& m, std::uint64_t target_faces) {
  CgalDecimation out;
  auto t0 = Clock::now();
  SurfaceMesh sm;
  sm.reserve(m.vertices.size(), 3 * m.faces.size() / 2, m.faces.size());
  std::vector<SurfaceMesh::Vertex_index> vs;
  vs.reserve(m.vertices.size());
  for (const auto& v : m.vertices) vs.push_back(sm.add_vertex(Point(v.x(), v.y(), v.z())));
  for (const auto& f : m.faces) sm.add_face(vs[f[0]], vs[f[1]], vs[f[2]]);
  out.convert_seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  t0 = Clock::now();
  SMS::Count_stop_predicate<SurfaceMesh> stop(static_cast<std::size_t>(3 * target_faces / 2));  // edges left
  const BorderIsConstrained constrained{&sm};
  SMS::Constrained_placement<SMS::LindstromTurk_placement<SurfaceMesh>, BorderIsConstrained> placement(constrained);
  const auto removed = SMS::edge_collapse(sm, stop,
                                          CGAL::parameters::edge_is_constrained_map(constrained)
                                              .get_cost(SMS::LindstromTurk_cost<SurfaceMesh>())
                                              .get_placement(placement));
  out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  out.removed_edges = static_cast<std::uint64_t>(removed);
  t0 = Clock::now();
  sm.collect_garbage();
  out.mesh.unit = m.unit;
  out.mesh.vertices.reserve(sm.number_of_vertices());
  for (auto v : sm.vertices()) {
    const auto& p = sm.point(v);
    out.mesh.vertices.emplace_back(p.x(), p.y(), p.z());
  }
  out.mesh.faces.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) {
    std::array<std::uint32_t, 3> t{};
    int k = 0;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) {
      if (k < 3) t[static_cast<std::size_t>(k)] = static_cast<std::uint32_t>(v.idx());
      ++k;
    }
    out.mesh.faces.push_back(t);
  }
  out.convert_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
  return out;
}

}  // namespace lithoscan::bench
