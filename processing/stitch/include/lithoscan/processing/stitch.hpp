// SPDX-License-Identifier: GPL-3.0-or-later
// Stitching of tile scans (issue 21): pairwise registration of the overlaps by 3D phase correlation
// (FFTW), a global least-squares fit of the tile positions over the tile graph with rejection of bad
// links, and fusion by linear blending into one volume. In memory only (ImageStack in, slices out);
// reading tiles and writing the fused volume are the caller's (cli/src/cmd_stitch.cpp).
// Method, parameters and references: docs/processing-stitch.md.
//
// Units: positions are in voxels of the tiles (x, y in pixels, z in slices), x fastest; every tile of
// one Stitcher has the same voxel size. A tile's position is the place of its voxel (0, 0, 0).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"

namespace lithoscan::processing::stitch {

using Vec3 = std::array<double, 3>;  // x, y, z in voxels

// A float volume, x fastest: the overlap windows that the phase correlation works on.
struct Volume {
  std::size_t nx = 0, ny = 0, nz = 0;
  std::vector<float> v;
  Volume() = default;
  Volume(std::size_t x, std::size_t y, std::size_t z) : nx(x), ny(y), nz(z), v(x * y * z, 0.0f) {}
  [[nodiscard]] float& at(std::size_t x, std::size_t y, std::size_t z) { return v[(z * ny + y) * nx + x]; }
  [[nodiscard]] float at(std::size_t x, std::size_t y, std::size_t z) const { return v[(z * ny + y) * nx + x]; }
};

// The box [origin, origin + size) of a stack, copied to floats (no bounds beyond the stack's).
Volume crop(const ImageStack& stack, std::array<std::size_t, 3> origin, std::array<std::size_t, 3> size);

struct CorrelationOptions {
  // Largest displacement searched, per axis, in voxels (the stage error between two tiles).
  Vec3 max_shift{32, 32, 8};
  // Width (voxels) of the Gaussian that shapes the phase-correlation peak, so that a three-point
  // Gaussian fit gives the sub-voxel position (docs/processing-stitch.md).
  double peak_sigma = 1.0;
  // The windows' borders are tapered (cosine) over this fraction of each side.
  double taper = 0.15;
};

struct ShiftEstimate {
  Vec3 shift{0, 0, 0};       // b's content appears in a displaced by `shift`: b(x) ~ a(x + shift)
  double ncc = 0;            // normalised cross-correlation of the two windows at `shift` (their common part)
  double peak = 0;           // height of the phase-correlation peak (0..1)
  bool textured = true;      // false when either window is flat (its standard deviation below noise level)
  std::size_t common_voxels = 0;
};

// Phase correlation of two windows of the same size (a and b cover the same nominal box of space).
// Returns the displacement of b relative to a, sub-voxel, within +-max_shift.
ShiftEstimate phase_correlate(const Volume& a, const Volume& b, const CorrelationOptions& options = {});

struct StitchOptions {
  CorrelationOptions correlation;
  // Two tiles are neighbours when their nominal boxes overlap by at least this many voxels in x or y
  // (and overlap in the other axes).
  std::size_t min_overlap = 16;
  // A link whose normalised cross-correlation is below this is dropped before the global fit.
  double min_correlation = 0.3;
  // The global fit drops, one at a time, the worst link while its residual exceeds this (voxels,
  // Euclidean over x, y, z).
  double max_residual = 2.0;
  // Weight of the pull of every tile towards its nominal place, relative to a link of weight 1: keeps
  // a tile without links at its nominal place and small enough not to bias linked ones.
  double nominal_weight = 1e-4;
  // Linear blending: a tile's weight rises from its border over this many voxels (x, y; z: blend_z).
  double blend = 64;
  double blend_z = 4;
};

struct Link {
  std::size_t a = 0, b = 0;       // tile indices, a < b
  Vec3 nominal{0, 0, 0};          // nominal position of b minus a
  ShiftEstimate estimate;         // measured displacement, relative to `nominal`
  Vec3 residual{0, 0, 0};         // after the global fit: (p_b - p_a) - (nominal + shift)
  bool used = true;
  std::string dropped;            // why not used: "no texture", "correlation 0.12 < 0.3", "residual 3.4 > 2"
};

struct Tile {
  std::string name;
  ImageStack stack;
  Vec3 nominal{0, 0, 0};
  Vec3 refined{0, 0, 0};
};

struct StitchResult {
  std::vector<Vec3> refined;      // per tile, in the order added; tile 0 keeps its nominal place
  std::vector<Link> links;
  double rms_residual = 0;        // over the used links (voxels)
  double max_residual = 0;
  std::size_t dropped = 0;
  double register_seconds = 0;
  double fit_seconds = 0;
  // The fused volume's box: origin (voxels, the same frame as the positions) and size.
  std::array<std::int64_t, 3> origin{0, 0, 0};
  std::array<std::size_t, 3> size{0, 0, 0};
};

// Where the fused volume goes: `begin` learns its box (origin in voxels, in the frame of the
// positions, and size) before the first slice; `slice` receives it one z-slice at a time, in order.
// One seam, so that the OME-TIFF writer of the CLI can be joined or replaced by OME-Zarr.
struct FusedSink {
  std::function<Result<void>(const std::array<std::int64_t, 3>& origin, const std::array<std::size_t, 3>& size)> begin;
  std::function<Result<void>(const Frame& slice, std::size_t z)> slice;
};

// Incremental stitching: add_tile registers a tile against the tiles already added whose nominal
// boxes overlap it (so it can run as tiles arrive); fit() does the global fit; fuse() blends.
class Stitcher {
 public:
  explicit Stitcher(StitchOptions options = {});
  ~Stitcher();
  Stitcher(const Stitcher&) = delete;
  Stitcher& operator=(const Stitcher&) = delete;

  // Fails (invalid_argument) when the tile is empty or its voxel size or pixel type differs from the
  // first tile's. Returns the tile's index.
  Result<std::size_t> add_tile(std::string name, ImageStack stack, Vec3 nominal_position);

  [[nodiscard]] std::size_t size() const noexcept;
  [[nodiscard]] const std::vector<Link>& links() const noexcept;
  [[nodiscard]] const Tile& tile(std::size_t i) const;

  // The global fit over the links measured so far (can be called again after more tiles).
  StitchResult fit();

  // fit(), then the fused volume slice by slice into `sink`; positions rounded to whole voxels.
  Result<StitchResult> finish(const FusedSink& sink);

 private:
  struct State;
  std::unique_ptr<State> s_;
};

// The global fit alone, on given links (for tests and the benchmark): positions of `n` tiles.
StitchResult fit_positions(const std::vector<Vec3>& nominal, std::vector<Link> links, const StitchOptions& options);

// Fuses tiles at `positions` (rounded to whole voxels) by linear blending into `sink`.
Result<void> fuse(const std::vector<const ImageStack*>& tiles, const std::vector<Vec3>& positions,
                  const StitchOptions& options, std::array<std::int64_t, 3>& origin, std::array<std::size_t, 3>& size,
                  const FusedSink& sink);

}  // namespace lithoscan::processing::stitch
