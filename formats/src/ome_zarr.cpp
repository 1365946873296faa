// SPDX-License-Identifier: GPL-3.0-or-later
// OME-Zarr writer and reader (see ome_zarr.hpp). Follows the published specifications:
//  - Zarr storage specification version 2 (zarr.readthedocs.io/en/stable/spec/v2.html): .zgroup,
//    .zarray (shape, chunks, dtype, compressor, fill_value, order, filters, dimension_separator),
//    chunk keys "i/j/k/..." with "/" as separator, edge chunks stored full size;
//  - OME-NGFF 0.4 (ngff.openmicroscopy.org/0.4): "multiscales" (version, axes with name, type and unit,
//    datasets with path and coordinateTransformations), "omero" channel rendering metadata;
//  - numcodecs' codec configurations as Debian 12's numcodecs 0.11 reads them:
//    {"id": "blosc", "cname", "clevel", "shuffle", "blocksize"} (a Blosc 1 frame) and
//    {"id": "zstd", "level"} (one Zstandard frame that records its content size).
#include "lithoscan/formats/ome_zarr.hpp"

#include <blosc.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zstd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <optional>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"

namespace lithoscan::formats {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using nlohmann::json;

double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

Error errno_error(const fs::path& file, std::string_view what) {
  return Error{errno == ENOSPC ? Errc::resource_exhausted : Errc::io_error,
               fmt::format("{}: {} failed: {}", file.string(), what, std::strerror(errno))};
}

// Writes `file` whole and atomically: DIR/.NAME.tmp, fdatasync (when `sync`), rename over `file`.
// The caller syncs the directory.
Result<void> write_atomic(const fs::path& file, const void* data, std::size_t size, bool sync) {
  const fs::path tmp = file.parent_path() / ("." + file.filename().string() + ".tmp");
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return fail(errno_error(tmp, "open"));
  const auto* p = static_cast<const std::uint8_t*>(data);
  while (size > 0) {
    const ssize_t n = ::write(fd, p, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      auto e = errno_error(tmp, "write");
      ::close(fd);
      ::unlink(tmp.c_str());
      return fail(e);
    }
    p += n;
    size -= static_cast<std::size_t>(n);
  }
  if (sync && ::fdatasync(fd) != 0) {
    auto e = errno_error(tmp, "fdatasync");
    ::close(fd);
    ::unlink(tmp.c_str());
    return fail(e);
  }
  if (::close(fd) != 0) return fail(errno_error(tmp, "close"));
  if (::rename(tmp.c_str(), file.c_str()) != 0) return fail(errno_error(file, "rename"));
  return {};
}

Result<void> write_json(const fs::path& file, const json& j, bool sync) {
  const std::string text = j.dump(2) + "\n";
  LITHOSCAN_TRY(write_atomic(file, text.data(), text.size(), sync));
  if (sync) return sync_directory(file.parent_path());
  return {};
}

Result<void> make_dir(const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return fail(ec == std::errc::no_space_on_device ? Errc::resource_exhausted : Errc::io_error, "{}: cannot create the directory: {}",
                      dir.string(), ec.message());
  return {};
}

std::uint32_t half(std::uint32_t n) { return (n + 1) / 2; }

// 2 x 2 mean, rounded to nearest; an odd last column or row averages the pixels it has.
template <class T>
void halve(const T* src, std::uint32_t w, std::uint32_t h, T* dst) {
  const std::uint32_t w2 = half(w), h2 = half(h);
  for (std::uint32_t y = 0; y < h2; ++y) {
    const T* r0 = src + std::size_t{2 * y} * w;
    T* d = dst + std::size_t{y} * w2;
    std::uint32_t x = 0;
    if (2 * y + 1 < h) {
      const T* r1 = r0 + w;
      for (; 2 * x + 1 < w; ++x) {
        const std::uint32_t s = std::uint32_t{r0[2 * x]} + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1];
        d[x] = static_cast<T>((s + 2) / 4);
      }
      if (x < w2) d[x] = static_cast<T>((std::uint32_t{r0[2 * x]} + r1[2 * x] + 1) / 2);
    } else {
      for (; 2 * x + 1 < w; ++x) d[x] = static_cast<T>((std::uint32_t{r0[2 * x]} + r0[2 * x + 1] + 1) / 2);
      if (x < w2) d[x] = r0[2 * x];
    }
  }
}

json compressor_json(const OmeZarrOptions& o, std::size_t bpp) {
  switch (o.codec) {
    case ZarrCodec::blosc_zstd:
    case ZarrCodec::blosc_lz4:
      return {{"id", "blosc"},
              {"cname", o.codec == ZarrCodec::blosc_zstd ? "zstd" : "lz4"},
              {"clevel", o.level},
              {"shuffle", o.shuffle && bpp > 1 ? 1 : 0},
              {"blocksize", 0}};
    case ZarrCodec::zstd: return {{"id", "zstd"}, {"level", o.level}};
    case ZarrCodec::none: return nullptr;
  }
  return nullptr;
}

struct LevelState {
  std::uint32_t w = 0, h = 0;      // pixels
  std::uint32_t cw = 0, ch = 0;    // chunk x, y (the option, clipped to the level)
  std::uint32_t nx = 0, ny = 0;    // chunks across
  std::vector<std::vector<std::uint8_t>> buffers;  // per channel: chunk_z planes of w x h
};

}  // namespace

Result<ZarrCodec> parse_zarr_codec(std::string_view name) {
  if (name == "blosc-zstd") return ZarrCodec::blosc_zstd;
  if (name == "blosc-lz4") return ZarrCodec::blosc_lz4;
  if (name == "zstd") return ZarrCodec::zstd;
  if (name == "none") return ZarrCodec::none;
  return fail(Errc::invalid_argument, "'{}' is not an OME-Zarr codec (blosc-zstd, blosc-lz4, zstd, none)", name);
}

