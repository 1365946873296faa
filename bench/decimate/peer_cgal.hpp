// SPDX-License-Identifier: GPL-3.0-or-later
// The peer of the bounded edge collapse (bench_decimate): CGAL's Surface_mesh_simplification, in its own
// translation unit (peer_cgal.cpp), never linked into the product.
#pragma once

#include <cstdint>

#include "lithoscan/core/geometry.hpp"

namespace lithoscan::bench {

struct CgalDecimation {
  TriangleMesh mesh;
  double seconds = 0.0;          // the edge collapse alone
  double convert_seconds = 0.0;  // TriangleMesh -> Surface_mesh -> TriangleMesh
  std::uint64_t removed_edges = 0;
};
// Edge collapse with Lindstrom-Turk cost and placement, stopped at `target_faces` faces (the face-count
// ratio stop predicate), border edges constrained.
CgalDecimation cgal_edge_collapse(const TriangleMesh& m, std::uint64_t target_faces);

}  // namespace lithoscan::bench
