// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/tiff_reader.hpp"

#include <tiffio.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <optional>

#include <fmt/format.h>

namespace lithoscan::formats {
namespace {

struct TiffCloser {
  void operator()(TIFF* t) const { TIFFClose(t); }
};
using TiffPtr = std::unique_ptr<TIFF, TiffCloser>;

// libtiff reports through global handlers; collect the last message for our error instead of stderr.
thread_local std::string g_last_tiff_error;

void error_handler(const char* module, const char* fmt_text, va_list ap) {
  char buf[512];
  std::vsnprintf(buf, sizeof buf, fmt_text, ap);
  g_last_tiff_error = module ? fmt::format("{}: {}", module, buf) : std::string(buf);
}
void warning_handler(const char*, const char*, va_list) {}

Result<TiffPtr> open(const std::filesystem::path& file) {
  static const bool installed = [] {
    TIFFSetErrorHandler(error_handler);
    TIFFSetWarningHandler(warning_handler);
    return true;
  }();
  (void)installed;
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return fail(Errc::not_found, "{}: no such file", file.string());
  g_last_tiff_error.clear();
  // "m": read, not memory-mapped. A mapped stack counts in the reader's resident memory until it is
  // closed (0.47 GB of a 397 x 753 x 753 16-bit stack at the end of a reconstruction: peak 2.34 GB
  // mapped, 2.07 GB read; issue 23), and every page is read once anyway.
  TIFF* t = TIFFOpen(file.c_str(), "rm");
  if (t == nullptr) {
    return fail(Errc::parse_error, "{}: not a readable TIFF ({})", file.string(),
                g_last_tiff_error.empty() ? "libtiff refused it" : g_last_tiff_error);
  }
  return TiffPtr(t);
}

// The "next IFD" offset stored after the current directory, read from the file itself: libtiff stops
// without a word at an offset past the end of a cut file, so a caller cannot otherwise tell a truncated
// file from a shorter one.
std::optional<std::uint64_t> next_directory_offset(TIFF* t, std::uint64_t dir, const std::filesystem::path& file) {
  const bool big = TIFFIsBigTIFF(t) != 0, swapped = TIFFIsByteSwapped(t) != 0;
  std::ifstream in(file, std::ios::binary);
  if (!in) return std::nullopt;
  auto read_uint = [&](std::uint64_t at, std::size_t bytes) -> std::optional<std::uint64_t> {
    unsigned char b[8] = {};
    in.seekg(static_cast<std::streamoff>(at));
    if (!in.read(reinterpret_cast<char*>(b), static_cast<std::streamsize>(bytes))) return std::nullopt;
    std::uint64_t v = 0;
    for (std::size_t i = 0; i < bytes; ++i) {
      const std::size_t k = swapped ? i : bytes - 1 - i;  // most significant byte first
      v = (v << 8) | b[k];
    }
    return v;
  };
  const auto entries = read_uint(dir, big ? 8 : 2);
  if (!entries) return std::nullopt;
  return read_uint(dir + (big ? 8 : 2) + *entries * (big ? 20 : 12), big ? 8 : 4);
}

std::map<std::string, std::string> imagej_fields(const std::string& description) {
  std::map<std::string, std::string> out;
  std::size_t pos = 0;
  while (pos < description.size()) {
    const std::size_t end = description.find('\n', pos);
    const std::string line = description.substr(pos, end == std::string::npos ? std::string::npos : end - pos);
    const std::size_t eq = line.find('=');
    if (eq != std::string::npos) out[line.substr(0, eq)] = line.substr(eq + 1);
    if (end == std::string::npos) break;
    pos = end + 1;
  }
  return out;
}

double unit_to_um(const std::string& unit) {
  if (unit == "micron" || unit == "um" || unit == "\xC2\xB5m" || unit == "\\u00B5m" || unit == "microns") return 1.0;
  if (unit == "nm") return 1e-3;
  if (unit == "mm") return 1e3;
  if (unit == "cm") return 1e4;
  if (unit == "m") return 1e6;
  return std::nan("");
}

std::optional<double> to_double(const std::string& s) {
  double v = 0;
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || !std::isfinite(v)) return std::nullopt;
  return v;
}

}  // namespace

