// SPDX-License-Identifier: GPL-3.0-or-later
// The one mesh toolkit of the processing back ends (confocal pores, tunnel linings, rock-slope traces):
// topology (incident faces, edge counts, boundary loops, the manifold check), quality figures, clean-up,
// vertex normals, Loop subdivision of a region (paper 000 eq. 7) and the energy-minimisation optimisation
// of eq. (8). Plain C++ (no CGAL/PCL); the CGAL operations (hole filling, whole-mesh subdivision,
// isotropic remeshing) are in cgal.hpp, the kd-tree in mesh/kdtree.hpp. Functions are reentrant; those
// that take a mesh by reference change only that mesh. Heavy loops use lithoscan::parallel_for.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <string_view>
#include <utility>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "lithoscan/core/geometry.hpp"

namespace lithoscan::processing::mesh {

using Face = std::array<std::uint32_t, 3>;

// The area of a triangle, and its circumradius (infinite for a degenerate one).
double triangle_area(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) noexcept;
double circumradius(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) noexcept;
// An undirected edge as one 64-bit key (smaller vertex in the high half).
[[nodiscard]] constexpr std::uint64_t edge_key(std::uint32_t a, std::uint32_t b) noexcept {
  return a < b ? (std::uint64_t{a} << 32) | b : (std::uint64_t{b} << 32) | a;
}

// The topology functions take the faces as a span and the vertex count, so that a back end's own mesh
// type (traces' WorkMesh) is described without a copy; the TriangleMesh overloads are shorthands.

// An allocator whose construct() without a value leaves the element uninitialised: resize() then only
// maps the memory, and the first write faults each page in, on whichever thread writes it.
template <class T>
struct UninitialisedAllocator : std::allocator<T> {
  using std::allocator<T>::allocator;
  template <class U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
};

// Vertex -> incident faces, compressed (faces of vertex v are faces[offsets[v] .. offsets[v + 1])), each
// list in face order.
struct VertexFaces {
  std::vector<std::uint32_t> offsets;
  // Every element written by the constructor's parallel fill, which also faults the pages in on both
  // threads: without zeroing it first on one thread, the finish's topology stage on a surface-rich stack
  // (316 MB for 27.7 M faces) took 0.86-0.93 s in place of 1.10-1.13 (issue 23, docs/benchmarks-log.md).
  std::vector<std::uint32_t, UninitialisedAllocator<std::uint32_t>> faces;
  explicit VertexFaces(const TriangleMesh& m);
  VertexFaces(std::size_t vertex_count, std::span<const Face> mesh_faces);
  [[nodiscard]] std::span<const std::uint32_t> of(std::size_t v) const {
    return {faces.data() + offsets[v], offsets[v + 1] - offsets[v]};
  }
};

struct EdgeCounts {
  std::uint64_t edges = 0;
  std::uint64_t boundary = 0;       // edges of one face
  std::uint64_t non_manifold = 0;   // edges of three faces or more
  std::uint64_t inconsistent = 0;   // two faces that walk the edge the same way (orientation flips)
};
EdgeCounts count_edges(const TriangleMesh& m, const VertexFaces& vf);
EdgeCounts count_edges(std::span<const Face> faces, const VertexFaces& vf);

// Everything the later stages ask about the connectivity, found in one parallel pass: incident faces, edge
// counts, the boundary edges (directed as their one face walks them) and the vertices that touch a
// boundary or non-manifold edge. Valid until the faces change.
struct Topology {
  VertexFaces vf;
  EdgeCounts counts;
  std::vector<std::array<std::uint32_t, 2>> boundary_edges;
  std::vector<std::uint8_t> on_boundary;  // per vertex
  explicit Topology(const TriangleMesh& m);
  Topology(std::size_t vertex_count, std::span<const Face> faces);
  // Frees the incident faces (vf: 4 bytes a corner and a vertex, the bulk of it). Afterwards only
  // counts, boundary_edges and on_boundary are valid: what measure_quality and boundary_loops read.
  void release_incidence();
};

// The manifold check (used for our meshes and the peers' alike). Faces with a repeated vertex are
// counted as degenerate and otherwise left out; the edge figures are those of Topology.
struct ManifoldReport {
  std::uint64_t faces = 0, vertices_used = 0;
  std::uint64_t boundary_edges = 0, interior_edges = 0;
  std::uint64_t non_manifold_edges = 0;        // shared by more than two faces
  std::uint64_t inconsistent_edges = 0;        // two faces that traverse the edge in the same direction
  std::uint64_t non_manifold_vertices = 0;     // more than one fan of faces around the vertex
  std::uint64_t duplicate_faces = 0, degenerate_faces = 0;
  [[nodiscard]] bool manifold() const noexcept {
    return non_manifold_edges == 0 && inconsistent_edges == 0 && non_manifold_vertices == 0 && duplicate_faces == 0;
  }
  [[nodiscard]] nlohmann::json to_json() const;
};
// `topology`, when given, must describe `m` (it saves recomputing it).
ManifoldReport check_manifold(const TriangleMesh& m, const Topology* topology = nullptr);
ManifoldReport check_manifold(std::size_t vertex_count, std::span<const Face> faces, const Topology* topology = nullptr);

// Faces in connected components through shared edges: per face its component, components numbered in the
// order of their first face; each component is walked depth first from that face.
struct FaceComponents {
  std::vector<std::uint32_t> of_face;
  std::size_t count = 0;
};
FaceComponents face_components(std::span<const Face> faces, const VertexFaces& vf);

// Gives each further fan of faces around a vertex its own copy of the vertex: the faces around v are
// joined through their edges (v, w) unless the edge is in `seams` (edge_key values). Looks at the
// vertices in `candidates` and the ends of the seams, in ascending order; copies are numbered from
// vertex_count on, in that order. Returns, per copy, the vertex it copies (so that the caller copies its
// per-vertex attributes). With no seams this splits "bow-tie" vertices, so that the mesh is a manifold.
std::vector<std::uint32_t> split_fans(std::size_t vertex_count, std::vector<Face>& faces, std::span<const std::uint32_t> candidates,
                                      std::span<const std::uint64_t> seams = {});

struct Quality {
  std::uint64_t vertices = 0, faces = 0;
  double min_angle_deg = 0.0;         // smallest angle of any triangle
  double mean_min_angle_deg = 0.0;    // mean over triangles of their smallest angle
  double share_min_angle_below_10 = 0.0;  // of triangles
  double share_min_angle_below_20 = 0.0;
  double max_aspect_ratio = 0.0;      // longest edge / (2 sqrt(3) inradius): 1 for equilateral
  double mean_aspect_ratio = 0.0;
  double p99_aspect_ratio = 0.0;
  std::uint64_t degenerate_faces = 0; // zero area
  EdgeCounts edges;
  std::uint64_t boundary_loops = 0;
  double area = 0.0;                  // unit^2
  double mean_edge_length = 0.0;
  // With QualityOptions::distribution only (they keep two floats a face): radius ratio 2 r_in / r_circ
  // (1 equilateral, 0 degenerate), its mean and 5th percentile; the median of the smallest angles.
  bool distribution = false;
  double radius_ratio_mean = 0.0, radius_ratio_p05 = 0.0, median_min_angle_deg = 0.0;
  [[nodiscard]] nlohmann::json to_json() const;  // the three with `distribution` only
};
struct QualityOptions {
  bool distribution = false;
};
// `topology`, when given, must describe `m` (it saves recomputing it).
Quality measure_quality(const TriangleMesh& m, const Topology* topology = nullptr, QualityOptions options = {});

// Closed loops of boundary edges (edges of one face), each as vertex indices in the order the faces walk
// them (so a hole in an outward-oriented mesh runs clockwise seen from outside).
std::vector<std::vector<std::uint32_t>> boundary_loops(const TriangleMesh& m, const VertexFaces& vf);
std::vector<std::vector<std::uint32_t>> boundary_loops(const Topology& topology);

// Drops faces with a repeated vertex or (near) zero area (less than `min_area` unit^2); returns how many.
std::size_t remove_degenerate_faces(TriangleMesh& m, double min_area = 0.0);
// Drops vertices no face uses, keeping normals, colours and scalars aligned; returns the old -> new map
// (UINT32_MAX for dropped vertices).
std::vector<std::uint32_t> remove_unreferenced_vertices(TriangleMesh& m);
// Keeps connected components (through shared vertices) of at least `min_faces` faces; returns faces dropped.
std::size_t remove_small_components(TriangleMesh& m, std::size_t min_faces);
// The same for a mesh that grows by appended faces (the streamed marching cubes): the faces are joined
// into components as they come (union-find over the vertices), so that only the count and the removal are
// left for the end. remove_small() may be given the mesh with some of the added faces removed (degenerate
// ones): components are then joined through them still. It ends the use (the numbering changes).
class Components {
 public:
  void add_faces(const TriangleMesh& m, std::size_t face_begin, std::size_t face_end);
  std::size_t remove_small(TriangleMesh& m, std::size_t min_faces);

