// SPDX-License-Identifier: GPL-3.0-or-later
// Any length of tunnel in bounded memory: `lithoscan tunnel CLOUD... --max-memory 2G` (issue 26).
//
// 1. One streaming pass over the inputs (in order; a point's id is its index among the finite points of
//    all inputs): model filter and deviation per point (they depend on the point alone), the section
//    grid, the deviation map and the evidence grid filled as in TunnelConsumer::consume (they are grids
//    over the design, small whatever the point count), the kept points spilled in input order to
//    DIR/.tiles/kept.bin, a histogram of kept points per 0.5 m of chainage.
// 2. Tiles: owned chainage intervals [a, b) covering the design, each loaded with an overlap o on both
//    sides; lengths chosen from the histogram so that the densest tile fits the memory budget, or
//    --tile-length. A second pass over kept.bin writes deviation.ply (colours from the whole cloud's
//    ramp) and one spill file per tile.
// 3. Each tile in turn: the improved voxel filter on a grid anchored at the whole cloud's corner (so a
//    voxel is the untiled run's voxel and its kept point the same point), alpha-shape reconstruction and
//    optimisation, vertex colours; the tile keeps the faces whose centroid's chainage it owns.
// 4. Merge: the owned faces, vertices shared across a seam joined (same coordinates), mesh.ply; the map
//    filled from the merged mesh; sections.csv, deviation-map.png and report.json as the untiled run.
//
// The overlap covers the largest neighbourhood a stage looks at: a voxel's points (one voxel diagonal),
// a hole that the optimisation fills (hole_max_m), the alpha triangles around it and the colour kd-tree.
// Memory: the grids, 4 bytes a kept point (the deviations, for the percentiles of the report and of
// the colour ramp), the merged mesh, and one tile's points (about kTileBytesPerPoint bytes each).
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/consumer.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::processing::tunnel {

struct TileOptions {
  std::uint64_t max_memory_bytes = 0;  // 0: no budget (then tile_length_m must be set)
  double tile_length_m = 0.0;          // > 0: fixed owned length per tile (tests); else from the budget
  bool keep_scratch = false;           // keep DIR/.tiles (the spill files) after the run
};

// Bytes of memory a point of a tile costs in the per-tile stages: about twice the 77 measured on the
// 300 m bench (docs/scale-out.md), for a margin.
inline constexpr double kTileBytesPerPoint = 150.0;

// The overlap (m) each tile is loaded with on both sides of its owned interval.
double tile_overlap_m(const TunnelParams& params);

// "2G", "512M", "1.5GB", "800000K", "1073741824": bytes. Errors name `option`.
Result<std::uint64_t> parse_memory_size(const std::string& text, const std::string& option = "--max-memory");

struct TilePlan {
  struct Tile {
    double own_start = 0, own_end = 0;  // owned chainage [own_start, own_end) (design s, metres)
    std::uint64_t points = 0;           // kept points loaded (owned + overlap)
  };
  std::vector<Tile> tiles;
  double overlap_m = 0;
  std::uint64_t budget_bytes = 0;  // for one tile's points (0: no budget)
};

// Tiles over [0, length) from a histogram of kept points per `bin_m` of chainage (bin k: [k bin_m,
// (k+1) bin_m), the last one holding everything beyond). Fails (invalid_argument, naming --max-memory)
// when not even the smallest tile at the densest place fits `budget_bytes`; the message suggests a
// --max-memory of `fixed_bytes` (what the run holds besides the tile) plus the tile with a margin.
Result<TilePlan> plan_tiles(std::span<const std::uint64_t> histogram, double bin_m, double length, double overlap_m,
                            std::uint64_t budget_bytes, double fixed_length_m, const std::string& budget_text, double fixed_bytes = 0.0);

// Streams the clouds in order, `chunk` points at a time (LAS/LAZ in chunks, binary PLY in chunks, E57 a
// scan at a time, PCD and text files a file at a time). Non-finite points are dropped and counted.
class CloudStream {
 public:
  static Result<CloudStream> open(std::vector<std::filesystem::path> files, std::size_t chunk = std::size_t{1} << 17);
  CloudStream(CloudStream&&) noexcept;
  CloudStream& operator=(CloudStream&&) noexcept;
  ~CloudStream();
  // The next chunk (points, and intensity when the file has it); false at the end of the last file.
  Result<bool> next(PointCloud& chunk);
  [[nodiscard]] std::uint64_t points_in_files() const noexcept;  // so far, before dropping
  [[nodiscard]] std::uint64_t dropped_non_finite() const noexcept;
  [[nodiscard]] const std::vector<std::string>& formats() const noexcept;  // per file opened so far

  struct Impl;

 private:
  CloudStream() = default;
  std::unique_ptr<Impl> impl_;
};

// The stages of a tiled run, each of which may run as its own process (a Slurm array task per tile:
// `lithoscan tunnel --stage prepare|tile|merge`, docs/scale-out.md); they share `out` and its .tiles/.
// prepare: passes 1 and 2 (deviation.ply, one spill file a tile, DIR/.tiles/state.json + state.bin);
// returns the number of tiles. tile: tile k's voxel filter, mesh and colours into .tiles/piece-K.*.
// merge: refuses unless every tile is done; the mesh, sections.csv, the map and report.json; removes
// .tiles unless options.keep_scratch. Every stage takes the same design and parameters.
Result<std::size_t> tiled_prepare(const TunnelDesign& design, const TunnelParams& params, const std::vector<std::filesystem::path>& clouds,
                                  const std::filesystem::path& out, const TileOptions& options, const ProgressCallback& progress = {});
Result<void> tiled_tile(const TunnelDesign& design, const TunnelParams& params, const std::filesystem::path& out, std::size_t tile,
                        const ProgressCallback& progress = {});
Result<Outputs> tiled_merge(const TunnelDesign& design, const TunnelParams& params, const std::filesystem::path& out,
                            const TileOptions& options, const ProgressCallback& progress = {});
// The tiles a run with a fixed --tile-length makes of the design (known before any point is read: a
// Slurm array's size).
std::size_t planned_tile_count(const TunnelDesign& design, const TunnelParams& params, double tile_length_m);

// The whole tiled run in this process (the three stages in turn); writes the untiled run's outputs
// (plus report.json "tiles") into `out`.
// params.truth_file is not supported (it needs every point's label): refused.
Result<Outputs> run_tiled(const TunnelDesign& design, const TunnelParams& params, const std::vector<std::filesystem::path>& clouds,
                          const std::filesystem::path& out, const TileOptions& options, const ProgressCallback& progress = {});

}  // namespace lithoscan::processing::tunnel