Result<TiffStackInfo> probe_tiff(const std::filesystem::path& file) {
  auto tif = open(file);
  if (!tif) return fail(tif.error());
  TIFF* t = tif->get();
  TiffStackInfo info;
  std::uint32_t w = 0, h = 0;
  std::uint16_t bits = 0, spp = 1, format = SAMPLEFORMAT_UINT;
  TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
  TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
  TIFFGetFieldDefaulted(t, TIFFTAG_BITSPERSAMPLE, &bits);
  TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLESPERPIXEL, &spp);
  TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLEFORMAT, &format);
  if (w == 0 || h == 0) return fail(Errc::parse_error, "{}: first page has no size", file.string());
  if (format != SAMPLEFORMAT_UINT || (bits != 8 && bits != 16)) {
    return fail(Errc::not_supported, "{}: {}-bit {} samples are not supported (8- or 16-bit unsigned are)", file.string(),
                bits, format == SAMPLEFORMAT_IEEEFP ? "floating-point" : format == SAMPLEFORMAT_INT ? "signed" : "unsigned");
  }
  if (spp != 1 && !(spp == 3 && bits == 8)) {
    return fail(Errc::not_supported, "{}: {} samples per pixel are not supported (1, or 3 for 8-bit RGB)", file.string(), spp);
  }
  info.width = w;
  info.height = h;
  info.samples_per_pixel = spp;
  info.pixel_type = bits == 8 ? PixelType::u8 : PixelType::u16;
  char* desc = nullptr;
  if (TIFFGetField(t, TIFFTAG_IMAGEDESCRIPTION, &desc) && desc != nullptr) info.description = desc;
  float xres = 0, yres = 0;
  std::uint16_t res_unit = RESUNIT_NONE;
  const bool has_xres = TIFFGetField(t, TIFFTAG_XRESOLUTION, &xres) && xres > 0;
  const bool has_yres = TIFFGetField(t, TIFFTAG_YRESOLUTION, &yres) && yres > 0;
  TIFFGetFieldDefaulted(t, TIFFTAG_RESOLUTIONUNIT, &res_unit);
  const double x_res = static_cast<double>(xres), y_res = static_cast<double>(yres);

  // Count pages and check that they all match the first. libtiff reports a page chain that points past
  // the end (a cut file) as an error while walking it.
  g_last_tiff_error.clear();
  std::uint32_t pages = 0;
  std::uint64_t last_dir = 0;
  do {
    last_dir = TIFFCurrentDirOffset(t);
    std::uint32_t pw = 0, ph = 0;
    std::uint16_t pb = 0, ps = 1;
    TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &pw);
    TIFFGetField(t, TIFFTAG_IMAGELENGTH, &ph);
    TIFFGetFieldDefaulted(t, TIFFTAG_BITSPERSAMPLE, &pb);
    TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLESPERPIXEL, &ps);
    if (pw != w || ph != h || pb != bits || ps != spp) {
      return fail(Errc::parse_error, "{}: page {} is {}x{} with {} x {}-bit samples, page 0 is {}x{} with {} x {}-bit",
                  file.string(), pages, pw, ph, ps, pb, w, h, spp, bits);
    }
    ++pages;
  } while (TIFFReadDirectory(t));
  if (!g_last_tiff_error.empty() && pages == 0) return fail(Errc::parse_error, "{}: {}", file.string(), g_last_tiff_error);
  bool chain_cut = !g_last_tiff_error.empty();
  std::string chain_error = g_last_tiff_error;
  if (!chain_cut) {
    std::error_code size_ec;
    const auto size = std::filesystem::file_size(file, size_ec);
    const auto next = next_directory_offset(t, last_dir, file);
    if (!next) {
      chain_cut = true;
      chain_error = fmt::format("the directory of page {} ends past the end of the file", pages);
    } else if (!size_ec && *next != 0 && *next >= size) {
      chain_cut = true;
      chain_error = fmt::format("page {} points to a next page at byte {}, past the end of the file ({} bytes)", pages, *next, size);
    }
  }
  info.pages = pages;
  info.slices = pages;
  info.voxel = VoxelSize{std::nan(""), std::nan(""), std::nan("")};

  if (info.description.find("<OME") != std::string::npos || info.description.find(":OME") != std::string::npos) {
    auto ome = parse_ome_xml(info.description);
    if (!ome) return fail(ome.error().with_context(file.string()));
    info.kind = TiffKind::ome;
    info.channels = static_cast<std::uint32_t>(std::max<std::size_t>(ome->channels.size(), 1));
    if (ome->width != w || ome->height != h) {
      return fail(Errc::parse_error, "{}: OME-XML says {}x{}, the pages are {}x{}", file.string(), ome->width, ome->height, w, h);
    }
    if (ome->dimension_order.rfind("XYC", 0) != 0 && info.channels > 1) {
      return fail(Errc::not_supported, "{}: dimension order {} with several channels is not supported (XYC.. is)",
                  file.string(), ome->dimension_order);
    }
    const std::uint32_t planes = ome->slices * info.channels;
    if (pages < planes) {
      // A stack still being written or cut short: use the complete slices.
      info.slices = pages / info.channels;
    } else {
      info.slices = ome->slices;
    }
    info.voxel = ome->voxel;
    for (const auto& c : ome->channels) info.channel_names.push_back(c.name);
    info.ome = std::move(*ome);
  } else if (info.description.rfind("ImageJ=", 0) == 0) {
    info.kind = TiffKind::imagej;
    const auto f = imagej_fields(info.description);
    auto get = [&](const char* key) -> std::optional<double> {
      auto it = f.find(key);
      return it == f.end() ? std::nullopt : to_double(it->second);
    };
    info.channels = static_cast<std::uint32_t>(get("channels").value_or(1));
    const auto slices = get("slices");
    info.slices = slices ? static_cast<std::uint32_t>(*slices) : pages / std::max(1u, info.channels);
    if (info.channels == 0) info.channels = 1;
    if (info.slices * info.channels > pages) info.slices = pages / info.channels;
    const double unit = f.count("unit") ? unit_to_um(f.at("unit")) : std::nan("");
    if (has_xres && std::isfinite(unit)) info.voxel.x_um = unit / x_res;
    if (has_yres && std::isfinite(unit)) info.voxel.y_um = unit / y_res;
    if (auto sp = get("spacing"); sp && std::isfinite(unit)) info.voxel.z_um = *sp * unit;
    for (std::uint32_t c = 0; c < info.channels; ++c) info.channel_names.push_back(fmt::format("channel{}", c));
  } else {
    info.kind = TiffKind::plain;
    // A plain or ImageJ file has no other record of its length: a cut chain is a truncated file, not a
    // shorter stack (an OME-TIFF being written is read up to its last complete slice above).
    if (chain_cut) {
      return fail(Errc::parse_error, "{}: the file is truncated or corrupt after page {}: {}", file.string(), pages, chain_error);
    }
    if (has_xres && res_unit == RESUNIT_CENTIMETER) info.voxel.x_um = 1e4 / x_res;
    if (has_yres && res_unit == RESUNIT_CENTIMETER) info.voxel.y_um = 1e4 / y_res;
    info.channel_names.push_back("channel0");
  }
  if (info.samples_per_pixel == 3 && info.channel_names.size() == 1) info.channel_names[0] = "grey";
  info.voxel_known = std::isfinite(info.voxel.x_um) && std::isfinite(info.voxel.y_um) && std::isfinite(info.voxel.z_um) &&
                     info.voxel.x_um > 0 && info.voxel.y_um > 0 && info.voxel.z_um > 0;
  return info;
}

