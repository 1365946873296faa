// SPDX-License-Identifier: GPL-3.0-or-later
// The input and output of the rock-face commands (traces, sets): a cloud (PLY, PCD, XYZ, PTS, TXT, CSV,
// ASC) or a mesh (PLY with faces, OBJ), read and checked the same way for both; the output folder.
#pragma once

#include <cstddef>
#include <functional>
#include <optional>
#include <string>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/consumer.hpp"

namespace lithoscan::cli {

struct SurfaceInput {
  PointCloud cloud;                  // the points (a mesh's vertices and colours for mesh input)
  std::optional<TriangleMesh> mesh;  // for mesh input
  std::string format;
};
// Fails with not_found for a missing file and invalid_argument for a mesh without faces or a cloud with
// fewer than 3 usable points; `verbose` notes dropped non-finite points on stderr.
Result<SurfaceInput> read_surface_input(const std::string& file, bool verbose);
// --out must be a folder or not exist yet (invalid_argument otherwise).
Result<void> check_out_folder(const std::string& out);
// A whole cloud fed to a sector consumer (tunnel, thickness) in chunks of `chunk` points, as sectors
// numbered 0..n-1 (intensity too when the cloud has it); `progress(points_fed)` after each.
Result<void> feed_cloud(processing::SectorConsumer& consumer, const PointCloud& cloud, std::size_t chunk,
                        const std::function<void(std::size_t)>& progress);
// --json: prints DIR/report.json to stdout; returns the exit code.
int print_report_json(const std::string& dir);

}  // namespace lithoscan::cli
