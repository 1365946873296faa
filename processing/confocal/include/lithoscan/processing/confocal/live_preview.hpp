// SPDX-License-Identifier: GPL-3.0-or-later
// The growing model of a reconstruction (issue 18): while the slices arrive, `reconstruct` publishes the
// mesh of the slabs done so far, reduced to a budget by vertex clustering, as results/reconstruct/
// preview.bin (formats/mesh_preview.hpp), with a generation number; at the end, the same reduction of the
// finished model (mesh.ply's colours). The daemon announces each generation and serves the newest
// (docs/console.md).
//
// Vertex clustering (Rossignac and Borrel, "Multi-resolution 3D approximations for rendering complex
// scenes", 1993): every vertex goes to the cell of a regular grid it lies in, a cell's vertices become one
// (their mean), and a triangle whose corners fall in three different cells is kept once. It is
// incremental here: only the faces new since the last preview are visited, each new vertex looked up once;
// when the triangles exceed the budget the cell doubles and the clusters merge eight to one (the same
// result as clustering afresh on the coarser grid), so the cost per preview follows the new slabs, not
// the whole mesh.
//
// Threads: add_slice() and reset() from the consumer's thread; begin() and after_slab() from the thread
// that owns the marching cubes (the surface thread); finish_final() from finish() after that thread is
// joined. The colours and the file of a live generation are made on a thread of the preview's own, so
// the surface thread only pays for the clustering of its new faces.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <future>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/formats/mesh_preview.hpp"

namespace lithoscan::processing::confocal {

struct LivePreviewParams {
  std::filesystem::path file;        // empty: no live preview
  std::uint32_t every_slices = 16;   // a generation every this many slices and ...
  double every_s = 2.0;              // ... at least this many seconds apart (whichever later); 0 slices: none
  std::size_t max_triangles = 150000;
  double texture_offset_voxels = 1.0;  // as mesh.ply's texture: the colour this far out of the pore
  bool colours = true;                 // the stack's intensity as colour (mesh.ply's texture); off: grey
  std::uint32_t slices_planned = 0;
  // After each generation is in place (from the preview's thread): what the daemon announces.
  std::function<void(const nlohmann::json&)> on_written;
};

// Incremental vertex clustering of a growing mesh (see above).
class VertexClustering {
 public:
  VertexClustering(double cell_um, std::size_t max_triangles);
  // Adds faces [begin, end) of `mesh` (vertices as they are now; a vertex is placed when first seen).
  // `mesh.colors`, when present, are averaged per cluster.
  void add(const TriangleMesh& mesh, std::size_t begin, std::size_t end);
  [[nodiscard]] double cell_um() const noexcept { return cell_; }
  [[nodiscard]] std::size_t triangles() const noexcept { return triangles_.size(); }
  [[nodiscard]] std::size_t clusters() const noexcept { return clusters_.size(); }
  // The reduced mesh: positions (cluster means), normals (area weighted, unit), colours (cluster means,
  // when the mesh had colours), the triangles; only the clusters that some triangle uses.
  struct Snapshot {
    std::vector<float> positions, normals;
    std::vector<std::uint8_t> colours;
    std::vector<std::uint32_t> indices;
    double cell_um = 0.0;
  };
  [[nodiscard]] Snapshot snapshot() const;