Result<std::uint32_t> find_channel(const TiffStackInfo& info, std::string_view name_or_index) {
  std::uint32_t index = 0;
  auto [p, ec] = std::from_chars(name_or_index.data(), name_or_index.data() + name_or_index.size(), index);
  if (ec == std::errc() && p == name_or_index.data() + name_or_index.size()) {
    if (index >= info.channels) {
      return fail(Errc::invalid_argument, "channel index {} is out of range (the stack has {} channels)", index, info.channels);
    }
    return index;
  }
  auto lower = [](std::string_view s) {
    std::string o(s);
    for (auto& c : o) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    return o;
  };
  std::string wanted = lower(name_or_index);
  if (wanted == "light") wanted = "reflection";
  if (wanted == "heavy") wanted = "fluorescence";
  std::string names;
  for (std::uint32_t c = 0; c < info.channel_names.size(); ++c) {
    if (lower(info.channel_names[c]) == wanted) return c;
    names += (names.empty() ? "" : ", ") + info.channel_names[c];
  }
  return fail(Errc::invalid_argument, "no channel '{}' in the stack (channels: {})", name_or_index, names);
}

Result<ImageStack> read_tiff_channel(const std::filesystem::path& file, std::uint32_t channel, bool rgb_to_grey) {
  auto info = probe_tiff(file);
  if (!info) return fail(info.error());
  const std::string name = channel < info->channel_names.size() ? info->channel_names[channel] : "channel";
  ImageStack stack(info->voxel, name);
  LITHOSCAN_TRY(for_each_tiff_slice(file, channel, rgb_to_grey, [&](Frame f) { return stack.append(std::move(f)); }));
  return stack;
}