 private:
  std::uint32_t find(std::uint32_t x);
  std::vector<std::uint32_t> parent_;
};

// Per vertex, the sum of its faces' normals (not normalised), in face order: weighted by area (the cross
// product (p1 - p0) x (p2 - p0)), or by the corner's angle (unit face normal times the angle; faces
// of zero area add nothing). Serial.
enum class NormalWeights { area, angle };
std::vector<Eigen::Vector3d> vertex_normal_sums(std::span<const Eigen::Vector3d> vertices, std::span<const Face> faces,
                                                NormalWeights weights);
// Area-weighted vertex normals (unit; zero for isolated vertices). With `vf` (which must describe `m`)
// each vertex sums its own faces, in parallel and without a scratch array; the sums are in face order
// either way, so the normals are the same to the bit.
void compute_vertex_normals(TriangleMesh& m, const VertexFaces* vf = nullptr);
// The same area-weighted normals summed in place in m.normals (float, one serial pass over the faces in
// their order): no incidence lists and no scratch memory, for a finish that has freed the connectivity
// to lower its peak. Equal to compute_vertex_normals within float rounding of the sums.
void compute_vertex_normals_in_place(TriangleMesh& m);

// Loop subdivision (paper eq. 7: beta(n) = (5/8 - (3/8 + cos(2 pi / n) / 4)^2) / n) of the selected faces,
// `iterations` times. Selected faces split 1:4; unselected neighbours split 1:2 or 1:3 so the mesh stays
// conforming ("red-green"); vertices and edges on the border of the region or on a mesh boundary keep their
// place (edge points at the midpoint), so the rest of the mesh does not move. Colours and scalars of new
// vertices are the average of the edge's ends. `selected` is per face and updated to the new faces.
struct SubdivideReport {
  std::uint64_t faces_before = 0, faces_after = 0, vertices_added = 0;
};
SubdivideReport loop_subdivide(TriangleMesh& m, std::vector<std::uint8_t>& selected, int iterations);

// Energy minimisation of paper eq. (8): E = alpha E_area + beta E_edge + gamma E_angle + delta E_shape,
//   E_area  = sum_f (A_f / mean A - 1)^2             (area uniformity)
//   E_edge  = sum_e (l_e / mean l - 1)^2             (edge-length uniformity)
//   E_angle = sum_f sum_corners (theta - pi/3)^2     (angles toward 60 degrees, so the smallest grows)
//   E_shape = sum_v (((x - x0) . n0)^2 + eps |x - x0|^2) / mean l^2   (stay on the original surface;
//             the normal part is also enforced: steps are projected into the tangent plane at x0)
// minimised over vertex positions by preconditioned gradient descent with a backtracking step; stops when
// the relative decrease of E in an iteration is below `tolerance` or after `max_iterations`. Boundary
// vertices (and those flagged in `fixed`) do not move. The scope says which vertices move: `bad`, those of
// triangles whose smallest angle is below `bad_angle_deg`; `bad_ring`, also the vertices of the triangles
// around them; `all`, every vertex.
enum class OptimizeScope { bad, bad_ring, all };
std::string_view optimize_scope_name(OptimizeScope s) noexcept;
struct OptimizeParams {
  double alpha = 0.2, beta = 0.5, gamma = 1.0, delta = 4.0;
  double tangential_eps = 0.05;
  int max_iterations = 8;
  double tolerance = 1e-3;
  OptimizeScope scope = OptimizeScope::bad_ring;
  double bad_angle_deg = 25.0;
  Eigen::AlignedBox3d bounds;  // when set, vertices stay inside (the imaged volume)
  [[nodiscard]] nlohmann::json to_json() const;
};
struct OptimizeReport {
  int iterations = 0;
  double energy_before = 0.0, energy_after = 0.0;
  std::array<double, 4> terms_before{}, terms_after{};  // area, edge, angle, shape (unweighted)
  std::uint64_t moving_vertices = 0;
  double max_displacement = 0.0;  // unit
  // Passes over the region's faces (each the energy and its gradient), and their trial steps rejected.
  std::uint64_t face_passes = 0, rejected_steps = 0, faces_evaluated = 0;
  [[nodiscard]] nlohmann::json to_json() const;
};
OptimizeReport optimize_energy(TriangleMesh& m, const OptimizeParams& params, std::span<const std::uint8_t> fixed = {},
                               const Topology* topology = nullptr);

namespace detail {
// The unweighted terms of eq. 8 for one face (area and angle terms as in E_area and E_angle; edge: half
// of the sum over its three edges, as each edge has two faces) and, with `grad`, the gradient of
// alpha area + beta edge + gamma angle with respect to each corner. `normal` is (p1 - p0) x (p2 - p0).
// Exposed for the tests (finite differences); the optimiser's inner loop.
struct FaceEnergy {
  double area = 0, edge = 0, angle = 0;
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
};
FaceEnergy face_energy(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2, double mean_area,
                       double mean_edge, double alpha, double beta, double gamma, std::array<Eigen::Vector3d, 3>* grad);
// The same for eight faces at once, in single precision (the edges are rounded to float after their
// difference in double): with AVX2 (when the processor has it: faces8_vectorised()) one lane per face,
// otherwise face_energy eight times, rounded. The optimiser's loops use it for all but the last few faces.
bool faces8_vectorised();
std::array<FaceEnergy, 8> face_energy8(const std::array<std::array<Eigen::Vector3d, 3>, 8>& faces, double mean_area, double mean_edge,
                                       double alpha, double beta, double gamma, std::array<std::array<Eigen::Vector3d, 3>, 8>* grad);
}  // namespace detail

// The same minimisation on a mesh that grows slab by slab (StreamingMarchingCubes appends the vertices and
// faces of each slab), so that the work is done while the slices arrive. Each advance() optimises the
// vertices [done, vertex_end) not yet optimised; the caller promises that every face of those vertices is
// in [face_begin, face_end) (for marching cubes: the vertices of slab k, once slab k + 1 is added, and the
// faces of slabs k and k + 1). The other vertices of those faces stay where they are (block Gauss-Seidel);
// the scale (mean area and edge) is that of every face seen so far. A vertex on an edge without exactly
// two faces does not move. Called from one thread (the consumer); uses the worker threads inside.
class StreamingOptimizer {
 public:
  // overlap: each block moves twice, with the block before and with the block after it, each time for half
  // of max_iterations (the same work; the borders between blocks then come out as well as the rest).
  explicit StreamingOptimizer(OptimizeParams params, bool overlap = false) : params_(std::move(params)), overlap_(overlap) {}
  // `revisit` = false: the previous block does not move again.
  void advance(TriangleMesh& m, std::size_t vertex_end, std::size_t face_begin, std::size_t face_end,
               const Eigen::AlignedBox3d& bounds, bool revisit = true);
  // The last call, once the mesh is complete: advance() to the end and, with overlap, the last block's
  // second pass (it has no block after it), so that it moves as much as every other block.
  void last(TriangleMesh& m, std::size_t face_begin, const Eigen::AlignedBox3d& bounds);
  // Summed over the slabs: moving vertices, energies; iterations is the largest of any slab.
  [[nodiscard]] const OptimizeReport& report() const noexcept { return report_; }
  [[nodiscard]] double seconds() const noexcept { return seconds_; }
  [[nodiscard]] std::size_t done() const noexcept { return done_; }
  [[nodiscard]] nlohmann::json to_json() const;

 private:
  OptimizeParams params_;
  OptimizeReport report_;
  bool overlap_ = false;
  std::size_t done_ = 0, prev_done_ = 0, prev_face_begin_ = 0, scaled_end_ = 0, slabs_ = 0;
  double area_sum_ = 0.0, edge_sum_ = 0.0, seconds_ = 0.0, descend_seconds_ = 0.0;
  struct Scratch;                    // a block's working arrays, kept from block to block until last()
  std::shared_ptr<Scratch> scratch_;
};

}  // namespace lithoscan::processing::mesh
