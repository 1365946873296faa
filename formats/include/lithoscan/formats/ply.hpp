// SPDX-License-Identifier: GPL-3.0-or-later
// PLY (Turk's polygon file format): ASCII and binary (little and big endian) reading of vertices with
// any properties, faces and edges; binary little-endian writing of clouds, meshes and polylines with a
// comment that names the unit. Known vertex properties map to PointCloud fields (x y z; nx ny nz;
// red green blue, 8-bit or 0..1 floats; intensity / scalar_intensity / reflectance); every other scalar
// property lands in PointCloud::scalars under its own name.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::formats {

struct PlyData {
  PointCloud vertices;
  std::vector<std::array<std::uint32_t, 3>> faces;   // polygons are fanned into triangles
  std::vector<std::array<std::uint32_t, 2>> edges;
  std::vector<std::string> comments;
  std::string format;                                // "ascii", "binary_little_endian", ...
  std::uint64_t dropped_non_finite = 0;              // vertices with NaN/inf coordinates (kept, counted)
};

Result<PlyData> read_ply(const std::filesystem::path& file);

struct PlyWriteOptions {
  std::vector<std::string> comments;  // e.g. "unit: um" is added from the geometry's unit
  bool ascii = false;
};

Result<void> write_ply(const std::filesystem::path& file, const PointCloud& cloud, const PlyWriteOptions& options = {});
// write_ply stores coordinates as float unless one is beyond 1e4 (then double). This rounds a cloud's
// points to what write_ply would store, so that what is processed from memory equals what is read back
// from the file (live processing and a re-run on the stored run see the same numbers).
void round_to_stored_precision(PointCloud& cloud);
Result<void> write_ply(const std::filesystem::path& file, const TriangleMesh& mesh, const PlyWriteOptions& options = {});
// Polylines as vertices + edges (CloudCompare and MeshLab show them as lines); per-vertex scalar
// "line" holds the polyline index.
Result<void> write_ply(const std::filesystem::path& file, const Polylines& lines, const PlyWriteOptions& options = {});

// A mesh from PlyData (faces required).
Result<TriangleMesh> to_mesh(PlyData data);

}  // namespace lithoscan::formats
