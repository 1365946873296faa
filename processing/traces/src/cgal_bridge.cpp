// SPDX-License-Identifier: GPL-3.0-or-later
#include "cgal_bridge.hpp"

#include <CGAL/Delaunay_triangulation_2.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/Surface_mesh_parameterization/LSCM_parameterizer_3.h>
#include <CGAL/Surface_mesh_parameterization/parameterize.h>
#include <CGAL/Triangulation_vertex_base_with_info_2.h>
#include <CGAL/boost/graph/helpers.h>

#include <algorithm>
#include <utility>

namespace lithoscan::processing::traces::detail {

namespace {
using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Vb = CGAL::Triangulation_vertex_base_with_info_2<std::uint32_t, K>;
using Tds = CGAL::Triangulation_data_structure_2<Vb>;
using Delaunay = CGAL::Delaunay_triangulation_2<K, Tds>;
}  // namespace

Result<std::vector<std::array<std::uint32_t, 3>>> delaunay_2d(const std::vector<Eigen::Vector2d>& points,
                                                               std::vector<std::uint32_t>& duplicate_of) {
  std::vector<std::pair<K::Point_2, std::uint32_t>> input;
  input.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) input.emplace_back(K::Point_2(points[i].x(), points[i].y()), static_cast<std::uint32_t>(i));
  Delaunay dt;
  try {
    dt.insert(input.begin(), input.end());
  } catch (const std::exception& e) {
    return fail(Errc::internal, "Delaunay triangulation failed: {}", e.what());
  }
  if (dt.dimension() < 2) return fail(Errc::invalid_argument, "the points are collinear on their best-fit plane: nothing to triangulate");
  duplicate_of.assign(points.size(), std::numeric_limits<std::uint32_t>::max());
  for (auto v = dt.finite_vertices_begin(); v != dt.finite_vertices_end(); ++v) duplicate_of[v->info()] = v->info();
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (duplicate_of[i] != std::numeric_limits<std::uint32_t>::max()) continue;
    duplicate_of[i] = dt.nearest_vertex(input[i].first)->info();
  }
  std::vector<std::array<std::uint32_t, 3>> faces;
  faces.reserve(static_cast<std::size_t>(dt.number_of_faces()));
  for (auto f = dt.finite_faces_begin(); f != dt.finite_faces_end(); ++f) {
    faces.push_back({f->vertex(0)->info(), f->vertex(1)->info(), f->vertex(2)->info()});
  }
  return faces;
}

Result<std::vector<Eigen::Vector2d>> lscm_cgal(const std::vector<Eigen::Vector3d>& vertices,
                                               const std::vector<std::array<std::uint32_t, 3>>& faces) {
  using Point_3 = K::Point_3;
  using Point_2 = K::Point_2;
  using Mesh = CGAL::Surface_mesh<Point_3>;
  using VD = Mesh::Vertex_index;
  namespace SMP = CGAL::Surface_mesh_parameterization;
  Mesh mesh;
  std::vector<VD> vd;
  vd.reserve(vertices.size());
  for (const auto& v : vertices) vd.push_back(mesh.add_vertex(Point_3(v.x(), v.y(), v.z())));
  for (const auto& f : faces) {
    if (mesh.add_face(vd[f[0]], vd[f[1]], vd[f[2]]) == Mesh::null_face()) {
      return fail(Errc::invalid_argument, "the mesh is not a manifold (an edge with more than two faces, or faces of "
                                          "opposite orientation): it cannot be unwrapped");
    }
  }
  Mesh::Halfedge_index border = Mesh::null_halfedge();
  for (auto h : mesh.halfedges()) {
    if (mesh.is_border(h)) {
      border = h;
      break;
    }
  }
  if (border == Mesh::null_halfedge()) return fail(Errc::internal, "LSCM: the component has no border (it should have been cut)");
  auto uv = mesh.add_property_map<VD, Point_2>("v:uv", Point_2(0, 0)).first;
  SMP::LSCM_parameterizer_3<Mesh> parameterizer;
  SMP::Error_code status = SMP::OK;
  try {
    status = SMP::parameterize(mesh, parameterizer, border, uv);
  } catch (const std::exception& e) {
    return fail(Errc::internal, "LSCM failed: {}", e.what());
  }
  if (status != SMP::OK) return fail(Errc::invalid_argument, "LSCM failed: {}", SMP::get_error_message(status));
  std::vector<Eigen::Vector2d> out(vertices.size());
  for (std::size_t i = 0; i < vd.size(); ++i) out[i] = {uv[vd[i]].x(), uv[vd[i]].y()};
  return out;
}

}  // namespace lithoscan::processing::traces::detail
