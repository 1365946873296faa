// SPDX-License-Identifier: GPL-3.0-or-later
// The CGAL mesh operations (all in one translation unit, src/cgal.cpp, so that CGAL's templates are compiled
// once): hole filling with triangulate_refine_and_fair_hole (Liepa's weights over a Delaunay search space,
// then refinement and fairing), optionally placing the new vertices with paper 000's weight rules
// (eqs. 2-6); Loop subdivision of a whole mesh (Subdivision_method_3); isotropic remeshing (for the
// comparison with the eq. 8 optimisation). Called by processing/confocal from finish(); reentrant.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/mesh.hpp"

namespace lithoscan::processing::mesh {

enum class HoleWeights : std::uint8_t {
  cgal,   // CGAL's fairing (cotangent Laplacian, continuity 1) positions the new vertices
  paper,  // eqs. 2-6: each new vertex is the blend of its projections onto the tangent planes of the hole's
          // boundary vertices, weighted by w(v) = w_k + w_n + w_d + sum w_l over 1 / distance^2
};

struct HoleFillParams {
  std::size_t max_boundary_edges = 120;  // holes with more boundary edges are left open and reported
  double max_diameter = 0.0;             // and holes wider than this (unit of the mesh; 0 = no bound)
  // Loops lying (for at least `cut_share` of their vertices) within `cut_distance` of a face of `volume`
  // are where the imaged volume cuts a pore: they are not holes and stay open.
  Eigen::AlignedBox3d volume;
  double cut_distance = 1e-6;
  double cut_share = 0.5;
  int rings = 3;                         // neighbourhood taken with each hole (for the fairing)
  HoleWeights weights = HoleWeights::cgal;
  double lambda_k = 1.0, lambda_n = 1.0, lambda_d = 1.0, lambda_l = 1.0;  // eqs. 2-5
  [[nodiscard]] nlohmann::json to_json() const;
};

struct HoleFillReport {
  std::uint64_t loops = 0;         // boundary loops found
  std::uint64_t volume_cuts = 0;   // of them, cuts by the imaged volume (not holes)
  std::uint64_t holes = 0;         // the others
  std::uint64_t filled = 0;
  std::uint64_t left_open = 0;     // larger than the bound
  std::uint64_t failed = 0;        // CGAL found no triangulation
  std::uint64_t degenerate = 0;    // loops of fewer than 3 edges (slits, open chains): left open, counted in holes
  std::uint64_t faces_added = 0, vertices_added = 0;
  std::vector<std::uint8_t> patch_faces;  // per face of the mesh after filling: 1 = added by the filler
  [[nodiscard]] nlohmann::json to_json() const;
};

// Fills the holes of `mesh` in place (vertices and faces; other attributes are dropped, as they are
// recomputed afterwards). `topology`, when given, must describe `mesh` as it is passed in.
Result<HoleFillReport> fill_holes(TriangleMesh& mesh, const HoleFillParams& params, const Topology* topology = nullptr);

// CGAL Loop subdivision of the whole mesh (eq. 7's weights), `iterations` times.
Result<void> loop_subdivide_all(TriangleMesh& mesh, int iterations);

struct RemeshParams {
  double target_edge = 1.0;  // unit of the mesh
  int iterations = 3;
  bool protect_boundary = true;
};
// CGAL isotropic remeshing (split, collapse, flip, tangential relaxation, projection).
Result<void> isotropic_remesh(TriangleMesh& mesh, const RemeshParams& params);

}  // namespace lithoscan::processing::mesh
