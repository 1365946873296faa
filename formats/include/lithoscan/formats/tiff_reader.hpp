// SPDX-License-Identifier: GPL-3.0-or-later
// Reads z-stacks from TIFF files through libtiff: OME-TIFF (Lithoscan's and others'), ImageJ hyperstacks
// and plain multi-page TIFFs; 8- and 16-bit greyscale, and 8-bit RGB (converted to grey on request).
// The voxel size comes from OME-XML, else ImageJ metadata (spacing, unit, XResolution), else is NaN.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"
#include "lithoscan/formats/ome_xml.hpp"

namespace lithoscan::formats {

enum class TiffKind { ome, imagej, plain };

struct TiffStackInfo {
  TiffKind kind = TiffKind::plain;
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::uint32_t pages = 0;
  std::uint32_t slices = 0;      // z
  std::uint32_t channels = 1;    // c (planes are c-fastest: page = c + channels * z for t = 0)
  std::uint16_t samples_per_pixel = 1;
  PixelType pixel_type = PixelType::u8;
  VoxelSize voxel{};             // NaN where the file does not say
  bool voxel_known = false;      // all three sizes known
  std::vector<std::string> channel_names;
  std::optional<OmeMetadata> ome;
  std::string description;       // ImageDescription of the first page
};

// Inspects a file without reading pixels (walks every page to count them and check their sizes).
Result<TiffStackInfo> probe_tiff(const std::filesystem::path& file);

// One channel's stack (index into the channel list). RGB pages are converted to grey
// (0.299 R + 0.587 G + 0.114 B) when `rgb_to_grey`, else refused.
Result<ImageStack> read_tiff_channel(const std::filesystem::path& file, std::uint32_t channel, bool rgb_to_grey = true);

// The same, one slice at a time in z order: `on_slice` gets each frame as soon as it is decoded (so a
// consumer can work while the next page is read); an error from it stops the reading and is returned.
Result<void> for_each_tiff_slice(const std::filesystem::path& file, std::uint32_t channel, bool rgb_to_grey,
                                 const std::function<Result<void>(Frame)>& on_slice);

// Resolves a channel given by name (case-insensitive, with the aliases light/heavy) or by index.
Result<std::uint32_t> find_channel(const TiffStackInfo& info, std::string_view name_or_index);

}  // namespace lithoscan::formats
