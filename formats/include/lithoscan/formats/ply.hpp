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
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/files.hpp"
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

// A mesh PLY written in two steps, for a mesh whose faces are final before its normals and colours are
// (the reconstruction's finish): begin() writes the face rows where they belong in the file (after the
// header and the vertex rows, whose sizes the counts fix) and asks the kernel to start writing them to
// the device; finish() writes the header and the vertex rows, then commits (fsync, rename, directory
// fsync). begin() reads only the faces, the vertex positions and the scalars, so it may run beside
// stages that fill the normals and the colours. If finish() is given a mesh whose counts or vertex
// properties differ from what begin() was told, the whole file is written again: the file is always
// what write_ply(mesh) writes. An error of begin() (the temporary is then removed) is finish()'s.
// write_ply(mesh) is the two.
class PlyMeshWriter {
 public:
  static PlyMeshWriter begin(const std::filesystem::path& file, const TriangleMesh& mesh, bool normals, bool colors,
                             const PlyWriteOptions& options = {});
  Result<void> finish(const TriangleMesh& mesh);
  // Whether finish() found begin()'s faces usable (false after it had to write them again).
  [[nodiscard]] bool faces_reused() const noexcept { return reused_; }
  // Bytes of the file that went to the device with O_DIRECT (AtomicFile::write_at), after finish().
  [[nodiscard]] std::uint64_t direct_bytes() const noexcept { return direct_bytes_; }

 private:
  struct Layout {
    std::size_t vertices = 0, faces = 0;
    bool dbl = false, normals = false, colors = false;
    std::vector<std::string> scalars;  // names of the per-vertex scalars written, in order
    bool operator==(const Layout&) const = default;
  };
  // `scan_positions` false: `dbl` is left false without looking at the vertices (finish() checks them
  // while it writes their rows, instead of a pass of its own).
  static Layout layout_of(const TriangleMesh& mesh, bool normals, bool colors, bool scan_positions = true);
  Result<void> write_faces(const TriangleMesh& mesh);
  // `too_large`, when given, is set if a position does not fit the float rows written.
  Result<void> write_vertices(const TriangleMesh& mesh, bool* too_large = nullptr);
  std::filesystem::path file_;
  PlyWriteOptions options_;
  Layout layout_;
  std::string header_;
  std::unique_ptr<AtomicFile> out_;  // null when begin() did nothing (ASCII, big endian) or failed
  std::optional<Error> error_;       // why begin() failed
  bool reused_ = false;
  std::uint64_t direct_bytes_ = 0;
};
// Polylines as vertices + edges (CloudCompare and MeshLab show them as lines); per-vertex scalar
// "line" holds the polyline index.
Result<void> write_ply(const std::filesystem::path& file, const Polylines& lines, const PlyWriteOptions& options = {});

// A mesh from PlyData (faces required).
Result<TriangleMesh> to_mesh(PlyData data);

}  // namespace lithoscan::formats
