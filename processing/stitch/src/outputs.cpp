// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/stitch_outputs.hpp"

#include <chrono>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/ome_zarr.hpp"

namespace lithoscan::processing::stitch {
namespace fs = std::filesystem;

struct FusedFiles::State {
  fs::path dir;
  VoxelSize voxel;
  std::string channel;
  SliceFn also;
  std::array<std::size_t, 3> size{0, 0, 0};
  std::optional<formats::OmeTiffWriter> tiff;
  std::optional<formats::OmeZarrWriter> zarr;
  double zarr_s = 0;
  // The OME-Zarr is compressed and written on its own thread while the next slices are fused and the
  // OME-TIFF is written (the fused frames are not reused: each slice is its own allocation).
  std::unique_ptr<BoundedQueue<Frame>> zarr_queue;
  std::thread zarr_thread;
  std::optional<Error> zarr_error;  // (the thread's; read after the join)

  ~State() { stop_zarr(); }

  void stop_zarr() {
    if (zarr_queue) zarr_queue->close();
    if (zarr_thread.joinable()) zarr_thread.join();
  }

  void zarr_loop() {
    Frame f;
    for (;;) {
      const auto st = zarr_queue->pop(f, std::chrono::milliseconds(500));
      if (st == QueueStatus::timeout) continue;
      if (st == QueueStatus::closed) break;
      if (zarr_error) continue;
      const auto t0 = std::chrono::steady_clock::now();
      if (auto r = zarr->append_slice(FrameSet{f}); !r) zarr_error = r.error().with_context("fused.ome.zarr");
      zarr_s += seconds_since(t0);
    }
  }

