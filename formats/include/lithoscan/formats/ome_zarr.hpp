// SPDX-License-Identifier: GPL-3.0-or-later
// OME-Zarr (OME-NGFF 0.4 on a Zarr v2 directory store): a writer that stores a z-stack as its slices
// arrive, and a reader that gives the same ImageStack the OME-TIFF reader gives.
//
// Layout (docs/file-formats.md): DIR/.zgroup, DIR/.zattrs (multiscales with axes t/c/z/y/x, units,
// scale transforms; omero channels), one array per pyramid level DIR/0, DIR/1, ... (.zarray, chunks
// 1 x 1 x chunk_z x chunk_xy x chunk_xy, "dimension_separator": "/", so a chunk is DIR/k/t/c/z/y/x).
// Level k+1 is level k averaged over 2 x 2 pixels in x and y (z is kept), rounded to nearest.
//
// Writing: a slice goes into a z-chunk buffer per channel and level; when chunk_z slices are there,
// every chunk of that z-row is compressed and written atomically (FILE.tmp, fdatasync, rename; the
// directories are synced), and only then each level's .zarray grows to count the new slices. So a
// reader (python3-zarr) sees at any time only complete, durable chunks. finish() writes the last,
// partial z-row (padded with the fill value 0, as Zarr v2 edge chunks are) and the final metadata.
// Not thread-safe: one writer thread owns an instance.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/formats/ome_xml.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

namespace lithoscan::formats {

// blosc_* are Blosc 1 (libblosc) with the named inner codec; zstd is a plain Zstandard frame.
enum class ZarrCodec { blosc_zstd, blosc_lz4, zstd, none };

struct OmeZarrOptions {
  ZarrCodec codec = ZarrCodec::blosc_zstd;
  int level = 3;               // blosc clevel (1..9) or zstd level (1..19)
  bool shuffle = true;         // blosc byte shuffle (helps uint16)
  std::uint32_t chunk_z = 16;  // slices per chunk
  std::uint32_t chunk_xy = 256;
  std::uint32_t levels = 0;    // pyramid levels; 0: halve until the largest side is at most 64 pixels
  bool sync = true;            // fdatasync chunks and metadata
};

struct ZarrWriterCounters {
  std::uint64_t chunks = 0;
  std::uint64_t raw_bytes = 0;
  std::uint64_t stored_bytes = 0;
  double compress_seconds = 0.0;
  double write_seconds = 0.0;  // open, write, fdatasync, rename, directory syncs
  double downsample_seconds = 0.0;
};

// "blosc-zstd", "blosc-lz4", "zstd", "none" <-> the codec.
Result<ZarrCodec> parse_zarr_codec(std::string_view name);
std::string_view zarr_codec_name(ZarrCodec codec) noexcept;

class OmeZarrWriter {
 public:
  OmeZarrWriter(OmeZarrWriter&&) noexcept;
  OmeZarrWriter& operator=(OmeZarrWriter&&) noexcept;
  ~OmeZarrWriter();

  // Creates the directory `dir` (it must not exist) with its metadata and empty arrays (z = 0).
  // `meta.slices` and `meta.planes` are ignored. `planned_slices` is only recorded.
  static Result<OmeZarrWriter> create(const std::filesystem::path& dir, const OmeMetadata& meta, std::uint32_t planned_slices,
                                      const OmeZarrOptions& options = {});

  // Appends one slice: frames[c] is channel c, each width x height of the metadata's type.
  Result<void> append_slice(const FrameSet& frames);
  // Appends the next slice of one channel (channels may advance separately, e.g. when rebuilding from
  // a TIFF one channel at a time); the metadata grows when every channel completed a z-row.
  Result<void> append_plane(std::uint32_t channel, const Frame& frame);

  // Writes the partial z-row of every level and the final metadata. Every channel must hold the same
  // number of slices. Idempotent; nothing can be appended after it.
  Result<void> finish();

  [[nodiscard]] std::uint32_t slices() const noexcept;  // slices of every channel appended so far
  [[nodiscard]] std::uint32_t levels() const noexcept;
  [[nodiscard]] const ZarrWriterCounters& counters() const noexcept;
  [[nodiscard]] const std::filesystem::path& path() const noexcept;

 private:
  struct State;
  explicit OmeZarrWriter(std::unique_ptr<State> state);
  std::unique_ptr<State> s_;
};

// Resume after a crash: `dir` (whatever a killed writer left there, or nothing) is removed and written
// again from every slice of the OME-TIFF `tiff` (one channel at a time); the returned writer continues
// after them. `meta` must describe the TIFF's stack (sizes, type, channels).
Result<OmeZarrWriter> rebuild_ome_zarr_from_tiff(const std::filesystem::path& tiff, const std::filesystem::path& dir,
                                                 const OmeMetadata& meta, std::uint32_t planned_slices,
                                                 const OmeZarrOptions& options = {});

struct OmeZarrLevel {
  std::string path;                    // "0", "1", ...
  std::uint32_t width = 0, height = 0, slices = 0;
  std::array<std::uint32_t, 3> chunk{};  // z, y, x
  VoxelSize scale{};                   // the level's voxel size (um) from its scale transform
};

struct OmeZarrInfo {
  std::string name;
  std::uint32_t width = 0, height = 0, slices = 0, channels = 1;  // level 0
  PixelType pixel_type = PixelType::u8;
  VoxelSize voxel{};
  bool voxel_known = false;            // space axes with a known unit (converted to um)
  std::vector<std::string> channel_names;
  std::vector<OmeZarrLevel> levels;
  std::string compressor;              // "blosc-zstd", "zstd", "none", ...
  bool complete = true;                // false while a Lithoscan writer is still writing it
};

// True for a directory holding .zattrs or .zgroup, or a path ending in ".zarr".
bool is_ome_zarr(const std::filesystem::path& path);

// Reads and checks the metadata (every level's .zarray against the multiscales), no pixels.
Result<OmeZarrInfo> probe_ome_zarr(const std::filesystem::path& dir);

// One channel of one level, every slice. A missing or wrongly sized chunk is an error naming it.
Result<ImageStack> read_ome_zarr(const std::filesystem::path& dir, std::uint32_t channel = 0, std::uint32_t level = 0);
// The same, one slice at a time in z order (one z-row of chunks in memory).
Result<void> for_each_ome_zarr_slice(const std::filesystem::path& dir, std::uint32_t channel, std::uint32_t level,
                                     const std::function<Result<void>(Frame)>& on_slice);

// The metadata as the TIFF reader describes a stack (kind ome, no OME-XML), for find_channel() and the
// CLI's stack commands.
TiffStackInfo as_stack_info(const OmeZarrInfo& info);

}  // namespace lithoscan::formats
