// SPDX-License-Identifier: GPL-3.0-or-later
// Confocal z-stack -> measured 3D pore model (paper 000, sections 2-4). StackReconstructor is the
// SliceConsumer that the daemon feeds during a live acquisition and `lithoscan reconstruct` feeds from a
// file: consume() does the per-slice work (preprocessing, segmentation, marching cubes of the slab to the
// previous slice), finish() the whole-model stages (GP3 if asked, hole filling, Loop subdivision,
// optimisation, normals, texture, quality, metrics) and writes mesh.ply, report.json and preview.png.
//
// Threads: consume() and finish() from one thread, in order (SliceConsumer's contract). consume() uses the
// worker threads of lithoscan::parallel_for inside some stages; it returns in a few milliseconds for a
// 753 x 753 slice. Frames handed to consume() are kept (shared, not copied) for the texture until finish().
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/cgal.hpp"
#include "lithoscan/processing/confocal/live_preview.hpp"
#include "lithoscan/processing/consumer.hpp"
#include "lithoscan/processing/image.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/metrics.hpp"
#include "lithoscan/processing/segment.hpp"

namespace lithoscan::processing::confocal {

enum class SurfaceMethod : std::uint8_t { mc, gp3 };
enum class Optimizer : std::uint8_t { energy, remesh };
enum class SubdivideScope : std::uint8_t { patches, whole };

std::string_view surface_method_name(SurfaceMethod m) noexcept;
Result<SurfaceMethod> parse_surface_method(std::string_view name);

// pcl::GreedyProjectionTriangulation's parameters. Radii in micrometres; 0 = derived from the voxel size.
struct Gp3Params {
  double search_radius_um = 0.0;  // 0: 3 x the largest voxel side
  double mu = 2.5;                // multiplier of the nearest-neighbour distance
  int max_neighbours = 100;
  double max_surface_angle_deg = 45.0;
  double min_angle_deg = 10.0;
  double max_angle_deg = 120.0;
  bool normal_consistency = false;  // the input normals are already consistent (isosurface gradient)
  [[nodiscard]] nlohmann::json to_json() const;
};

// Triangulates a point cloud with normals (pcl::GreedyProjectionTriangulation); triangles are wound to agree
// with the point normals. Coordinates are shifted to the cloud's centre before going to PCL's floats.
Result<TriangleMesh> greedy_projection(const PointCloud& points, const Gp3Params& params);

struct ReconstructParams {
  // Voxel size: when `voxel` is set it wins; else the frames' pixel sizes and the z spacing of consecutive
  // slices (Frame::z_um) are used.
  std::optional<VoxelSize> voxel;
  image::PreprocessParams preprocess{.equalize = false, .clahe = false, .clahe_params = {}, .mean_size = 1};
  int z_mean = 3;                        // box mean across this many slices before segmentation (1 = off)
  // Adaptive segmentation: the window widens (odd, up to z_mean_max; <= z_mean keeps it fixed) where the
  // last slice's occupancy noise in the matrix is above z_noise. The axial PSF spans about three z steps,
  // so a wider z mean costs less detail than the in-plane smoothing (segment.max_noise), which takes what
  // is left. The delay grows to z_mean_max / 2 slices.
  int z_mean_max = 7;
  double z_noise = 0.08;
  image::SegmentParams segment{};
  // Adaptive segmentation only: thin structures (fractures) keep a surface at half their blurred peak.
  bool boost = false;                    // off by default: measured, it adds false surfaces on bright grains
  image::BoostParams boost_params{};
  double boost_radius_um = 2.0;          // in-plane search radius of the local peak (um)
  double boost_radius_z_um = 2.0;        // and along z (um)
  SurfaceMethod method = SurfaceMethod::mc;
  Gp3Params gp3{};
  std::size_t min_component_faces = 24;  // isolated specks smaller than this are noise (a voxel is 8-48 faces)
  bool hole_fill = true;
  mesh::HoleFillParams holes{};          // volume and cut distance are set by finish()
  double hole_max_diameter_voxels = 10.0;  // the size bound, in lateral voxels (0: none)
  bool subdivide = true;
  int subdivide_iterations = 1;
  SubdivideScope subdivide_scope = SubdivideScope::patches;
  bool optimize = true;
  Optimizer optimizer = Optimizer::energy;
  mesh::OptimizeParams optimize_params{};
  double remesh_edge_um = 0.0;           // isotropic remeshing target; 0: the mesh's mean edge length
  int remesh_iterations = 3;
  // Decimation after the optimisation (issue 23): bounded quadric edge collapse, every vertex of either
  // mesh within this many lateral voxels of the other's surface; off: the full resolution.
  bool decimate = true;
  double decimate_tolerance_voxels = 0.1;
  bool texture = true;
  double texture_offset_voxels = 1.0;    // colour sampled this far out of the pore, along the normal
  bool preview = true;
  // The growing model (preview.bin every few slices, issue 18): off while `live_preview.file` is empty.
  LivePreviewParams live_preview{};
  std::optional<std::filesystem::path> truth;  // simulator ground truth (truth.json) for the metrics
  // With `truth`: a missing file at finish() means "no truth" instead of an error (the daemon names the
  // run folder's truth.json before the run starts; only a simulated source writes one).
  bool truth_if_present = false;
  metrics::MetricsParams metrics{};
  bool error_clouds = false;             // with a truth: errors.ply (model far from the truth red, missed truth blue)
  // The number of slices to come, when known (the file's depth, the plan's): once a few slabs are in,
  // the mesh's arrays are reserved for the whole stack instead of growing by doubling (0: unknown).
  std::uint32_t expected_slices = 0;
  std::string source;                    // what the slices come from, for the report
  std::string channel;
  [[nodiscard]] nlohmann::json to_json() const;
};

class StackReconstructor final : public processing::SliceConsumer {
 public:
  explicit StackReconstructor(ReconstructParams params);
  ~StackReconstructor() override;
  StackReconstructor(const StackReconstructor&) = delete;
  StackReconstructor& operator=(const StackReconstructor&) = delete;