std::string_view zarr_codec_name(ZarrCodec codec) noexcept {
  switch (codec) {
    case ZarrCodec::blosc_zstd: return "blosc-zstd";
    case ZarrCodec::blosc_lz4: return "blosc-lz4";
    case ZarrCodec::zstd: return "zstd";
    case ZarrCodec::none: return "none";
  }
  return "none";
}

struct OmeZarrWriter::State {
  fs::path dir;
  OmeMetadata meta;
  OmeZarrOptions opt;
  std::uint32_t planned = 0;
  std::size_t bpp = 1;
  std::uint32_t channels = 0;
  std::vector<LevelState> levels;
  std::vector<std::uint32_t> count;  // slices appended per channel
  std::uint32_t published = 0;       // slices the .zarray files count
  bool finished = false;
  ZarrWriterCounters counters;
  std::vector<std::uint8_t> tile, packed;
  ZSTD_CCtx* cctx = nullptr;

  ~State() {
    if (cctx != nullptr) ZSTD_freeCCtx(cctx);
  }

  [[nodiscard]] std::size_t plane_bytes(std::size_t k) const { return std::size_t{levels[k].w} * levels[k].h * bpp; }

  [[nodiscard]] json zarray(std::size_t k, std::uint32_t z) const {
    const auto& l = levels[k];
    return {{"zarr_format", 2},
            {"shape", {1, channels, z, l.h, l.w}},
            {"chunks", {1, 1, opt.chunk_z, l.ch, l.cw}},
            {"dtype", bpp == 1 ? "|u1" : "<u2"},
            {"compressor", compressor_json(opt, bpp)},
            {"fill_value", 0},
            {"order", "C"},
            {"filters", nullptr},
            {"dimension_separator", "/"}};
  }

  [[nodiscard]] json zattrs(bool complete) const {
    json axes = json::array({{{"name", "t"}, {"type", "time"}, {"unit", "second"}},
                             {{"name", "c"}, {"type", "channel"}},
                             {{"name", "z"}, {"type", "space"}, {"unit", "micrometer"}},
                             {{"name", "y"}, {"type", "space"}, {"unit", "micrometer"}},
                             {{"name", "x"}, {"type", "space"}, {"unit", "micrometer"}}});
    json datasets = json::array();
    for (std::size_t k = 0; k < levels.size(); ++k) {
      const double f = std::ldexp(1.0, static_cast<int>(k));
      datasets.push_back({{"path", std::to_string(k)},
                          {"coordinateTransformations",
                           json::array({{{"type", "scale"}, {"scale", {1.0, 1.0, meta.voxel.z_um, meta.voxel.y_um * f, meta.voxel.x_um * f}}}})}});
    }
    const double max_value = std::ldexp(1.0, std::clamp<int>(meta.significant_bits, 1, 16)) - 1.0;
    static constexpr std::array<const char*, 6> kColours{"00FF00", "FF00FF", "FFFFFF", "00FFFF", "FF0000", "0000FF"};
    json chans = json::array();
    for (std::size_t c = 0; c < meta.channels.size(); ++c) {
      chans.push_back({{"label", meta.channels[c].name},
                       {"color", kColours[c % kColours.size()]},
                       {"active", true},
                       {"coefficient", 1},
                       {"family", "linear"},
                       {"inverted", false},
                       {"window", {{"min", 0}, {"max", max_value}, {"start", 0}, {"end", max_value}}}});
    }
    json multiscale = {{"version", "0.4"},
                       {"name", meta.image_name},
                       {"axes", axes},
                       {"datasets", datasets},
                       {"type", "mean"},
                       {"metadata", {{"description", "level k+1 is the 2 x 2 mean of level k in x and y, rounded to nearest; z is not reduced"}}}};
    return {{"multiscales", json::array({multiscale})},
            {"omero", {{"name", meta.image_name}, {"version", "0.4"}, {"channels", chans}, {"rdefs", {{"model", "color"}, {"defaultZ", 0}, {"defaultT", 0}}}}},
            {"lithoscan", {{"complete", complete}, {"slices_planned", planned}, {"significant_bits", meta.significant_bits}}}};
  }

  Result<void> write_zarrays(std::uint32_t z) {
    for (std::size_t k = 0; k < levels.size(); ++k) LITHOSCAN_TRY(write_json(dir / std::to_string(k) / ".zarray", zarray(k, z), opt.sync));
    published = z;
    return {};
  }

  // Compresses tile (raw bytes) into `packed`; returns the bytes to store.
  Result<std::pair<const std::uint8_t*, std::size_t>> compress(std::size_t raw) {
    const auto t0 = Clock::now();
    std::size_t n = raw;
    const std::uint8_t* out = tile.data();
    if (opt.codec == ZarrCodec::blosc_zstd || opt.codec == ZarrCodec::blosc_lz4) {
      packed.resize(raw + BLOSC_MAX_OVERHEAD);
      const int r = blosc_compress_ctx(opt.level, opt.shuffle && bpp > 1 ? BLOSC_SHUFFLE : BLOSC_NOSHUFFLE, bpp, raw, tile.data(), packed.data(),
                                       packed.size(), opt.codec == ZarrCodec::blosc_zstd ? "zstd" : "lz4", 0, 1);
      if (r <= 0) return fail(Errc::internal, "{}: blosc compression failed ({})", dir.string(), r);
      n = static_cast<std::size_t>(r);
      out = packed.data();
    } else if (opt.codec == ZarrCodec::zstd) {
      packed.resize(ZSTD_compressBound(raw));
      const std::size_t r = ZSTD_compressCCtx(cctx, packed.data(), packed.size(), tile.data(), raw, opt.level);
      if (ZSTD_isError(r) != 0U) return fail(Errc::internal, "{}: zstd compression failed: {}", dir.string(), ZSTD_getErrorName(r));
      n = r;
      out = packed.data();
    }
    counters.compress_seconds += since(t0);
    return std::pair{out, n};
  }

