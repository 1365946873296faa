// SPDX-License-Identifier: GPL-3.0-or-later
// Wavefront OBJ meshes (ASCII): `v x y z [r g b]` vertices (colours as 0..1 floats, as MeshLab and
// CloudCompare write them, or 0..255), `f` faces with any of the v, v/vt, v//vn, v/vt/vn forms and
// negative (relative) indices, polygons fanned into triangles. Other statements (vn, vt, o, g, s, usemtl,
// mtllib, l, p) are skipped. OBJ has no unit: metres are assumed. Used by `lithoscan traces` for meshes.
// Pure function; safe from any thread.
#pragma once

#include <filesystem>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::formats {

// Errors name the file and line (parse_error), or the file (io_error, not_found).
Result<TriangleMesh> read_obj(const std::filesystem::path& file);

}  // namespace lithoscan::formats