  // Slice `index` (from 0, no gaps; index 0 again restarts). Fails on a truncated frame, a size or type
  // different from the first slice, or an unknown voxel size.
  Result<void> consume(const Frame& slice, std::uint32_t index) override;

  // The whole model. Fails with invalid_argument for a stack of one slice, an all-black, saturated or flat
  // stack; nothing is written then. Outputs go to `out_dir` (created), each file written under a temporary
  // name and renamed, report.json last.
  Result<processing::Outputs> finish(const std::filesystem::path& out_dir, const processing::ProgressCallback& progress) override;

  // Seconds spent before consume() saw the slices (acquisition or reading), for PT (eq. 14).
  void set_input_seconds(double seconds) noexcept { input_seconds_ = seconds; }
  [[nodiscard]] std::uint32_t slices() const noexcept;

 private:
  struct State;
  void segment_and_feed(image::FloatImage filtered);  // segmentation, boost, marching cubes
  void adapt_z_window(State& s) const;               // the z window of the next slices, from the last one's noise
  void feed(image::FloatImage field);                  // a segmented (and boosted) slice into marching cubes
  void start_surface(State& s, float iso);             // the marching cubes (and streaming optimiser) start
  void optimize_streamed(State& s, bool last);         // eq. 8 on the slabs whose vertices are final
  void mesh_worker_loop(State& s, float iso);          // the surface thread: marching cubes and eq. 8
  void add_to_surface(State& s, std::vector<float> field);  // one field: polygonise, join, optimise
  static Error mesh_failure(const State& s);           // what the surface thread's failure was
  ReconstructParams params_;
  // With params_.live_preview.file; before state_, so that it outlives the surface thread (~State joins it).
  std::unique_ptr<LivePreview> live_preview_;
  std::unique_ptr<State> state_;
  double input_seconds_ = 0.0;
};

// Orthographic views (top, front, side) and an oblique view of a mesh with vertex normals (and colours if
// present), 2 x 2 panels, as an RGB image for preview.png.
struct Picture {
  std::uint32_t width = 0, height = 0;
  std::vector<std::uint8_t> rgb;
};
Picture render_preview(const TriangleMesh& mesh, std::uint32_t panel_px = 480);

}  // namespace lithoscan::processing::confocal