  // Writes z-row `zi` of channel c on every level: the first `zs` planes of each buffer are data, the
  // rest of the chunk is the fill value.
  Result<void> write_row(std::uint32_t c, std::uint32_t zi, std::uint32_t zs) {
    for (std::size_t k = 0; k < levels.size(); ++k) {
      const LevelState& l = levels[k];
      const fs::path cdir = dir / std::to_string(k) / "0" / std::to_string(c);
      const fs::path zdir = cdir / std::to_string(zi);
      const std::size_t plane = plane_bytes(k);
      const std::size_t row_bytes = std::size_t{l.cw} * bpp;
      const std::size_t raw = std::size_t{opt.chunk_z} * l.ch * row_bytes;
      tile.resize(raw);
      for (std::uint32_t yi = 0; yi < l.ny; ++yi) {
        const fs::path ydir = zdir / std::to_string(yi);
        LITHOSCAN_TRY(make_dir(ydir));
        for (std::uint32_t xi = 0; xi < l.nx; ++xi) {
          const std::uint32_t x0 = xi * l.cw, y0 = yi * l.ch;
          const std::uint32_t xs = std::min(l.cw, l.w - x0), ys = std::min(l.ch, l.h - y0);
          if (xs < l.cw || ys < l.ch || zs < opt.chunk_z) std::memset(tile.data(), 0, raw);
          for (std::uint32_t z = 0; z < zs; ++z) {
            const std::uint8_t* src = l.buffers[c].data() + z * plane;
            std::uint8_t* dst = tile.data() + std::size_t{z} * l.ch * row_bytes;
            for (std::uint32_t y = 0; y < ys; ++y) {
              std::memcpy(dst + y * row_bytes, src + (std::size_t{y0 + y} * l.w + x0) * bpp, std::size_t{xs} * bpp);
            }
          }
          auto packed_bytes = compress(raw);
          if (!packed_bytes) return fail(packed_bytes.error());
          const auto t0 = Clock::now();
          LITHOSCAN_TRY(write_atomic(ydir / std::to_string(xi), packed_bytes->first, packed_bytes->second, opt.sync));
          counters.write_seconds += since(t0);
          ++counters.chunks;
          counters.raw_bytes += raw;
          counters.stored_bytes += packed_bytes->second;
        }
        if (opt.sync) {
          const auto t0 = Clock::now();
          LITHOSCAN_TRY(sync_directory(ydir));
          counters.write_seconds += since(t0);
        }
      }
      if (opt.sync) {
        const auto t0 = Clock::now();
        LITHOSCAN_TRY(sync_directory(zdir));
        LITHOSCAN_TRY(sync_directory(cdir));
        counters.write_seconds += since(t0);
      }
    }
    return {};
  }

  Result<void> publish_complete_rows() {
    const std::uint32_t least = *std::min_element(count.begin(), count.end());
    const std::uint32_t rows = least / opt.chunk_z * opt.chunk_z;
    if (rows > published) return write_zarrays(rows);
    return {};
  }
};

OmeZarrWriter::OmeZarrWriter(std::unique_ptr<State> state) : s_(std::move(state)) {}
OmeZarrWriter::OmeZarrWriter(OmeZarrWriter&&) noexcept = default;
OmeZarrWriter& OmeZarrWriter::operator=(OmeZarrWriter&&) noexcept = default;
OmeZarrWriter::~OmeZarrWriter() = default;

