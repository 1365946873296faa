// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/mesh_preview.hpp"

#include <algorithm>
#include <cstring>
#include <limits>

#include "bytes.hpp"

namespace lithoscan::formats {
namespace {

constexpr char kPreviewMagic[4] = {'L', 'S', 'P', 'V'};

std::size_t preview_pad4(std::size_t n) { return (n + 3) & ~std::size_t{3}; }

}  // namespace

std::string encode_mesh_preview(const MeshPreview& preview) {
  MeshPreviewHeader h = preview.header;
  const std::size_t nv = preview.positions.size() / 3, nt = preview.indices.size() / 3;
  h.vertices = static_cast<std::uint32_t>(nv);
  h.triangles = static_cast<std::uint32_t>(nt);
  h.lo = {0, 0, 0};
  h.hi = {0, 0, 0};
  if (nv > 0) {
    h.lo = {std::numeric_limits<float>::max(), std::numeric_limits<float>::max(), std::numeric_limits<float>::max()};
    h.hi = {std::numeric_limits<float>::lowest(), std::numeric_limits<float>::lowest(), std::numeric_limits<float>::lowest()};
    for (std::size_t i = 0; i < nv; ++i) {
      for (std::size_t a = 0; a < 3; ++a) {
        h.lo[a] = std::min(h.lo[a], preview.positions[3 * i + a]);
        h.hi[a] = std::max(h.hi[a], preview.positions[3 * i + a]);
      }
    }
  }
  const std::size_t colours_at = kMeshPreviewHeaderBytes + 12 * nv;
  const std::size_t indices_at = preview_pad4(colours_at + 3 * nv);
  std::string out(indices_at + 12 * nt, '\0');
  auto* p = reinterpret_cast<std::uint8_t*>(out.data());
  std::memcpy(p, kPreviewMagic, 4);
  bytes::put<std::uint32_t>(p + 4, kMeshPreviewVersion);
  bytes::put<std::uint32_t>(p + 8, static_cast<std::uint32_t>(kMeshPreviewHeaderBytes));
  bytes::put<std::uint32_t>(p + 12, h.flags);
  bytes::put<std::uint64_t>(p + 16, h.generation);
  bytes::put<std::uint32_t>(p + 24, h.slices);
  bytes::put<std::uint32_t>(p + 28, h.slices_planned);
  bytes::put<std::uint32_t>(p + 32, h.vertices);
  bytes::put<std::uint32_t>(p + 36, h.triangles);
  bytes::put<float>(p + 40, h.cell_um);
  for (std::size_t a = 0; a < 3; ++a) {
    bytes::put<float>(p + 44 + 4 * a, h.volume_um[a]);
    bytes::put<float>(p + 56 + 4 * a, h.lo[a]);
    bytes::put<float>(p + 68 + 4 * a, h.hi[a]);
  }
  if (nv > 0) {
    std::memcpy(p + kMeshPreviewHeaderBytes, preview.positions.data(), 12 * nv);
    const std::size_t nc = std::min(preview.colours.size(), 3 * nv);
    if (nc > 0) std::memcpy(p + colours_at, preview.colours.data(), nc);
  }
  if (nt > 0) std::memcpy(p + indices_at, preview.indices.data(), 12 * nt);
  return out;
}

Result<MeshPreviewHeader> decode_mesh_preview_header(std::string_view data, std::string_view what) {
  if (data.size() < kMeshPreviewHeaderBytes) {
    return fail(Errc::invalid_argument, "{}: {} bytes, shorter than a preview header ({} bytes)", what, data.size(), kMeshPreviewHeaderBytes);
  }
  const auto* p = reinterpret_cast<const std::uint8_t*>(data.data());
  if (std::memcmp(p, kPreviewMagic, 4) != 0) return fail(Errc::invalid_argument, "{}: not a mesh preview (no LSPV magic)", what);
  const auto version = bytes::get<std::uint32_t>(p + 4);
  if (version != kMeshPreviewVersion) return fail(Errc::invalid_argument, "{}: preview version {} (this build reads {})", what, version, kMeshPreviewVersion);
  const auto header_bytes = bytes::get<std::uint32_t>(p + 8);
  if (header_bytes != kMeshPreviewHeaderBytes) return fail(Errc::invalid_argument, "{}: a header of {} bytes (expected {})", what, header_bytes, kMeshPreviewHeaderBytes);
  MeshPreviewHeader h;
  h.flags = bytes::get<std::uint32_t>(p + 12);
  h.generation = bytes::get<std::uint64_t>(p + 16);
  h.slices = bytes::get<std::uint32_t>(p + 24);
  h.slices_planned = bytes::get<std::uint32_t>(p + 28);
  h.vertices = bytes::get<std::uint32_t>(p + 32);
  h.triangles = bytes::get<std::uint32_t>(p + 36);
  h.cell_um = bytes::get<float>(p + 40);
  for (std::size_t a = 0; a < 3; ++a) {
    h.volume_um[a] = bytes::get<float>(p + 44 + 4 * a);
    h.lo[a] = bytes::get<float>(p + 56 + 4 * a);
    h.hi[a] = bytes::get<float>(p + 68 + 4 * a);
  }
  return h;
}

Result<MeshPreview> decode_mesh_preview(std::string_view data, std::string_view what) {
  auto h = decode_mesh_preview_header(data, what);
  if (!h) return fail(h.error());
  const std::size_t nv = h->vertices, nt = h->triangles;
  const std::size_t colours_at = kMeshPreviewHeaderBytes + 12 * nv;
  const std::size_t indices_at = preview_pad4(colours_at + 3 * nv);
  if (data.size() != indices_at + 12 * nt) {
    return fail(Errc::invalid_argument, "{}: {} bytes, but {} vertices and {} triangles take {}", what, data.size(), nv, nt, indices_at + 12 * nt);
  }
  MeshPreview m;
  m.header = *h;
  m.positions.resize(3 * nv);
  m.colours.resize(3 * nv);
  m.indices.resize(3 * nt);
  const char* p = data.data();
  if (nv > 0) {
    std::memcpy(m.positions.data(), p + kMeshPreviewHeaderBytes, 12 * nv);
    std::memcpy(m.colours.data(), p + colours_at, 3 * nv);
  }
  if (nt > 0) std::memcpy(m.indices.data(), p + indices_at, 12 * nt);
  for (std::size_t i = 0; i < m.indices.size(); ++i) {
    if (m.indices[i] >= nv) return fail(Errc::invalid_argument, "{}: index {} of triangle {} names vertex {} of {}", what, i % 3, i / 3, m.indices[i], nv);
  }
  return m;
}

}  // namespace lithoscan::formats
