// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/confocal/live_preview.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <optional>

#include <fmt/format.h>

#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"

namespace lithoscan::processing::confocal {
namespace {

constexpr std::uint32_t kNoCluster = std::numeric_limits<std::uint32_t>::max();
constexpr std::int32_t kCellBias = 1 << 20;  // cell coordinates packed 21 bits each, from -2^20

std::uint64_t preview_cell_key(std::int32_t ix, std::int32_t iy, std::int32_t iz) {
  auto part = [](std::int32_t v) { return static_cast<std::uint64_t>(std::clamp(v + kCellBias, 0, (1 << 21) - 1)); };
  return part(ix) << 42 | part(iy) << 21 | part(iz);
}

// A triangle with its smallest id first, the order (and so the orientation) kept.
std::array<std::uint32_t, 3> preview_canonical(std::uint32_t a, std::uint32_t b, std::uint32_t c) {
  if (b < a && b < c) return {b, c, a};
  if (c < a && c < b) return {c, a, b};
  return {a, b, c};
}

}  // namespace

std::pair<double, double> texture_range(const std::vector<std::uint64_t>& hist, double full_scale) {
  std::uint64_t total = 0;
  for (auto c : hist) total += c;
  const std::size_t bins = hist.size();
  auto percentile = [&](double q) {
    std::uint64_t acc = 0;
    for (std::size_t i = 0; i < bins; ++i) {
      acc += hist[i];
      if (static_cast<double>(acc) >= q * static_cast<double>(total)) return (static_cast<double>(i) + 0.5) * (full_scale + 1.0) / static_cast<double>(bins);
    }
    return full_scale;
  };
  const double lo = percentile(0.005);
  return {lo, std::max(percentile(0.995), lo + 1.0)};
}

// ---------------------------------------------------------------------------------------------------
// VertexClustering

VertexClustering::VertexClustering(double cell_um, std::size_t max_triangles)
    : cell_(cell_um > 0 && std::isfinite(cell_um) ? cell_um : 1.0), max_triangles_(std::max<std::size_t>(max_triangles, 1)) {}

std::uint32_t VertexClustering::find_or_add(std::unordered_map<std::uint64_t, std::uint32_t>& cells, std::vector<Cluster>& clusters,
                                            std::int32_t ix, std::int32_t iy, std::int32_t iz) {
  const auto [it, added] = cells.try_emplace(preview_cell_key(ix, iy, iz), static_cast<std::uint32_t>(clusters.size()));
  if (added) {
    Cluster c;
    c.ix = ix;
    c.iy = iy;
    c.iz = iz;
    clusters.push_back(c);
  }
  return it->second;
}

std::uint32_t VertexClustering::cluster_of(const Eigen::Vector3d& p) {
  return find_or_add(cells_, clusters_, static_cast<std::int32_t>(std::floor(p.x() / cell_)), static_cast<std::int32_t>(std::floor(p.y() / cell_)),
                     static_cast<std::int32_t>(std::floor(p.z() / cell_)));
}

void VertexClustering::add(const TriangleMesh& mesh, std::size_t begin, std::size_t end) {
  end = std::min(end, mesh.faces.size());
  if (begin >= end) return;
  if (vertex_cluster_.size() < mesh.vertices.size()) vertex_cluster_.resize(mesh.vertices.size(), kNoCluster);
  const bool colours = mesh.colors.size() == mesh.vertices.size() && !mesh.colors.empty();
  coloured_ = coloured_ || colours;
  for (std::size_t f = begin; f < end; ++f) {
    const auto& face = mesh.faces[f];
    std::uint32_t ids[3];
    for (int k = 0; k < 3; ++k) {
      const std::uint32_t v = face[k];
      std::uint32_t& c = vertex_cluster_[v];
      if (c == kNoCluster) {
        c = cluster_of(mesh.vertices[v]);
        Cluster& cl = clusters_[c];
        cl.x += mesh.vertices[v].x();
        cl.y += mesh.vertices[v].y();
        cl.z += mesh.vertices[v].z();
        if (colours) {
          cl.r += mesh.colors[v][0];
          cl.g += mesh.colors[v][1];
          cl.b += mesh.colors[v][2];
        }
        ++cl.n;
      }
      ids[k] = c;
    }
    const Eigen::Vector3f nrm = (mesh.vertices[face[1]] - mesh.vertices[face[0]]).cross(mesh.vertices[face[2]] - mesh.vertices[face[0]]).cast<float>();
    for (const auto id : ids) {
      clusters_[id].nx += nrm.x();
      clusters_[id].ny += nrm.y();
      clusters_[id].nz += nrm.z();
    }
    if (ids[0] == ids[1] || ids[1] == ids[2] || ids[0] == ids[2]) continue;
    const auto t = preview_canonical(ids[0], ids[1], ids[2]);
    if (triangle_set_.insert(t).second) triangles_.push_back(t);
  }
  while (triangles_.size() > max_triangles_) coarsen();
}

void VertexClustering::coarsen() {
  cell_ *= 2.0;
  std::vector<Cluster> merged;
  std::unordered_map<std::uint64_t, std::uint32_t> cells;
  cells.reserve(clusters_.size() / 4 + 1);
  std::vector<std::uint32_t> remap(clusters_.size());
  for (std::size_t i = 0; i < clusters_.size(); ++i) {
    const Cluster& c = clusters_[i];
    const std::uint32_t to = find_or_add(cells, merged, c.ix >> 1, c.iy >> 1, c.iz >> 1);  // (>> 1: floor division by 2)
    Cluster& m = merged[to];
    m.x += c.x;
    m.y += c.y;
    m.z += c.z;
    m.r += c.r;
    m.g += c.g;
    m.b += c.b;
    m.nx += c.nx;
    m.ny += c.ny;
    m.nz += c.nz;
    m.n += c.n;
    remap[i] = to;
  }
  clusters_ = std::move(merged);
  cells_ = std::move(cells);
  for (auto& v : vertex_cluster_) {
    if (v != kNoCluster) v = remap[v];
  }
  std::vector<std::array<std::uint32_t, 3>> kept;
  triangle_set_.clear();
  for (const auto& t : triangles_) {
    const std::uint32_t a = remap[t[0]], b = remap[t[1]], c = remap[t[2]];
    if (a == b || b == c || a == c) continue;
    const auto k = preview_canonical(a, b, c);
    if (triangle_set_.insert(k).second) kept.push_back(k);
  }
  triangles_ = std::move(kept);
}

VertexClustering::Snapshot VertexClustering::snapshot() const {
  Snapshot s;
  s.cell_um = cell_;
  std::vector<std::uint32_t> index(clusters_.size(), kNoCluster);
  std::uint32_t used = 0;
  s.indices.reserve(3 * triangles_.size());
  for (const auto& t : triangles_) {
    for (const auto c : t) {
      if (index[c] == kNoCluster) index[c] = used++;
      s.indices.push_back(index[c]);
    }
  }
  s.positions.resize(3 * std::size_t{used});
  s.normals.resize(3 * std::size_t{used});
  if (coloured_) s.colours.resize(3 * std::size_t{used});
  for (std::size_t c = 0; c < clusters_.size(); ++c) {
    if (index[c] == kNoCluster) continue;
    const Cluster& cl = clusters_[c];
    const std::size_t o = 3 * std::size_t{index[c]};
    const double n = std::max<std::uint32_t>(cl.n, 1);
    s.positions[o] = static_cast<float>(cl.x / n);
    s.positions[o + 1] = static_cast<float>(cl.y / n);
    s.positions[o + 2] = static_cast<float>(cl.z / n);
    const float len = std::sqrt(cl.nx * cl.nx + cl.ny * cl.ny + cl.nz * cl.nz);
    if (len > 0) {
      s.normals[o] = cl.nx / len;
      s.normals[o + 1] = cl.ny / len;
      s.normals[o + 2] = cl.nz / len;
    }
    if (coloured_) {
      s.colours[o] = static_cast<std::uint8_t>(std::clamp(std::lround(cl.r / n), 0L, 255L));
      s.colours[o + 1] = static_cast<std::uint8_t>(std::clamp(std::lround(cl.g / n), 0L, 255L));
      s.colours[o + 2] = static_cast<std::uint8_t>(std::clamp(std::lround(cl.b / n), 0L, 255L));
    }
  }
  return s;
}

// ---------------------------------------------------------------------------------------------------
// LivePreview

LivePreview::LivePreview(LivePreviewParams params) : params_(std::move(params)) {
  // A run folder processed before (a resumed run, a re-run): generations go on from its preview's, so
  // that a client's ETag never names two different files.
  std::ifstream in(params_.file, std::ios::binary);
  std::string head(formats::kMeshPreviewHeaderBytes, '\0');
  if (in && in.read(head.data(), static_cast<std::streamsize>(head.size()))) {
    if (auto h = formats::decode_mesh_preview_header(head, params_.file.string())) generation_ = h->generation;
  }
}

LivePreview::~LivePreview() { wait_writer(); }

void LivePreview::wait_writer() {
  if (writer_.valid()) writer_.get();
}

void LivePreview::reset() {
  wait_writer();
  clusters_.reset();
  faces_done_ = 0;
  slices_at_last_ = 0;
  any_ = false;
  std::lock_guard lock(raw_mutex_);
  raw_.clear();
}

void LivePreview::add_slice(const Frame& slice, double lo, double hi) {
  std::lock_guard lock(raw_mutex_);
  if (params_.colours) raw_.push_back(slice);
  lo_ = lo;
  hi_ = hi;
}

void LivePreview::begin(std::uint32_t width, std::uint32_t height, VoxelSize voxel) {
  wait_writer();
  width_ = width;
  height_ = height;
  voxel_ = voxel;
  clusters_ = std::make_unique<VertexClustering>(std::max(voxel.x_um, voxel.y_um), params_.max_triangles);
  faces_done_ = 0;
}

void LivePreview::after_slab(const TriangleMesh& mesh, std::uint32_t slices) {
  if (!clusters_ || params_.every_slices == 0) return;
  const auto t0 = std::chrono::steady_clock::now();
  const double cell_before = clusters_->cell_um();
  clusters_->add(mesh, faces_done_, mesh.faces.size());
  faces_done_ = mesh.faces.size();
  const bool due = slices >= slices_at_last_ + params_.every_slices && (!any_ || seconds_since(last_) >= params_.every_s) &&
                   !(writer_.valid() && writer_.wait_for(std::chrono::seconds(0)) != std::future_status::ready);
  std::optional<VertexClustering::Snapshot> snap;
  if (due) snap = clusters_->snapshot();
  const double ms = 1e3 * seconds_since(t0);
  {
    std::lock_guard lock(stats_mutex_);
    cluster_ms_ += ms;
    cluster_ms_max_ = std::max(cluster_ms_max_, ms);
    if (clusters_->cell_um() != cell_before) ++coarsenings_;
  }
  if (!snap) return;
  wait_writer();  // (ready: checked above)
  slices_at_last_ = slices;
  last_ = std::chrono::steady_clock::now();
  any_ = true;
  writer_ = std::async(std::launch::async, [this, s = std::move(*snap), slices]() mutable {
    const auto t = std::chrono::steady_clock::now();
    if (params_.colours) sample_colours(s);
    auto h = write(s, slices, false, params_.colours);
    const double wms = 1e3 * seconds_since(t);
    std::lock_guard lock(stats_mutex_);
    write_ms_ += wms;
    write_ms_max_ = std::max(write_ms_max_, wms);
    if (!h) last_error_ = h.error().message;
  });
}

void LivePreview::sample_colours(VertexClustering::Snapshot& snap) const {
  std::vector<Frame> raw;
  double lo = 0, hi = 1;
  {
    std::lock_guard lock(raw_mutex_);
    raw = raw_;
    lo = lo_;
    hi = hi_;
  }
  const std::size_t nv = snap.positions.size() / 3;
  snap.colours.assign(3 * nv, 200);
  if (raw.empty() || width_ < 2 || height_ < 2) return;
  const double off = params_.texture_offset_voxels * std::max(voxel_.x_um, voxel_.y_um);
  const std::size_t w = width_, h = height_, d = raw.size();
  // mesh.ply's texture (reconstructor.cpp): grey, trilinear in the raw slices, `off` out along the normal.
  for (std::size_t i = 0; i < nv; ++i) {
    const double qx = static_cast<double>(snap.positions[3 * i]) + off * static_cast<double>(snap.normals[3 * i]);
    const double qy = static_cast<double>(snap.positions[3 * i + 1]) + off * static_cast<double>(snap.normals[3 * i + 1]);
    const double qz = static_cast<double>(snap.positions[3 * i + 2]) + off * static_cast<double>(snap.normals[3 * i + 2]);
    const double gx = std::clamp(qx / voxel_.x_um, 0.0, static_cast<double>(w - 1));
    const double gy = std::clamp(qy / voxel_.y_um, 0.0, static_cast<double>(h - 1));
    const double gz = std::clamp(qz / voxel_.z_um, 0.0, static_cast<double>(d - 1));
    const auto x0 = static_cast<std::uint32_t>(std::min(static_cast<std::size_t>(gx), w - 2));
    const auto y0 = static_cast<std::uint32_t>(std::min(static_cast<std::size_t>(gy), h - 2));
    const auto z0 = std::min(static_cast<std::size_t>(gz), d > 1 ? d - 2 : 0);
    const double fx = gx - x0, fy = gy - y0, fz = d > 1 ? gz - static_cast<double>(z0) : 0.0;
    double v = 0;
    for (std::size_t k = 0; k < 2; ++k) {
      const Frame& plane = raw[std::min(d - 1, z0 + k)];
      const double wz = k ? fz : 1.0 - fz;
      const double a = plane.at(x0, y0), b = plane.at(x0 + 1, y0), c = plane.at(x0, y0 + 1), e = plane.at(x0 + 1, y0 + 1);
      v += wz * ((1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * e));
    }
    const auto g = static_cast<std::uint8_t>(std::clamp((v - lo) / (hi - lo) * 255.0, 0.0, 255.0));
    snap.colours[3 * i] = snap.colours[3 * i + 1] = snap.colours[3 * i + 2] = g;
  }
}

Result<formats::MeshPreviewHeader> LivePreview::write(const VertexClustering::Snapshot& snap, std::uint32_t slices, bool final, bool sampled) {
  formats::MeshPreview p;
  p.header.flags = (final ? formats::kMeshPreviewFinal : 0u) | (sampled ? formats::kMeshPreviewColours : 0u);
  p.header.generation = ++generation_;
  p.header.slices = slices;
  p.header.slices_planned = params_.slices_planned;
  p.header.cell_um = static_cast<float>(snap.cell_um);
  const std::uint32_t depth = std::max(params_.slices_planned, slices);
  p.header.volume_um = {static_cast<float>((width_ - 1) * voxel_.x_um), static_cast<float>((height_ - 1) * voxel_.y_um),
                        static_cast<float>((std::max<std::uint32_t>(depth, 1) - 1) * voxel_.z_um)};
  p.positions = snap.positions;
  p.colours = snap.colours;
  if (p.colours.size() != p.positions.size()) p.colours.assign(p.positions.size(), 200);
  p.indices = snap.indices;
  const std::string bytes = formats::encode_mesh_preview(p);
  std::error_code ec;
  std::filesystem::create_directories(params_.file.parent_path(), ec);
  if (auto r = write_file_atomic(params_.file, bytes); !r) {
    log::get("confocal")->warn("live preview: {}", r.error().describe());
    return fail(r.error());
  }
  {
    std::lock_guard lock(stats_mutex_);
    ++generations_;
    bytes_last_ = bytes.size();
    triangles_last_ = snap.indices.size() / 3;
  }
  if (params_.on_written) {
    params_.on_written({{"step", "reconstruct"},
                        {"file", (std::filesystem::path("results") / params_.file.parent_path().filename() / params_.file.filename()).generic_string()},
                        {"generation", p.header.generation},
                        {"final", final},
                        {"slices", slices},
                        {"slices_planned", params_.slices_planned},
                        {"vertices", snap.positions.size() / 3},
                        {"triangles", snap.indices.size() / 3},
                        {"bytes", bytes.size()},
                        {"cell_um", snap.cell_um}});
  }
  return p.header;
}

Result<void> LivePreview::write_final(const TriangleMesh& mesh, std::uint32_t slices) {
  wait_writer();
  if (width_ == 0) return {};
  const auto t0 = std::chrono::steady_clock::now();
  VertexClustering vc(clusters_ ? clusters_->cell_um() : std::max(voxel_.x_um, voxel_.y_um), params_.max_triangles);
  vc.add(mesh, 0, mesh.faces.size());
  auto snap = vc.snapshot();
  const bool coloured = !snap.colours.empty();
  auto h = write(snap, slices, true, coloured);
  std::lock_guard lock(stats_mutex_);
  final_ms_ = 1e3 * seconds_since(t0);
  if (!h) {
    last_error_ = h.error().message;
    return fail(h.error());
  }
  return {};
}

nlohmann::json LivePreview::report() const {
  std::lock_guard lock(stats_mutex_);
  nlohmann::json j = {{"file", params_.file.filename().string()},
                      {"every_slices", params_.every_slices},
                      {"every_s", params_.every_s},
                      {"max_triangles", params_.max_triangles},
                      {"generations", generations_},
                      {"last_generation", generation_},
                      {"triangles", triangles_last_},
                      {"bytes", bytes_last_},
                      {"cell_um", clusters_ ? clusters_->cell_um() : 0.0},
                      {"coarsenings", coarsenings_},
                      {"cluster_ms_total", cluster_ms_},
                      {"cluster_ms_max", cluster_ms_max_},
                      {"write_ms_total", write_ms_},
                      {"write_ms_max", write_ms_max_},
                      {"final_ms", final_ms_},
                      {"note", "cluster_ms: on the surface thread (every slab's new faces, the snapshot); write_ms: colours and file on the preview's own thread"}};
  if (!last_error_.empty()) j["error"] = last_error_;
  return j;
}

}  // namespace lithoscan::processing::confocal