Result<OmeZarrWriter> OmeZarrWriter::create(const fs::path& dir, const OmeMetadata& meta, std::uint32_t planned_slices,
                                            const OmeZarrOptions& options) {
  if (meta.width == 0 || meta.height == 0 || meta.channels.empty()) {
    return fail(Errc::invalid_argument, "{}: an OME-Zarr stack needs a size and at least one channel ({}x{}, {} channels)", dir.string(), meta.width,
                meta.height, meta.channels.size());
  }
  if (options.chunk_z == 0 || options.chunk_z > 1024 || options.chunk_xy < 16 || options.chunk_xy > 8192) {
    return fail(Errc::invalid_argument, "{}: chunk size {} x {} x {} is out of range (z 1 to 1024, x/y 16 to 8192)", dir.string(), options.chunk_z,
                options.chunk_xy, options.chunk_xy);
  }
  const bool blosc = options.codec == ZarrCodec::blosc_zstd || options.codec == ZarrCodec::blosc_lz4;
  if ((blosc && (options.level < 0 || options.level > 9)) || (options.codec == ZarrCodec::zstd && (options.level < 1 || options.level > 19))) {
    return fail(Errc::invalid_argument, "{}: compression level {} is out of range ({})", dir.string(), options.level, blosc ? "blosc: 0 to 9" : "zstd: 1 to 19");
  }
  if (options.levels > 16) return fail(Errc::invalid_argument, "{}: {} pyramid levels is more than 16", dir.string(), options.levels);
  std::error_code ec;
  if (fs::exists(dir, ec)) return fail(Errc::invalid_argument, "{}: already exists", dir.string());

  auto s = std::make_unique<State>();
  s->dir = dir;
  s->meta = meta;
  s->opt = options;
  s->planned = planned_slices;
  s->bpp = bytes_per_pixel(meta.pixel_type);
  s->channels = static_cast<std::uint32_t>(meta.channels.size());
  s->count.assign(s->channels, 0);
  if (options.codec == ZarrCodec::zstd) {
    s->cctx = ZSTD_createCCtx();
    if (s->cctx == nullptr) return fail(Errc::resource_exhausted, "{}: cannot create a zstd context", dir.string());
  }
  std::uint32_t levels = options.levels;
  if (levels == 0) {
    levels = 1;
    for (std::uint32_t w = meta.width, h = meta.height; std::max(w, h) > 64 && levels < 16; w = half(w), h = half(h)) ++levels;
  }
  std::uint32_t w = meta.width, h = meta.height;
  for (std::uint32_t k = 0; k < levels; ++k, w = half(w), h = half(h)) {
    LevelState l;
    l.w = w;
    l.h = h;
    l.cw = std::min(options.chunk_xy, w);
    l.ch = std::min(options.chunk_xy, h);
    l.nx = (w + l.cw - 1) / l.cw;
    l.ny = (h + l.ch - 1) / l.ch;
    l.buffers.assign(s->channels, std::vector<std::uint8_t>(std::size_t{options.chunk_z} * w * h * s->bpp));
    s->levels.push_back(std::move(l));
  }

  LITHOSCAN_TRY(make_dir(dir));
  LITHOSCAN_TRY(write_json(dir / ".zgroup", json{{"zarr_format", 2}}, options.sync));
  for (std::uint32_t k = 0; k < levels; ++k) {
    for (std::uint32_t c = 0; c < s->channels; ++c) LITHOSCAN_TRY(make_dir(dir / std::to_string(k) / "0" / std::to_string(c)));
    if (options.sync) {
      LITHOSCAN_TRY(sync_directory(dir / std::to_string(k) / "0"));
      LITHOSCAN_TRY(sync_directory(dir / std::to_string(k)));
    }
  }
  LITHOSCAN_TRY(s->write_zarrays(0));
  LITHOSCAN_TRY(write_json(dir / ".zattrs", s->zattrs(false), options.sync));
  if (options.sync) LITHOSCAN_TRY(sync_directory(dir.parent_path().empty() ? fs::path(".") : dir.parent_path()));
  return OmeZarrWriter(std::move(s));
}

Result<void> OmeZarrWriter::append_slice(const FrameSet& frames) {
  if (frames.size() != s_->channels) {
    return fail(Errc::invalid_argument, "{}: a slice of {} frames for {} channels", s_->dir.string(), frames.size(), s_->channels);
  }
  for (std::uint32_t c = 0; c < s_->channels; ++c) LITHOSCAN_TRY(append_plane(c, frames[c]));
  return {};
}

Result<void> OmeZarrWriter::append_plane(std::uint32_t channel, const Frame& frame) {
  State& s = *s_;
  if (s.finished) return fail(Errc::invalid_argument, "{}: finished: no slice can be appended", s.dir.string());
  if (channel >= s.channels) return fail(Errc::invalid_argument, "{}: channel {} of {}", s.dir.string(), channel, s.channels);
  if (frame.width() != s.meta.width || frame.height() != s.meta.height || frame.pixel_type() != s.meta.pixel_type ||
      frame.bytes() != frame.expected_bytes()) {
    return fail(Errc::invalid_argument, "{}: frame of {}x{} {} ({} bytes) for a {}x{} {} stack", s.dir.string(), frame.width(), frame.height(),
                pixel_type_name(frame.pixel_type()), frame.bytes(), s.meta.width, s.meta.height, pixel_type_name(s.meta.pixel_type));
  }
  const std::uint32_t slot = s.count[channel] % s.opt.chunk_z;
  std::memcpy(s.levels[0].buffers[channel].data() + slot * s.plane_bytes(0), frame.data().data(), s.plane_bytes(0));
  const auto t0 = Clock::now();
  for (std::size_t k = 1; k < s.levels.size(); ++k) {
    const LevelState& up = s.levels[k - 1];
    const std::uint8_t* src = up.buffers[channel].data() + slot * s.plane_bytes(k - 1);
    std::uint8_t* dst = s.levels[k].buffers[channel].data() + slot * s.plane_bytes(k);
    if (s.bpp == 1) {
      halve(src, up.w, up.h, dst);
    } else {
      halve(reinterpret_cast<const std::uint16_t*>(src), up.w, up.h, reinterpret_cast<std::uint16_t*>(dst));
    }
  }
  s.counters.downsample_seconds += since(t0);
  ++s.count[channel];
  if (s.count[channel] % s.opt.chunk_z == 0) {
    LITHOSCAN_TRY(s.write_row(channel, s.count[channel] / s.opt.chunk_z - 1, s.opt.chunk_z));
    return s.publish_complete_rows();
  }
  return {};
}

Result<void> OmeZarrWriter::finish() {
  State& s = *s_;
  if (s.finished) return {};
  const std::uint32_t n = s.count[0];
  for (std::uint32_t c = 1; c < s.channels; ++c) {
    if (s.count[c] != n) {
      return fail(Errc::invalid_argument, "{}: channel {} holds {} slices, channel 0 {}: cannot finish", s.dir.string(), c, s.count[c], n);
    }
  }
  if (n % s.opt.chunk_z != 0) {
    for (std::uint32_t c = 0; c < s.channels; ++c) LITHOSCAN_TRY(s.write_row(c, n / s.opt.chunk_z, n % s.opt.chunk_z));
  }
  if (n != s.published) LITHOSCAN_TRY(s.write_zarrays(n));
  LITHOSCAN_TRY(write_json(s.dir / ".zattrs", s.zattrs(true), s.opt.sync));
  s.finished = true;
  for (auto& l : s.levels) {
    for (auto& b : l.buffers) std::vector<std::uint8_t>().swap(b);
  }
  return {};
}

