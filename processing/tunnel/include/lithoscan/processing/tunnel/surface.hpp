// SPDX-License-Identifier: GPL-3.0-or-later
// Alpha-shape reconstruction of the tunnel surface and its optimisation (paper 001, sections 2.2-2.2.6).
//
// The surface is a sheet around the design, so it has a natural parameter domain: chainage s and the
// developed length u along the profile. The reconstruction triangulates the points in that domain (2D
// Delaunay, below) and keeps the triangles whose smallest circumscribed ball in 3D has radius <= alpha:
// the surface triangles of the 3D alpha complex that a ball of radius alpha can touch at their three
// corners, for a sheet sampled densely relative to alpha. By construction the mesh is a manifold with
// boundary, single-sided and consistently oriented (normals towards the tunnel axis), which
// pcl::ConcaveHull's boundary of alpha tetrahedra is not. The optimisation fills the holes the data
// supports (no points were seen beyond the design there: scan shadows behind clutter), refines them
// with points interpolated on the surface, leaves real openings (points seen beyond the design: niches,
// cross passages) open. Bow-tie vertices are split in both cases.
//
// Pure functions; delaunay() and reconstruct_surface() are re-entrant.
#pragma once

#include <cstdint>
#include <functional>
#include <span>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "lithoscan/core/geometry.hpp"
#include "lithoscan/models/tunnel_design.hpp"

namespace lithoscan::processing::tunnel {

// Delaunay triangulation of points in the plane: sweep-hull insertion in order of distance from a seed
// circumcentre, Lawson flips to restore the empty-circle property. Duplicate points are skipped.
struct Delaunay2D {
  std::vector<std::uint32_t> triangles;  // 3 vertex indices per triangle, counter-clockwise
  std::vector<std::int32_t> halfedges;   // per half-edge 3t+k (from triangles[3t+k] to the next corner): the twin, or -1 on the hull
  std::vector<std::uint32_t> hull;       // hull vertices, counter-clockwise
  std::size_t skipped = 0;               // points not inserted (duplicates)
  [[nodiscard]] std::size_t size() const noexcept { return triangles.size() / 3; }
};
Delaunay2D delaunay(std::span<const Eigen::Vector2d> points);

// Per parameter cell: were points seen beyond the filter band outside the design (an opening)?
struct EvidenceGrid {
  double s0 = 0, u0 = 0, cell = 0.25;
  int ns = 0, nu = 0;
  std::vector<std::uint8_t> outside;  // 1 where a point lay too far outside
  [[nodiscard]] bool at(double s, double u) const noexcept;
  void mark(double s, double u) noexcept;
};

struct SurfaceParams {
  double alpha_m = 0.2;            // ball radius (the paper: 0.12 - 0.3 m)
  bool optimize = true;            // hole filling and refinement
  double hole_max_m = 3.0;         // largest hole (extent along s or u) that is filled
  double opening_evidence = 0.15;  // holes with this fraction of samples seeing points beyond the design stay open
  double refine_spacing_m = 0.0;   // spacing of the points added in filled holes (0: alpha / 2)
};

struct SurfaceInput {
  std::span<const Eigen::Vector3d> points;
  std::span<const float> s, u, deviation;  // per point: chainage, developed length, deviation
  const TunnelDesign* design = nullptr;
  const EvidenceGrid* evidence = nullptr;  // may be null: every hole counts as a scan shadow
};

struct SurfaceResult {
  TriangleMesh mesh;                     // metres; scalars["deviation"] per vertex
  std::vector<std::int64_t> source;      // per mesh vertex: the input point, or -1 for an inserted point
  std::uint64_t delaunay_triangles = 0;
  std::uint64_t alpha_faces = 0;         // before the optimisation
  std::uint64_t holes = 0, holes_filled = 0, holes_open_openings = 0, holes_open_too_large = 0;
  std::uint64_t inserted_points = 0, bowties_split = 0;
  double triangulate_s = 0, alpha_s = 0, optimize_s = 0;
  [[nodiscard]] nlohmann::json to_json() const;
};

SurfaceResult reconstruct_surface(const SurfaceInput& input, const SurfaceParams& params);

// The mesh checks (check_manifold, measure_quality), the circumradius and the kd-tree are the mesh
// toolkit's: lithoscan/processing/mesh.hpp and mesh/kdtree.hpp.

}  // namespace lithoscan::processing::tunnel
