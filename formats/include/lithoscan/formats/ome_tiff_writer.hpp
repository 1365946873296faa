// SPDX-License-Identifier: GPL-3.0-or-later
// OmeTiffWriter: appends slices (one plane per channel, XYCZT) to an OME-TIFF so that every slice is
// durable on its own: after append_slice() returns, the pixels, their IFDs, the link from the previous
// IFD and the OME-XML (which now counts the slice) have been written and fdatasync'd. A crash leaves a
// valid file holding every slice that was acknowledged; open_existing() repairs a torn last write
// (a slice whose link or XML update did not reach the disk) and continues appending.
//
// Layout: header, a reserved OME-XML region (ImageDescription of IFD 0, padded with spaces, moved to
// the end of the file if it ever outgrows its room), then per plane [pixels][IFD]. Uncompressed, one
// strip per plane. Classic TIFF unless the planned size exceeds 4 GiB minus a margin, then BigTIFF.
//
// Direct I/O: a durable writer (sync = true) also opens the file with O_DIRECT where the filesystem
// allows it, starts each strip on a 4 KiB boundary (the gap before it is a hole, read as zeros) and
// writes the whole 4 KiB blocks of a page-aligned frame straight from the frame's memory to the device,
// past the page cache; the rest of the strip, the IFDs, links and XML go through the page cache as
// before, in blocks of their own. fdatasync then makes both durable. A frame not aligned to 4 KiB, or a
// filesystem that refuses O_DIRECT (EINVAL at open or at the first write), takes the page-cache path.
// Not thread-safe: one writer thread owns an instance.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <span>
#include <utility>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/formats/ome_xml.hpp"

namespace lithoscan::formats {

enum class TiffFlavour { automatic, classic, big };

struct WriterCounters {
  std::uint64_t slices = 0;
  std::uint64_t bytes = 0;           // pixel bytes written
  double write_seconds = 0.0;        // in pwrite
  double sync_seconds = 0.0;         // in fdatasync
  std::uint64_t direct_bytes = 0;    // of `bytes`, written with O_DIRECT (past the page cache)
};

class OmeTiffWriter {
 public:
  OmeTiffWriter(OmeTiffWriter&&) noexcept;
  OmeTiffWriter& operator=(OmeTiffWriter&&) noexcept;
  ~OmeTiffWriter();

  // Creates `file` (it must not exist). `meta.slices` and `meta.planes` are ignored: the file starts
  // empty. `planned_slices` sizes the XML room and chooses classic or BigTIFF.
  static Result<OmeTiffWriter> create(const std::filesystem::path& file, const OmeMetadata& meta,
                                      std::uint32_t planned_slices, TiffFlavour flavour = TiffFlavour::automatic,
                                      bool sync = true);

  // Opens a file this writer made, keeps its complete slices, drops a torn tail and continues.
  static Result<OmeTiffWriter> open_existing(const std::filesystem::path& file, bool sync = true);

  // Appends one slice: frames[c] is channel c (same count and order as meta.channels; each width x
  // height of the metadata's type). `z_um` and `delta_t_s` go into the Plane elements, and so does the
  // stage position `xy_um` (PositionX, PositionY) when given.
  Result<void> append_slice(const FrameSet& frames, double z_um, double delta_t_s,
                            std::optional<std::pair<double, double>> xy_um = std::nullopt);

  // Group commit: appends several slices with two fdatasyncs for all of them (pixels and IFDs, then the
  // link and the XML) instead of two each. All are durable when it returns, or none is reachable
  // from the file's IFD chain (a crash in between leaves the stack as it was before the call).
  struct SliceToWrite {
    const FrameSet* frames = nullptr;
    double z_um = 0, delta_t_s = 0;
    std::optional<std::pair<double, double>> xy_um;
  };
  Result<void> append_slices(std::span<const SliceToWrite> slices);

  [[nodiscard]] std::uint32_t slices() const noexcept;
  [[nodiscard]] const OmeMetadata& metadata() const noexcept;
  [[nodiscard]] bool big_tiff() const noexcept;
  [[nodiscard]] const WriterCounters& counters() const noexcept;
  [[nodiscard]] const std::filesystem::path& path() const noexcept;

  Result<void> close();

 private:
  struct State;
  explicit OmeTiffWriter(std::unique_ptr<State> state);
  std::unique_ptr<State> s_;
};

}  // namespace lithoscan::formats
