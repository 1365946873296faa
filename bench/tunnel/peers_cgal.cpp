// SPDX-License-Identifier: GPL-3.0-or-later
// CGAL peer (the only CGAL translation unit of the tunnel benchmark).
#include <algorithm>
#include <chrono>

#include <CGAL/Delaunay_triangulation_3.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Fixed_alpha_shape_3.h>
#include <CGAL/Fixed_alpha_shape_cell_base_3.h>
#include <CGAL/Fixed_alpha_shape_vertex_base_3.h>
#include <CGAL/Triangulation_vertex_base_with_info_3.h>

#include "peers.hpp"

namespace lithoscan::bench {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Vbi = CGAL::Triangulation_vertex_base_with_info_3<std::uint32_t, K>;
using Vb = CGAL::Fixed_alpha_shape_vertex_base_3<K, Vbi>;
using Cb = CGAL::Fixed_alpha_shape_cell_base_3<K>;
using Tds = CGAL::Triangulation_data_structure_3<Vb, Cb>;
using Dt = CGAL::Delaunay_triangulation_3<K, Tds>;
using Shape = CGAL::Fixed_alpha_shape_3<Dt>;
using Clock = std::chrono::steady_clock;

}  // namespace

PeerMesh cgal_fixed_alpha_shape(const std::vector<Eigen::Vector3d>& points, double alpha, bool collect_complex) {
  const Eigen::Vector3d origin = points.empty() ? Eigen::Vector3d::Zero() : points.front();
  std::vector<std::pair<K::Point_3, std::uint32_t>> input;
  input.reserve(points.size());
  for (std::uint32_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d q = points[i] - origin;
    input.emplace_back(K::Point_3(q.x(), q.y(), q.z()), i);
  }
  const auto t0 = Clock::now();
  Shape shape(input.begin(), input.end(), alpha * alpha);
  std::vector<Shape::Facet> facets;
  shape.get_alpha_shape_facets(std::back_inserter(facets), Shape::REGULAR);
  shape.get_alpha_shape_facets(std::back_inserter(facets), Shape::SINGULAR);
  PeerMesh m;
  m.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  m.vertices = points;
  m.source.resize(points.size());
  for (std::uint32_t i = 0; i < points.size(); ++i) m.source[i] = i;
  for (const auto& f : facets) {
    std::array<std::uint32_t, 3> t{};
    for (int k = 0; k < 3; ++k) t[static_cast<std::size_t>(k)] = f.first->vertex((f.second + k + 1) % 4)->info();
    m.faces.push_back(t);
  }
  std::vector<Shape::Facet> interior;
  shape.get_alpha_shape_facets(std::back_inserter(interior), Shape::INTERIOR);
  m.interior_facets = interior.size();
  if (collect_complex) {
    for (const auto* list : {&facets, &interior}) {
      for (const auto& f : *list) {
        std::array<std::uint32_t, 3> t{};
        for (int k = 0; k < 3; ++k) t[static_cast<std::size_t>(k)] = f.first->vertex((f.second + k + 1) % 4)->info();
        std::sort(t.begin(), t.end());
        m.complex_facets.push_back(t);
      }
    }
    std::sort(m.complex_facets.begin(), m.complex_facets.end());
  }
  return m;
}

}  // namespace lithoscan::bench