Result<void> for_each_tiff_slice(const std::filesystem::path& file, std::uint32_t channel, bool rgb_to_grey,
                                 const std::function<Result<void>(Frame)>& on_slice) {
  auto info = probe_tiff(file);
  if (!info) return fail(info.error());
  if (channel >= info->channels) {
    return fail(Errc::invalid_argument, "{}: channel {} does not exist (the stack has {})", file.string(), channel, info->channels);
  }
  if (info->samples_per_pixel == 3 && !rgb_to_grey) {
    return fail(Errc::not_supported, "{}: RGB pages need conversion to grey", file.string());
  }
  auto tif = open(file);
  if (!tif) return fail(tif.error());
  TIFF* t = tif->get();
  const std::string name = channel < info->channel_names.size() ? info->channel_names[channel] : "channel";
  const std::size_t bpp = bytes_per_pixel(info->pixel_type);
  // The digitiser depth: OME SignificantBits (a 12-bit detector in 16-bit pixels), else the sample size.
  const int sample_bits = info->pixel_type == PixelType::u8 ? 8 : 16;
  const auto significant_bits = static_cast<std::uint8_t>(
      info->ome && info->ome->significant_bits >= 1 && info->ome->significant_bits <= sample_bits ? info->ome->significant_bits : sample_bits);
  const std::size_t pixel_bytes = info->samples_per_pixel * bpp;  // one interleaved pixel
  std::vector<std::uint8_t> line;
  for (std::uint32_t z = 0; z < info->slices; ++z) {
    const std::uint32_t page = channel + info->channels * z;
    if (!TIFFSetDirectory(t, static_cast<tdir_t>(page))) {
      return fail(Errc::parse_error, "{}: cannot reach page {} (truncated file?)", file.string(), page);
    }
    // The loops below read interleaved pixels: a page whose samples are stored as separate planes, or
    // whose rows or tiles hold fewer bytes than that, is refused (an RGB page with PlanarConfiguration 2
    // read past its row buffer; found by tests/fuzz, regressions/tiff/).
    std::uint16_t planar = PLANARCONFIG_CONTIG;
    TIFFGetFieldDefaulted(t, TIFFTAG_PLANARCONFIG, &planar);
    if (info->samples_per_pixel > 1 && planar != PLANARCONFIG_CONTIG) {
      return fail(Errc::not_supported, "{}: page {} stores its {} samples as separate planes (only interleaved pixels are supported)",
                  file.string(), page, info->samples_per_pixel);
    }
    // A page must store enough bytes for its pixels (uncompressed), or at least 1/4096 of them
    // (compressed: deflate's best ratio is about 1:1000), so that a small file whose header claims a huge
    // page is refused before the frame is allocated (such a file spent minutes in memset; tests/fuzz).
    std::uint64_t page_stored = 0;
    std::uint16_t page_compression = COMPRESSION_NONE;
    {
      const bool tiled_page = TIFFIsTiled(t) != 0;
      const std::uint32_t pieces = tiled_page ? TIFFNumberOfTiles(t) : TIFFNumberOfStrips(t);
      std::uint64_t* counts = nullptr;
      std::uint64_t stored = 0;
      std::error_code size_ec;
      const std::uint64_t file_bytes = std::filesystem::file_size(file, size_ec);
      if (TIFFGetField(t, tiled_page ? TIFFTAG_TILEBYTECOUNTS : TIFFTAG_STRIPBYTECOUNTS, &counts) != 0 && counts != nullptr) {
        for (std::uint32_t i = 0; i < pieces && stored < file_bytes; ++i) stored += std::min<std::uint64_t>(counts[i], file_bytes);
      }
      stored = std::min(stored, file_bytes);
      std::uint16_t compression = COMPRESSION_NONE;
      TIFFGetFieldDefaulted(t, TIFFTAG_COMPRESSION, &compression);
      const std::uint64_t raw = std::uint64_t{info->width} * info->height * pixel_bytes;
      if (compression == COMPRESSION_NONE ? stored < raw : stored < raw / 4096) {
        return fail(Errc::corrupted_data, "{}: page {} stores {} bytes, too few for {}x{} pixels ({} bytes; truncated file?)",
                    file.string(), page, stored, info->width, info->height, raw);
      }
      page_stored = stored;
      page_compression = compression;
    }
    if (TIFFIsTiled(t) == 0) {
      const tmsize_t line_bytes = TIFFScanlineSize(t);
      if (line_bytes <= 0 || static_cast<std::size_t>(line_bytes) < pixel_bytes * info->width) {
        return fail(Errc::corrupted_data, "{}: page {} has rows of {} bytes, {} pixels need {}", file.string(), page, line_bytes,
                    info->width, pixel_bytes * info->width);
      }
      line.resize(static_cast<std::size_t>(line_bytes));
    }
    Frame f = Frame::allocate(info->width, info->height, info->pixel_type);
    f.channel = name;
    f.channel_index = static_cast<std::int32_t>(channel);
    f.z_index = static_cast<std::int32_t>(z);
    f.z_um = std::isfinite(info->voxel.z_um) ? z * info->voxel.z_um : z;
    f.pixel_size_x_um = info->voxel.x_um;
    f.pixel_size_y_um = info->voxel.y_um;
    f.significant_bits = significant_bits;
    auto out = f.mutable_data();
    const bool tiled = TIFFIsTiled(t) != 0;
    if (tiled) {
      // Tiled pages: read tile by tile.
      std::uint32_t tw = 0, th = 0;
      TIFFGetField(t, TIFFTAG_TILEWIDTH, &tw);
      TIFFGetField(t, TIFFTAG_TILELENGTH, &th);
      const tmsize_t tile_bytes = TIFFTileSize(t);
      if (tw == 0 || th == 0 || tile_bytes <= 0 || static_cast<std::uint64_t>(tile_bytes) < std::uint64_t{tw} * th * pixel_bytes) {
        return fail(Errc::corrupted_data, "{}: page {} has {}x{} tiles of {} bytes", file.string(), page, tw, th, tile_bytes);
      }
      // The same bound for one tile: a small image with huge tiles would allocate the tile buffer (GBs
      // from a 737-byte file; tests/fuzz, regressions/tiff/).
      const auto one_tile = static_cast<std::uint64_t>(tile_bytes);
      if (page_compression == COMPRESSION_NONE ? page_stored < one_tile : page_stored < one_tile / 4096) {
        return fail(Errc::corrupted_data, "{}: page {} stores {} bytes, too few for its {}x{} tiles ({} bytes each; truncated file?)",
                    file.string(), page, page_stored, tw, th, one_tile);
      }
      std::vector<std::uint8_t> tile(static_cast<std::size_t>(tile_bytes));
      const std::size_t spp = info->samples_per_pixel;
      for (std::uint32_t ty = 0; ty < info->height; ty += th) {
        for (std::uint32_t tx = 0; tx < info->width; tx += tw) {
          if (TIFFReadTile(t, tile.data(), tx, ty, 0, 0) < 0) {
            return fail(Errc::corrupted_data, "{}: page {}: tile ({}, {}) unreadable: {}", file.string(), page, tx, ty, g_last_tiff_error);
          }
          for (std::uint32_t y = ty; y < std::min(ty + th, info->height); ++y) {
            for (std::uint32_t x = tx; x < std::min(tx + tw, info->width); ++x) {
              const std::uint8_t* src = tile.data() + ((y - ty) * tw + (x - tx)) * spp * bpp;
              std::byte* dst = out.data() + (static_cast<std::size_t>(y) * info->width + x) * bpp;
              if (spp == 3) {
                dst[0] = static_cast<std::byte>(std::lround(0.299 * src[0] + 0.587 * src[1] + 0.114 * src[2]));
              } else {
                std::memcpy(dst, src, bpp);
              }
            }
          }
        }
      }
    } else {
      for (std::uint32_t y = 0; y < info->height; ++y) {
        if (TIFFReadScanline(t, line.data(), y, 0) < 0) {
          return fail(Errc::corrupted_data, "{}: page {} row {} unreadable (truncated file?): {}", file.string(), page, y,
                      g_last_tiff_error);
        }
        std::byte* dst = out.data() + static_cast<std::size_t>(y) * info->width * bpp;
        if (info->samples_per_pixel == 3) {
          for (std::uint32_t x = 0; x < info->width; ++x) {
            const std::uint8_t* s = line.data() + 3 * x;
            dst[x] = static_cast<std::byte>(std::lround(0.299 * s[0] + 0.587 * s[1] + 0.114 * s[2]));
          }
        } else {
          std::memcpy(dst, line.data(), static_cast<std::size_t>(info->width) * bpp);
        }
      }
    }
    LITHOSCAN_TRY(on_slice(std::move(f)));
  }
  return {};
}

}  // namespace lithoscan::formats
