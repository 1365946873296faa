// SPDX-License-Identifier: GPL-3.0-or-later
// The files of a stitched tile scan, written the same way by `lithoscan stitch` (cli/src/cmd_stitch.cpp)
// and by the `stitch` processing step (processing/runner/src/stitch_step.cpp): the fused mosaic as
// fused.ome.tif and fused.ome.zarr (both from the one FusedSink, slice by slice), positions.csv (the
// refined positions, file,x_um,y_um,z_um) and report.json (pairwise shifts, their correlation, the
// residuals after the global fit, the links dropped). docs/processing-stitch.md.
//
// Threads: one thread writes (the Stitcher's finish() calls the sink).
#pragma once

#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/processing/stitch.hpp"

namespace lithoscan::processing::stitch {

// One input tile as the outputs name it: its file and its nominal position (um).
struct TileRecord {
  std::string file;
  Vec3 nominal_um{0, 0, 0};
};

// fused.ome.tif and fused.ome.zarr in `dir` (replaced when there), created at the first slice (its
// pixel type and bits); every slice also goes to `also` when given (a step fed with the mosaic).
class FusedFiles {
 public:
  using SliceFn = std::function<Result<void>(const Frame& slice, std::size_t z)>;
  FusedFiles(std::filesystem::path dir, VoxelSize voxel, std::string channel, SliceFn also = {});
  ~FusedFiles();
  FusedFiles(const FusedFiles&) = delete;
  FusedFiles& operator=(const FusedFiles&) = delete;

  // The sink for Stitcher::finish(); it refers to *this.
  [[nodiscard]] FusedSink sink();
  // Closes both files (the OME-TIFF's final XML, the OME-Zarr's last z-row and metadata).
  Result<void> close();
  [[nodiscard]] std::vector<std::filesystem::path> files() const;
  [[nodiscard]] double zarr_seconds() const noexcept;  // compressing and writing the OME-Zarr

 private:
  struct State;
  std::unique_ptr<State> s_;
};

// positions.csv: "file,x_um,y_um,z_um", one line per tile, the refined positions (tile 0 keeps its
// nominal place).
Result<void> write_positions_csv(const std::filesystem::path& file, const std::vector<TileRecord>& tiles, const StitchResult& result,
                                 const VoxelSize& voxel);

// report.json's content (without the timings): voxel size, per tile its size, nominal and refined
// position and correction; per link its shift, correlation, peak, residual, used or why dropped; the
// residual summary and the fused volume's box.
nlohmann::json stitch_report(const Stitcher& stitcher, const std::vector<TileRecord>& tiles, const StitchResult& result, const VoxelSize& voxel);

}  // namespace lithoscan::processing::stitch
