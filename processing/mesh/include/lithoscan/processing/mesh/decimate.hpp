// SPDX-License-Identifier: GPL-3.0-or-later
// Mesh decimation sized by the information (issue 23): quadric-error-metric edge collapse (M. Garland and
// P. S. Heckbert, "Surface simplification using quadric error metrics", SIGGRAPH 1997) under a hard
// geometric bound, and the symmetric vertex Hausdorff distance between two meshes that measures it.
//
// The bound. Every vertex of the input ("original") mesh is kept assigned to one face of the current mesh,
// the nearest of those the collapses left near it, and every collapse (a, b) -> p is accepted only if
//   - every original vertex assigned to a face around a or b is within `tolerance` of one of the faces
//     around p after the collapse, or else of a face just outside them (around their rim vertices; it is
//     then assigned to the nearest of those), and
//   - p is within `tolerance` of an original face (p = a or b: it is already, as vertices never move
//     otherwise).
// So, by construction, every original vertex is within `tolerance` of the decimated surface and every
// decimated vertex within `tolerance` of the original surface: the symmetric vertex Hausdorff distance
// (what hausdorff() measures) is at most `tolerance`. The distances are point-to-triangle (the closest
// point of C. Ericson, "Real-Time Collision Detection", 2005, section 5.1.5).
//
// Topology. A collapse keeps the mesh a manifold of the same topology: the link condition (T. K. Dey et
// al., "Topology preserving edge contraction", 1999: the common neighbours of a and b are exactly the
// two opposite vertices of the edge), no vertex left of valence below 3, no face that turns over (its
// normal against the one before) or becomes a needle. Vertices on a boundary edge or a non-manifold
// edge or vertex do not move and are never removed (an interior neighbour may collapse onto them), so
// boundary loops (the cuts by the imaged volume) keep every vertex and edge.
//
// Order. Costs are the quadric errors of the optimal placement (the 3 x 3 solve of the paper, or the
// best of the two ends and the midpoint where it is ill-conditioned), collapsed in passes under a rising
// threshold (the passes of a multiple-choice scheme: within a pass, edges in a ring already changed wait
// for the next), so that the cheapest collapses go first without a global heap. Flat arrays throughout.
//
// Threads (issue 23): decimate() splits the mesh into slabs along z decimated side by side on the
// workers (lithoscan::parallel_for), the vertices within two edges of a vertex shared with another slab
// locked, so that no two threads touch the same face or vertex; then one thread unlocks that band and
// runs the same passes over the faces near it (the seams). The bound and the topology tests are the same
// in both phases, so the guarantees above hold for the whole mesh. hausdorff() uses parallel_for.
#pragma once

#include <cstdint>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/geometry.hpp"

namespace lithoscan::processing::mesh {

struct DecimateParams {
  double tolerance = 0.1;     // the bound, in the mesh's units (the caller scales voxels by the voxel size)
  std::uint64_t target_faces = 0;  // stop once this few faces are left (0: as far as the bound allows)
  double min_compactness = 0.05;   // a new face less compact (4 sqrt(3) area / sum of squared edges, 1 for
                                   // equilateral) than this and than the faces it replaces is refused
  double max_normal_turn_deg = 60.0;  // a face that turns more than this is refused (a fold)
  int max_passes = 40;
  // Blocks decimated side by side (slabs along z of equal face counts, the vertices within two edges of
  // another block locked), then the seams between them on one thread. 0: twice the workers (one block,
  // i.e. serial, on one worker, with target_faces, or under ~50,000 faces a block); 1: serial.
  int blocks = 0;
  // An edge refused this many times (each time its ring had changed since) is not tried again (0: no
  // limit). Most refusals repeat: the bound refuses an edge for the surface around it.
  int max_refusals = 0;
  // The passes without a cost threshold stop after one whose collapses were fewer than this share of
  // its tries (or than 0.1 % of the faces).
  double min_success = 0.01;
};

struct DecimateReport {
  std::uint64_t faces_before = 0, faces_after = 0, vertices_before = 0, vertices_after = 0;
  std::uint64_t collapses = 0, passes = 0;
  std::uint64_t blocks = 1, seam_faces = 0;  // seam_faces: the faces the seam passes went over
  double setup_seconds = 0.0;  // adjacency, locks and quadrics, before the first pass
  double block_seconds = 0.0;                // until the blocks were done (0 when serial)
  // Where the time goes: per pass its cost threshold (negative: none), the collapses tried and made, and
  // the seconds; `pass_log` the serial (or seam) passes, `block_passes` the blocks' (summed per pass,
  // the slowest block's seconds).
  struct Pass {
    double threshold = 0.0;
    std::uint64_t attempts = 0, collapses = 0;
    double seconds = 0.0;
  };
  std::vector<Pass> pass_log, block_passes;
  std::uint64_t locked_vertices = 0;  // on a boundary or non-manifold: kept in place
  // Collapses refused, by the first test that refused them.
  std::uint64_t refused_link = 0, refused_fold = 0, refused_bound = 0;
  double tolerance = 0.0;
  double bound_max = 0.0;  // the largest original-vertex-to-surface distance the checks accepted
  double seconds = 0.0;
  [[nodiscard]] nlohmann::json to_json() const;
};

// Decimates `m` in place (vertices and faces; normals, colours and scalars are dropped, as they no longer
// match: the caller computes them again). Faces with a repeated vertex are dropped first. `full`, when
// given, receives the mesh it started from (vertices and faces, those faces dropped), moved rather than
// copied (what the Hausdorff measurement needs, without a third copy of the full resolution in memory).
DecimateReport decimate(TriangleMesh& m, const DecimateParams& params, TriangleMesh* full = nullptr);

// The symmetric vertex Hausdorff distance: the largest distance of a vertex of either mesh to the other
// mesh's surface (point-to-triangle, through a uniform grid of the triangles). Vertices no face uses are
// left out. Both directions are reported.
struct HausdorffReport {
  double a_to_b = 0.0, b_to_a = 0.0;
  double mean_a_to_b = 0.0, mean_b_to_a = 0.0;
  double seconds = 0.0;
  [[nodiscard]] double symmetric() const noexcept { return a_to_b > b_to_a ? a_to_b : b_to_a; }
  [[nodiscard]] nlohmann::json to_json() const;
};
HausdorffReport hausdorff(const TriangleMesh& a, const TriangleMesh& b);

// The squared distance from p to the triangle (a, b, c) (Ericson's closest point on a triangle).
double point_triangle_distance2(const Eigen::Vector3d& p, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                const Eigen::Vector3d& c) noexcept;

}  // namespace lithoscan::processing::mesh