std::uint32_t OmeZarrWriter::slices() const noexcept { return *std::min_element(s_->count.begin(), s_->count.end()); }
std::uint32_t OmeZarrWriter::levels() const noexcept { return static_cast<std::uint32_t>(s_->levels.size()); }
const ZarrWriterCounters& OmeZarrWriter::counters() const noexcept { return s_->counters; }
const fs::path& OmeZarrWriter::path() const noexcept { return s_->dir; }

Result<OmeZarrWriter> rebuild_ome_zarr_from_tiff(const fs::path& tiff, const fs::path& dir, const OmeMetadata& meta, std::uint32_t planned_slices,
                                                 const OmeZarrOptions& options) {
  auto info = probe_tiff(tiff);
  if (!info) return fail(info.error());
  if (info->width != meta.width || info->height != meta.height || info->pixel_type != meta.pixel_type || info->channels != meta.channels.size()) {
    return fail(Errc::invalid_argument, "{}: {}x{} {} with {} channels, the OME-Zarr is to be {}x{} {} with {}", tiff.string(), info->width,
                info->height, pixel_type_name(info->pixel_type), info->channels, meta.width, meta.height, pixel_type_name(meta.pixel_type),
                meta.channels.size());
  }
  std::error_code ec;
  fs::remove_all(dir, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot remove the old OME-Zarr: {}", dir.string(), ec.message());
  auto writer = OmeZarrWriter::create(dir, meta, planned_slices, options);
  if (!writer) return fail(writer.error());
  for (std::uint32_t c = 0; c < info->channels; ++c) {
    LITHOSCAN_TRY(for_each_tiff_slice(tiff, c, false, [&](Frame f) { return writer->append_plane(c, f); }));
  }
  if (writer->slices() != info->slices) {
    return fail(Errc::corrupted_data, "{}: {} slices read back of {}", tiff.string(), writer->slices(), info->slices);
  }
  return writer;
}

// ---------------------------------------------------------------------------------------------------
// Reading.

namespace {

struct Array {
  fs::path dir;
  std::vector<std::uint64_t> shape, chunks;
  std::size_t bpp = 1;
  bool swap = false;
  std::string codec;  // "", "blosc", "zstd"
  std::string cname;
  char separator = '.';
};

Result<json> read_json(const fs::path& file) {
  auto text = read_file(file);
  if (!text) return fail(Errc::parse_error, "{}", text.error().message);
  try {
    return json::parse(*text);
  } catch (const json::exception& e) {
    return fail(Errc::parse_error, "{}: not JSON: {}", file.string(), e.what());
  }
}

Result<Array> read_zarray(const fs::path& dir, std::size_t dims) {
  const fs::path file = dir / ".zarray";
  std::error_code ec;
  if (!fs::exists(file, ec)) return fail(Errc::parse_error, "{}: missing (a multiscales dataset without its array)", file.string());
  auto j = read_json(file);
  if (!j) return fail(j.error());
  auto bad = [&](std::string_view what) { return fail(Errc::parse_error, "{}: {}", file.string(), what); };
  try {
    Array a;
    a.dir = dir;
    if (!j->is_object() || j->value("zarr_format", 0) != 2) return bad("not a Zarr version 2 array (zarr_format: 2)");
    a.shape = j->at("shape").get<std::vector<std::uint64_t>>();
    a.chunks = j->at("chunks").get<std::vector<std::uint64_t>>();
    if (a.shape.size() != dims || a.chunks.size() != dims) {
      return bad(fmt::format("shape and chunks must have {} dimensions (one per axis), not {} and {}", dims, a.shape.size(), a.chunks.size()));
    }
    for (std::size_t i = 0; i < dims; ++i) {
      if (a.chunks[i] == 0 || a.chunks[i] > (1U << 20)) return bad(fmt::format("chunk size {} of dimension {} is out of range", a.chunks[i], i));
      if (a.shape[i] > (1U << 24)) return bad(fmt::format("size {} of dimension {} is out of range", a.shape[i], i));
    }
    const auto dtype = j->at("dtype").get<std::string>();
    if (dtype == "|u1" || dtype == "<u1" || dtype == ">u1") {
      a.bpp = 1;
    } else if (dtype == "<u2" || dtype == ">u2") {
      a.bpp = 2;
      a.swap = (dtype[0] == '>') == (std::endian::native == std::endian::little);
    } else {
      return bad(fmt::format("dtype '{}' is not supported (|u1, <u2, >u2)", dtype));
    }
    if (j->value("order", std::string("C")) != "C") return bad("order must be \"C\"");
    if (j->contains("filters") && !j->at("filters").is_null() && !j->at("filters").empty()) return bad("filters are not supported");
    const auto sep = j->value("dimension_separator", std::string("."));
    if (sep != "." && sep != "/") return bad(fmt::format("dimension_separator '{}' is not \".\" or \"/\"", sep));
    a.separator = sep[0];
    const auto& comp = j->at("compressor");
    if (!comp.is_null()) {
      a.codec = comp.at("id").get<std::string>();
      if (a.codec == "blosc") {
        a.cname = comp.value("cname", std::string("lz4"));
      } else if (a.codec != "zstd") {
        return bad(fmt::format("compressor '{}' is not supported (blosc, zstd or none)", a.codec));
      }
    }
    std::uint64_t chunk_elems = 1;
    for (auto c : a.chunks) chunk_elems *= c;
    if (chunk_elems * a.bpp > (std::uint64_t{1} << 31)) return bad("a chunk of more than 2 GiB");
    // The reader holds one z-row of chunks' planes (chunk z x height x width): bound it before allocating.
    const std::uint64_t plane = a.shape[dims - 1] * a.shape[dims - 2] * a.bpp;
    const std::uint64_t row_z = dims > 2 ? std::min<std::uint64_t>(a.chunks[dims - 3], std::max<std::uint64_t>(a.shape[dims - 3], 1)) : 1;
    if (plane > (std::uint64_t{1} << 31) || plane * row_z > (std::uint64_t{1} << 32)) {
      return bad(fmt::format("{} x {} pixels in z-rows of {} slices is more than the reader's limit (2 GiB a plane, 4 GiB a z-row)",
                             a.shape[dims - 1], a.shape[dims - 2], row_z));
    }
    return a;
  } catch (const json::exception& e) {
    return bad(fmt::format("bad field: {}", e.what()));
  }
}

// Decodes one chunk into `out` (every element of the chunk shape).
Result<void> read_chunk(const Array& a, const std::vector<std::uint64_t>& index, std::vector<std::uint8_t>& out) {
  std::string key;
  for (std::size_t i = 0; i < index.size(); ++i) {
    if (i > 0) key += a.separator;
    key += std::to_string(index[i]);
  }
  const fs::path file = a.dir / key;
  std::size_t expected = a.bpp;
  for (auto c : a.chunks) expected *= c;
  out.resize(expected);
  std::error_code ec;
  if (!fs::exists(file, ec)) return fail(Errc::parse_error, "{}: missing chunk (the array's shape needs it)", file.string());
  auto data = read_file(file);
  if (!data) return fail(Errc::parse_error, "{}", data.error().message);
  if (a.codec.empty()) {
    if (data->size() != expected) return fail(Errc::parse_error, "{}: {} bytes, an uncompressed chunk has {}", file.string(), data->size(), expected);
    std::memcpy(out.data(), data->data(), expected);
  } else if (a.codec == "blosc") {
    std::size_t nbytes = 0;
    if (blosc_cbuffer_validate(data->data(), data->size(), &nbytes) != 0) return fail(Errc::parse_error, "{}: not a valid blosc chunk", file.string());
    if (nbytes != expected) return fail(Errc::parse_error, "{}: the blosc chunk holds {} bytes, the chunk shape needs {}", file.string(), nbytes, expected);
    if (blosc_decompress_ctx(data->data(), out.data(), expected, 1) != static_cast<int>(expected)) {
      return fail(Errc::parse_error, "{}: blosc decompression failed", file.string());
    }
  } else {
    const auto size = ZSTD_getFrameContentSize(data->data(), data->size());
    if (size == ZSTD_CONTENTSIZE_ERROR) return fail(Errc::parse_error, "{}: not a zstd frame", file.string());
    if (size != ZSTD_CONTENTSIZE_UNKNOWN && size != expected) {
      return fail(Errc::parse_error, "{}: the zstd chunk holds {} bytes, the chunk shape needs {}", file.string(), size, expected);
    }
    const std::size_t r = ZSTD_decompress(out.data(), expected, data->data(), data->size());
    if (ZSTD_isError(r) != 0U || r != expected) {
      return fail(Errc::parse_error, "{}: zstd decompression failed{}", file.string(), ZSTD_isError(r) != 0U ? fmt::format(": {}", ZSTD_getErrorName(r)) : "");
    }
  }
  if (a.swap) {
    for (std::size_t i = 0; i + 1 < expected; i += 2) std::swap(out[i], out[i + 1]);
  }
  return {};
}

struct ZarrLayout {
  std::size_t dims = 0;
  int t = -1, c = -1, z = -1;  // axis indices (-1: absent); y = dims - 2, x = dims - 1
};

std::optional<double> unit_to_um(const std::string& unit) {
  static const std::map<std::string, double> kUnits{{"micrometer", 1.0}, {"nanometer", 1e-3}, {"millimeter", 1e3}, {"centimeter", 1e4},
                                                    {"meter", 1e6},      {"angstrom", 1e-4}};
  auto it = kUnits.find(unit);
  if (it == kUnits.end()) return std::nullopt;
  return it->second;
}

struct Parsed {
  OmeZarrInfo info;
  ZarrLayout layout;
  std::vector<Array> arrays;
};

Result<Parsed> parse_store(const fs::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return fail(Errc::not_found, "{}: not a directory (an OME-Zarr is a directory store)", dir.string());
  const fs::path attrs_file = dir / ".zattrs";
  if (!fs::exists(attrs_file, ec)) return fail(Errc::parse_error, "{}: missing (no OME-Zarr metadata)", attrs_file.string());
  auto attrs = read_json(attrs_file);
  if (!attrs) return fail(attrs.error());
  auto bad = [&](std::string_view what) { return fail(Errc::parse_error, "{}: {}", attrs_file.string(), what); };
  Parsed p;
  try {
    if (!attrs->is_object() || !attrs->contains("multiscales") || !(*attrs)["multiscales"].is_array() || (*attrs)["multiscales"].empty()) {
      return bad("no \"multiscales\" list (not OME-NGFF)");
    }
    const json& ms = (*attrs)["multiscales"][0];
    p.info.name = ms.value("name", std::string());
    if (!ms.contains("axes") || !ms["axes"].is_array()) return bad("multiscales[0] has no \"axes\" list (OME-NGFF 0.4)");
    const json& axes = ms["axes"];
    ZarrLayout& lay = p.layout;
    lay.dims = axes.size();
    if (lay.dims < 2 || lay.dims > 5) return bad(fmt::format("{} axes (2 to 5 expected)", lay.dims));
    std::vector<std::string> names, units(lay.dims);
    for (std::size_t i = 0; i < lay.dims; ++i) {
      const json& a = axes[i];
      names.push_back(a.is_string() ? a.get<std::string>() : a.at("name").get<std::string>());
      if (a.is_object() && a.contains("unit")) units[i] = a["unit"].get<std::string>();
    }
    if (names[lay.dims - 1] != "x" || names[lay.dims - 2] != "y") return bad(fmt::format("the last two axes must be y and x, not {}", fmt::join(names, ", ")));
    for (std::size_t i = 0; i + 2 < lay.dims; ++i) {
      int* slot = names[i] == "t" ? &lay.t : names[i] == "c" ? &lay.c : names[i] == "z" ? &lay.z : nullptr;
      if (slot == nullptr || *slot >= 0) return bad(fmt::format("axis '{}' is not supported or repeated (t, c, z, y, x)", names[i]));
      *slot = static_cast<int>(i);
    }
    if (!ms.contains("datasets") || !ms["datasets"].is_array() || ms["datasets"].empty()) return bad("multiscales[0] has no datasets");
    for (const json& d : ms["datasets"]) {
      const auto path = d.at("path").get<std::string>();
      if (path.empty() || path.find("..") != std::string::npos || path.front() == '/') return bad(fmt::format("dataset path '{}' is not a relative path", path));
      auto array = read_zarray(dir / path, lay.dims);
      if (!array) return fail(array.error());
      OmeZarrLevel level;
      level.path = path;
      level.width = static_cast<std::uint32_t>(array->shape[lay.dims - 1]);
      level.height = static_cast<std::uint32_t>(array->shape[lay.dims - 2]);
      level.slices = lay.z >= 0 ? static_cast<std::uint32_t>(array->shape[static_cast<std::size_t>(lay.z)]) : 1;
      level.chunk = {lay.z >= 0 ? static_cast<std::uint32_t>(array->chunks[static_cast<std::size_t>(lay.z)]) : 1,
                     static_cast<std::uint32_t>(array->chunks[lay.dims - 2]), static_cast<std::uint32_t>(array->chunks[lay.dims - 1])};
      level.scale = VoxelSize{std::nan(""), std::nan(""), std::nan("")};
      if (d.contains("coordinateTransformations")) {
        for (const json& t : d["coordinateTransformations"]) {
          if (t.value("type", std::string()) != "scale" || !t.contains("scale")) continue;
          const auto scale = t["scale"].get<std::vector<double>>();
          if (scale.size() != lay.dims) return bad(fmt::format("dataset '{}': a scale of {} values for {} axes", path, scale.size(), lay.dims));
          auto in_um = [&](std::size_t i) {
            const auto f = unit_to_um(units[i]);
            return f && scale[i] > 0 ? scale[i] * *f : std::nan("");
          };
          level.scale.x_um = in_um(lay.dims - 1);
          level.scale.y_um = in_um(lay.dims - 2);
          if (lay.z >= 0) level.scale.z_um = in_um(static_cast<std::size_t>(lay.z));
        }
      }
      if (!p.arrays.empty()) {
        const Array& first = p.arrays.front();
        if (array->bpp != first.bpp) return bad(fmt::format("dataset '{}' has another dtype than dataset '{}'", path, p.info.levels.front().path));
        for (int axis : {lay.t, lay.c}) {
          if (axis >= 0 && array->shape[static_cast<std::size_t>(axis)] != first.shape[static_cast<std::size_t>(axis)]) {
            return bad(fmt::format("dataset '{}' has another size on axis '{}' than dataset '{}'", path, names[static_cast<std::size_t>(axis)],
                                   p.info.levels.front().path));
          }
        }
      }
      p.info.levels.push_back(level);
      p.arrays.push_back(std::move(*array));
    }
    const Array& a0 = p.arrays.front();
    const OmeZarrLevel& l0 = p.info.levels.front();
    p.info.width = l0.width;
    p.info.height = l0.height;
    p.info.slices = l0.slices;
    p.info.channels = lay.c >= 0 ? static_cast<std::uint32_t>(a0.shape[static_cast<std::size_t>(lay.c)]) : 1;
    if (lay.t >= 0 && a0.shape[static_cast<std::size_t>(lay.t)] == 0) return bad("the t axis is empty");
    if (p.info.channels == 0) return bad("the c axis is empty");
    p.info.pixel_type = a0.bpp == 1 ? PixelType::u8 : PixelType::u16;
    p.info.voxel = l0.scale;
    p.info.voxel_known = std::isfinite(l0.scale.x_um) && std::isfinite(l0.scale.y_um) && std::isfinite(l0.scale.z_um);
    p.info.compressor = a0.codec.empty() ? "none" : a0.codec == "blosc" ? "blosc-" + a0.cname : a0.codec;
    if (attrs->contains("omero") && (*attrs)["omero"].contains("channels")) {
      for (const json& ch : (*attrs)["omero"]["channels"]) p.info.channel_names.push_back(ch.value("label", std::string()));
    }
    if (p.info.channel_names.size() != p.info.channels) {
      p.info.channel_names.clear();
      for (std::uint32_t c = 0; c < p.info.channels; ++c) p.info.channel_names.push_back(fmt::format("channel{}", c));
    }
    if (attrs->contains("lithoscan")) p.info.complete = (*attrs)["lithoscan"].value("complete", true);
  } catch (const json::exception& e) {
    return bad(fmt::format("bad field: {}", e.what()));
  }
  return p;
}

}  // namespace

bool is_ome_zarr(const fs::path& path) {
  std::error_code ec;
  if (path.extension() == ".zarr") return true;
  auto trimmed = path;
  if (!trimmed.has_filename()) trimmed = trimmed.parent_path();
  if (trimmed.extension() == ".zarr") return true;
  return fs::is_directory(path, ec) && (fs::exists(path / ".zattrs", ec) || fs::exists(path / ".zgroup", ec));
}

Result<OmeZarrInfo> probe_ome_zarr(const fs::path& dir) {
  auto p = parse_store(dir);
  if (!p) return fail(p.error());
  return std::move(p->info);
}

Result<void> for_each_ome_zarr_slice(const fs::path& dir, std::uint32_t channel, std::uint32_t level,
                                     const std::function<Result<void>(Frame)>& on_slice) {
  auto p = parse_store(dir);
  if (!p) return fail(p.error());
  const OmeZarrInfo& info = p->info;
  if (channel >= info.channels) return fail(Errc::invalid_argument, "{}: channel {} of {} channels", dir.string(), channel, info.channels);
  if (level >= info.levels.size()) return fail(Errc::invalid_argument, "{}: level {} of {} levels", dir.string(), level, info.levels.size());
  const Array& a = p->arrays[level];
  const OmeZarrLevel& l = info.levels[level];
  const ZarrLayout& lay = p->layout;
  const std::size_t dims = lay.dims;
  // Element strides of a chunk (C order).
  std::vector<std::uint64_t> stride(dims, 1);
  for (std::size_t i = dims - 1; i > 0; --i) stride[i - 1] = stride[i] * a.chunks[i];
  std::vector<std::uint64_t> index(dims, 0);
  std::uint64_t within = 0;  // element offset of (t = 0, channel) inside its chunk
  if (lay.c >= 0) {
    const auto ci = static_cast<std::size_t>(lay.c);
    index[ci] = channel / a.chunks[ci];
    within += (channel % a.chunks[ci]) * stride[ci];
  }
  const std::uint64_t cz = lay.z >= 0 ? a.chunks[static_cast<std::size_t>(lay.z)] : 1;
  const std::uint64_t cy = a.chunks[dims - 2], cx = a.chunks[dims - 1];
  const PixelType type = info.pixel_type;
  const std::string name = info.channel_names[channel];
  const double sx = std::isfinite(l.scale.x_um) ? l.scale.x_um : 1.0, sy = std::isfinite(l.scale.y_um) ? l.scale.y_um : 1.0;
  const double sz = std::isfinite(l.scale.z_um) ? l.scale.z_um : 1.0;
  std::vector<std::uint8_t> chunk;
  for (std::uint64_t z0 = 0; z0 < l.slices; z0 += cz) {
    const auto zs = static_cast<std::uint32_t>(std::min<std::uint64_t>(cz, l.slices - z0));
    std::vector<Frame> frames;
    for (std::uint32_t z = 0; z < zs; ++z) frames.push_back(Frame::allocate(l.width, l.height, type));
    if (lay.z >= 0) index[static_cast<std::size_t>(lay.z)] = z0 / cz;
    for (std::uint64_t y0 = 0; y0 < l.height; y0 += cy) {
      for (std::uint64_t x0 = 0; x0 < l.width; x0 += cx) {
        index[dims - 2] = y0 / cy;
        index[dims - 1] = x0 / cx;
        LITHOSCAN_TRY(read_chunk(a, index, chunk));
        const std::uint64_t ys = std::min<std::uint64_t>(cy, l.height - y0), xs = std::min<std::uint64_t>(cx, l.width - x0);
        for (std::uint32_t z = 0; z < zs; ++z) {
          auto out = frames[z].mutable_data();
          const std::uint64_t zoff = within + (lay.z >= 0 ? z * stride[static_cast<std::size_t>(lay.z)] : 0);
          for (std::uint64_t y = 0; y < ys; ++y) {
            std::memcpy(out.data() + ((y0 + y) * l.width + x0) * a.bpp, chunk.data() + (zoff + y * stride[dims - 2]) * a.bpp, xs * a.bpp);
          }
        }
      }
    }
    for (std::uint32_t z = 0; z < zs; ++z) {
      Frame& f = frames[z];
      f.channel = name;
      f.channel_index = static_cast<std::int32_t>(channel);
      f.z_index = static_cast<std::int32_t>(z0 + z);
      f.z_um = static_cast<double>(z0 + z) * sz;
      f.pixel_size_x_um = sx;
      f.pixel_size_y_um = sy;
      f.significant_bits = type == PixelType::u8 ? 8 : 16;
      LITHOSCAN_TRY(on_slice(std::move(f)));
    }
  }
  return {};
}

Result<ImageStack> read_ome_zarr(const fs::path& dir, std::uint32_t channel, std::uint32_t level) {
  auto info = probe_ome_zarr(dir);
  if (!info) return fail(info.error());
  if (level >= info->levels.size()) return fail(Errc::invalid_argument, "{}: level {} of {} levels", dir.string(), level, info->levels.size());
  if (channel >= info->channels) return fail(Errc::invalid_argument, "{}: channel {} of {} channels", dir.string(), channel, info->channels);
  const VoxelSize v = info->levels[level].scale;
  ImageStack stack(v, info->channel_names[channel]);
  LITHOSCAN_TRY(for_each_ome_zarr_slice(dir, channel, level, [&](Frame f) { return stack.append(std::move(f)); }));
  return stack;
}

TiffStackInfo as_stack_info(const OmeZarrInfo& info) {
  TiffStackInfo t;
  t.kind = TiffKind::ome;
  t.width = info.width;
  t.height = info.height;
  t.slices = info.slices;
  t.pages = info.slices * info.channels;
  t.channels = info.channels;
  t.pixel_type = info.pixel_type;
  t.voxel = info.voxel;
  t.voxel_known = info.voxel_known;
  t.channel_names = info.channel_names;
  t.description = "OME-Zarr";
  return t;
}

}  // namespace lithoscan::formats