 private:
  struct Cluster {
    std::int32_t ix = 0, iy = 0, iz = 0;
    double x = 0, y = 0, z = 0;
    double r = 0, g = 0, b = 0;
    float nx = 0, ny = 0, nz = 0;
    std::uint32_t n = 0;
  };
  // The cluster of cell (ix, iy, iz), added empty when new.
  static std::uint32_t find_or_add(std::unordered_map<std::uint64_t, std::uint32_t>& cells, std::vector<Cluster>& clusters, std::int32_t ix,
                                   std::int32_t iy, std::int32_t iz);
  std::uint32_t cluster_of(const Eigen::Vector3d& p);
  void coarsen();
  double cell_;
  std::size_t max_triangles_;
  std::vector<Cluster> clusters_;
  std::unordered_map<std::uint64_t, std::uint32_t> cells_;
  std::vector<std::uint32_t> vertex_cluster_;           // per mesh vertex seen (UINT32_MAX: not yet)
  std::vector<std::array<std::uint32_t, 3>> triangles_;
  struct TriangleHash {
    std::size_t operator()(const std::array<std::uint32_t, 3>& t) const noexcept {
      return std::hash<std::uint64_t>{}((std::uint64_t{t[0]} << 32 | t[1]) * 0x9E3779B97F4A7C15ull ^ t[2]);
    }
  };
  std::unordered_set<std::array<std::uint32_t, 3>, TriangleHash> triangle_set_;  // the triangles, for dedup
  bool coloured_ = false;
};

class LivePreview {
 public:
  explicit LivePreview(LivePreviewParams params);
  ~LivePreview();
  LivePreview(const LivePreview&) = delete;
  LivePreview& operator=(const LivePreview&) = delete;

  // The stack starts again (slice 0 consumed again): the clustering starts over, generations go on.
  void reset();
  // A raw slice (for the colours) and the contrast range of the raw data so far (mesh.ply's texture
  // range: the 0.5 and 99.5 percentiles).
  void add_slice(const Frame& slice, double lo, double hi);
  // The surface starts: the stack's size, for the grid and the camera's box.
  void begin(std::uint32_t width, std::uint32_t height, VoxelSize voxel);
  // After each slab: clusters the new faces and, when due, starts a generation.
  void after_slab(const TriangleMesh& mesh, std::uint32_t slices);
  // Waits for the generation being written, if any. A generation that falls due while the last one is
  // still being written is skipped (the newest wins); a caller that needs each due one waits here.
  void flush() { wait_writer(); }
  // The finished model (with mesh.ply's colours) as the last generation; waits for the live one first.
  Result<void> write_final(const TriangleMesh& mesh, std::uint32_t slices);
  // Generations, sizes and costs, for report.json.
  [[nodiscard]] nlohmann::json report() const;

 private:
  struct Job;
  void wait_writer();
  Result<formats::MeshPreviewHeader> write(const VertexClustering::Snapshot& snap, std::uint32_t slices, bool final, bool sampled);
  void sample_colours(VertexClustering::Snapshot& snap) const;

  LivePreviewParams params_;
  std::uint32_t width_ = 0, height_ = 0;
  VoxelSize voxel_{};
  std::unique_ptr<VertexClustering> clusters_;
  std::size_t faces_done_ = 0;
  std::uint32_t slices_at_last_ = 0;
  std::chrono::steady_clock::time_point last_{};
  bool any_ = false;
  std::uint64_t generation_ = 0;
  mutable std::mutex raw_mutex_;  // raw_, lo_, hi_ (the consumer's thread adds, the writer reads)
  std::vector<Frame> raw_;
  double lo_ = 0.0, hi_ = 1.0;
  std::future<void> writer_;
  // Costs (ms): the clustering on the surface thread, the colours + file on the writer's.
  mutable std::mutex stats_mutex_;
  double cluster_ms_ = 0.0, cluster_ms_max_ = 0.0, write_ms_ = 0.0, write_ms_max_ = 0.0, final_ms_ = 0.0;
  std::uint64_t generations_ = 0, bytes_last_ = 0, triangles_last_ = 0;
  std::uint64_t coarsenings_ = 0;
  std::string last_error_;
};

// The contrast range of mesh.ply's texture from a histogram of `bins` bins over [0, full_scale + 1): the
// 0.5 and 99.5 percentiles (hi at least lo + 1).
std::pair<double, double> texture_range(const std::vector<std::uint64_t>& hist, double full_scale);

}  // namespace lithoscan::processing::confocal
