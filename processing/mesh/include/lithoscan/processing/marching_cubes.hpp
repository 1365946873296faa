// SPDX-License-Identifier: GPL-3.0-or-later
// Marching cubes that streams slab by slab: each added slice polygonises the slab between it and the
// previous one, so a z-stack turns into a surface while it is being acquired (processing/confocal calls
// add_slice() from its consume()). Vertices sit on grid edges at the linearly interpolated crossing of
// the iso level (sub-voxel); vertices on an edge are shared by every cube around it, so the mesh is
// indexed and, inside the volume, closed and edge-manifold. Faces whose ambiguous configuration depends on
// the values (two diagonal corners inside) are decided by the asymptotic decider on that face, the same
// decision in both cubes that share it, so there are no cracks. The case table is built at start-up by
// tracing the iso-contour around each of the 256 x 64 corner/face configurations (no copied table).
// Inside = value > iso; faces are wound so that normals point out of the inside (pore -> matrix).
//
// Threads: one object per stack, add_slice() from one thread; the static table is built thread-safely.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "lithoscan/core/frame.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::processing::mesh {

class StreamingMarchingCubes {
 public:
  // Vertices are in micrometres: x = column * voxel.x_um, y = row * voxel.y_um, z = slice * voxel.z_um.
  StreamingMarchingCubes(std::uint32_t width, std::uint32_t height, VoxelSize voxel, float iso);

  // Adds the next slice (width x height values, row-major). From the second slice on, polygonises the slab.
  void add_slice(std::span<const float> values);
  // The same, taking the values over (no copy).
  void add_slice(std::vector<float>&& values);

  [[nodiscard]] std::uint32_t slices() const noexcept { return slices_; }
  [[nodiscard]] const TriangleMesh& mesh() const noexcept { return mesh_; }
  // The mesh so far, for moving vertices in place (StreamingOptimizer); the faces must not change. A slab
  // reads only the positions of vertices on its own two planes, which the streaming optimiser has not
  // reached yet, so the polygonisation does not depend on such moves.
  [[nodiscard]] TriangleMesh& mesh_for_update() noexcept { return mesh_; }
  // Moves the mesh out (the object is then spent).
  TriangleMesh take_mesh() { return std::move(mesh_); }
  // Room for this many vertices and faces in all (a caller that knows how many slices will come); a
  // reservation the system refuses is skipped.
  void reserve(std::size_t vertices, std::size_t faces);
  // Voxels with value > iso so far (for the porosity of the segmentation).
  [[nodiscard]] std::uint64_t inside_voxels() const noexcept { return inside_voxels_; }

 private:
  // An edge map and the slots it has set, so that clearing it touches only those (about 1 % of a
  // 753 x 753 slice) instead of the whole array every slab.
  struct EdgeMap {
    std::vector<std::int32_t> id;  // vertex index per grid edge, -1 = none
    std::vector<std::uint32_t> set;
    void reset(std::size_t n) {
      id.assign(n, -1);
      set.clear();
    }
    void clear() {
      for (const auto slot : set) id[slot] = -1;
      set.clear();
    }
  };
  std::int32_t vertex_on(std::size_t edge_slot, EdgeMap& map, const Eigen::Vector3d& a, const Eigen::Vector3d& b, float va, float vb);
  void polygonise_slab();

  std::uint32_t w_, h_;
  VoxelSize voxel_;
  float iso_;
  std::uint32_t slices_ = 0;
  std::vector<float> prev_, cur_;
  std::vector<std::uint8_t> prev_in_, cur_in_;
  std::vector<std::uint64_t> prev_bits_, cur_bits_;  // the same as bit rows, to skip cubes all in or all out
  std::size_t words_ = 0;
  EdgeMap prev_x_, prev_y_, cur_x_, cur_y_, z_;
  std::uint64_t inside_voxels_ = 0;
  TriangleMesh mesh_;
};

// A whole volume at once (slices of width x height, z-major): the same code path, for tests and tools.
TriangleMesh marching_cubes(std::span<const float> volume, std::uint32_t width, std::uint32_t height, std::uint32_t depth,
                            VoxelSize voxel, float iso);

}  // namespace lithoscan::processing::mesh
