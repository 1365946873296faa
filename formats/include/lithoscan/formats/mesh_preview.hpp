// SPDX-License-Identifier: GPL-3.0-or-later
// preview.bin: a decimated mesh for display (the console's growing model, issue 18), compact and read in
// a browser without a parser: a little-endian header of 80 bytes, then float32 positions (x y z per
// vertex, um, the stack frame of mesh.ply), uint8 colours (r g b per vertex), zero padding to a multiple
// of 4 bytes, uint32 indices (3 per triangle, counter-clockwise seen from outside the pore as in
// mesh.ply). The layout is in docs/file-formats.md ("preview.bin").
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan::formats {

inline constexpr std::uint32_t kMeshPreviewVersion = 1;
inline constexpr std::size_t kMeshPreviewHeaderBytes = 80;
inline constexpr std::uint32_t kMeshPreviewFinal = 1;    // flags: the finished model (after finish())
inline constexpr std::uint32_t kMeshPreviewColours = 2;  // flags: the colours are the stack's intensity (else all grey 200)

struct MeshPreviewHeader {
  std::uint32_t flags = 0;
  std::uint64_t generation = 0;       // counts up from 1 over every preview of the run folder
  std::uint32_t slices = 0;           // slices in the model so far
  std::uint32_t slices_planned = 0;   // 0: unknown
  std::uint32_t vertices = 0, triangles = 0;
  float cell_um = 0.0f;               // the clustering grid's cell
  std::array<float, 3> volume_um{};   // the whole planned stack's extent from (0, 0, 0) (the camera's box)
  std::array<float, 3> lo{}, hi{};    // the bounding box of the vertices
};

struct MeshPreview {
  MeshPreviewHeader header;
  std::vector<float> positions;        // 3 per vertex
  std::vector<std::uint8_t> colours;   // 3 per vertex
  std::vector<std::uint32_t> indices;  // 3 per triangle
};

// The file's bytes (header.vertices, .triangles, .lo and .hi are taken from the arrays).
std::string encode_mesh_preview(const MeshPreview& preview);
// Reads the header only (`bytes` may be just its first 80 bytes); refuses a wrong magic or version.
Result<MeshPreviewHeader> decode_mesh_preview_header(std::string_view bytes, std::string_view what);
// The whole file: checks the sizes and that every index names a vertex.
Result<MeshPreview> decode_mesh_preview(std::string_view bytes, std::string_view what);

}  // namespace lithoscan::formats
