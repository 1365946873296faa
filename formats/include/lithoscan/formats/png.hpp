// SPDX-License-Identifier: GPL-3.0-or-later
// PNG output for previews, maps and the daemon's live view (8-bit grey or RGB, through libpng).
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"

namespace lithoscan::formats {

// zlib levels: kPngSmall for files, kPngFast (stored, not compressed) for what is encoded per request
// on loopback (live frames: a 2048 x 2048 frame in about 30-90 ms rather than a second, 4.2 MB instead
// of 3.3 MB).
inline constexpr int kPngSmall = 3;
inline constexpr int kPngFast = 0;

// `channels` 1 (grey) or 3 (RGB), rows top to bottom, `stride` bytes per row.
Result<std::string> encode_png(std::span<const std::uint8_t> pixels, std::uint32_t width, std::uint32_t height,
                               int channels, std::size_t stride, int compression_level = kPngSmall);
Result<void> write_png(const std::filesystem::path& file, std::span<const std::uint8_t> pixels, std::uint32_t width,
                       std::uint32_t height, int channels);

// A frame as 8-bit grey, contrast stretched between its 0.1 and 99.9 percentiles (of the whole frame),
// reduced by `bin` (each output pixel the mean of a bin x bin block; 1: every pixel): the live view's
// cheap encoding (docs/console.md). `pixels` row-major, width x height bytes.
struct GreyImage {
  std::string pixels;
  std::uint32_t width = 0, height = 0, bin = 1;
};
Result<GreyImage> frame_to_grey(const Frame& frame, std::uint32_t bin = 1);

// A frame as an 8-bit grey PNG, contrast stretched between its 0.1 and 99.9 percentiles.
Result<std::string> frame_to_png(const Frame& frame, int compression_level = kPngSmall);

}  // namespace lithoscan::formats