  Result<void> open(const Frame& first) {
    formats::OmeMetadata meta;
    meta.image_name = "fused";
    meta.width = static_cast<std::uint32_t>(size[0]);
    meta.height = static_cast<std::uint32_t>(size[1]);
    meta.pixel_type = first.pixel_type();
    meta.significant_bits = first.significant_bits;
    meta.voxel = voxel;
    meta.channels = {formats::OmeChannel{channel, std::nullopt}};
    const auto slices = static_cast<std::uint32_t>(size[2]);
    auto t = formats::OmeTiffWriter::create(dir / "fused.ome.tif", meta, slices, formats::TiffFlavour::automatic, false);
    if (!t) return fail(t.error());
    tiff.emplace(std::move(*t));
    formats::OmeZarrOptions zo;
    zo.sync = false;  // (as the OME-TIFF: the outputs are written again from the tiles when lost)
    // blosc-lz4 at level 1: the fused mosaic is written after the last tile, when speed counts (blosc-zstd
    // level 3, the stacks' default, took 9.3 of the 13.9 s after the last tile of a 5 x 5 grid of 512 x 512
    // x 80 tiles; bench/stitch/live.sh).
    zo.codec = formats::ZarrCodec::blosc_lz4;
    zo.level = 1;
    auto z = formats::OmeZarrWriter::create(dir / "fused.ome.zarr", meta, slices, zo);
    if (!z) return fail(z.error().with_context("fused.ome.zarr"));
    zarr.emplace(std::move(*z));
    zarr_queue = std::make_unique<BoundedQueue<Frame>>(32);
    zarr_thread = std::thread([this] { zarr_loop(); });
    return {};
  }
};

FusedFiles::FusedFiles(fs::path dir, VoxelSize voxel, std::string channel, SliceFn also) : s_(std::make_unique<State>()) {
  s_->dir = std::move(dir);
  s_->voxel = voxel;
  s_->channel = std::move(channel);
  s_->also = std::move(also);
}

FusedFiles::~FusedFiles() = default;

FusedSink FusedFiles::sink() {
  FusedSink sink;
  sink.begin = [this](const std::array<std::int64_t, 3>&, const std::array<std::size_t, 3>& size) -> Result<void> {
    s_->size = size;
    std::error_code ec;
    fs::create_directories(s_->dir, ec);
    if (ec) return fail(Errc::io_error, "{}: cannot create the output folder: {}", s_->dir.string(), ec.message());
    fs::remove(s_->dir / "fused.ome.tif", ec);
    fs::remove_all(s_->dir / "fused.ome.zarr", ec);
    return {};
  };
  sink.slice = [this](const Frame& f, std::size_t z) -> Result<void> {
    if (!s_->tiff) LITHOSCAN_TRY(s_->open(f));
    if (s_->zarr_queue->push(f, std::chrono::seconds(120)) != QueueStatus::ok) {
      return fail(Errc::timeout, "fused.ome.zarr: the writer did not take slice {} within 120 s", z);
    }
    LITHOSCAN_TRY(s_->tiff->append_slice(FrameSet{f}, f.z_um, 0.0));
    if (s_->also) LITHOSCAN_TRY(s_->also(f, z));
    return {};
  };
  return sink;
}

Result<void> FusedFiles::close() {
  if (s_->zarr) {
    s_->stop_zarr();
    if (s_->zarr_error) return fail(*s_->zarr_error);
    const auto t0 = std::chrono::steady_clock::now();
    if (auto r = s_->zarr->finish(); !r) return fail(r.error().with_context("fused.ome.zarr"));
    s_->zarr_s += seconds_since(t0);
  }
  if (s_->tiff) LITHOSCAN_TRY(s_->tiff->close());
  return {};
}

std::vector<fs::path> FusedFiles::files() const {
  if (!s_->tiff) return {};
  return {s_->dir / "fused.ome.tif", s_->dir / "fused.ome.zarr"};
}

double FusedFiles::zarr_seconds() const noexcept { return s_->zarr_s; }

Result<void> write_positions_csv(const fs::path& file, const std::vector<TileRecord>& tiles, const StitchResult& result, const VoxelSize& voxel) {
  std::string text = "file,x_um,y_um,z_um\n";
  for (std::size_t i = 0; i < tiles.size() && i < result.refined.size(); ++i) {
    const auto& p = result.refined[i];
    text += fmt::format("{},{:.4f},{:.4f},{:.4f}\n", tiles[i].file, p[0] * voxel.x_um, p[1] * voxel.y_um, p[2] * voxel.z_um);
  }
  return write_file_atomic(file, text);
}

nlohmann::json stitch_report(const Stitcher& stitcher, const std::vector<TileRecord>& tiles, const StitchResult& result, const VoxelSize& voxel) {
  nlohmann::json j;
  j["voxel_um"] = {voxel.x_um, voxel.y_um, voxel.z_um};
  j["tiles"] = nlohmann::json::array();
  for (std::size_t i = 0; i < tiles.size() && i < result.refined.size(); ++i) {
    const auto& t = stitcher.tile(i);
    const auto& r = result.refined[i];
    j["tiles"].push_back({{"file", tiles[i].file},
                          {"size_px", {t.stack.width(), t.stack.height(), t.stack.depth()}},
                          {"nominal_um", {tiles[i].nominal_um[0], tiles[i].nominal_um[1], tiles[i].nominal_um[2]}},
                          {"refined_um", {r[0] * voxel.x_um, r[1] * voxel.y_um, r[2] * voxel.z_um}},
                          {"correction_px", {r[0] - t.nominal[0], r[1] - t.nominal[1], r[2] - t.nominal[2]}}});
  }
  j["links"] = nlohmann::json::array();
  for (const auto& l : result.links) {
    nlohmann::json lj{{"a", l.a},
                      {"b", l.b},
                      {"shift_px", {l.estimate.shift[0], l.estimate.shift[1], l.estimate.shift[2]}},
                      {"correlation", l.estimate.ncc},
                      {"peak", l.estimate.peak},
                      {"textured", l.estimate.textured},
                      {"residual_px", {l.residual[0], l.residual[1], l.residual[2]}},
                      {"used", l.used}};
    if (!l.used) lj["dropped"] = l.dropped;
    j["links"].push_back(std::move(lj));
  }
  j["links_dropped"] = result.dropped;
  j["rms_residual_px"] = result.rms_residual;
  j["max_residual_px"] = result.max_residual;
  j["fused"] = {{"files", {"fused.ome.tif", "fused.ome.zarr"}},
                {"origin_um", {static_cast<double>(result.origin[0]) * voxel.x_um, static_cast<double>(result.origin[1]) * voxel.y_um,
                               static_cast<double>(result.origin[2]) * voxel.z_um}},
                {"size_px", {result.size[0], result.size[1], result.size[2]}}};
  return j;
}

}  // namespace lithoscan::processing::stitch
