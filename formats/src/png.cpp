// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/png.hpp"

#include <png.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "lithoscan/core/files.hpp"

namespace lithoscan::formats {
namespace {

void append_data(png_structp png, png_bytep data, png_size_t length) {
  auto* out = static_cast<std::string*>(png_get_io_ptr(png));
  out->append(reinterpret_cast<const char*>(data), length);
}
void flush_nothing(png_structp) {}

}  // namespace

Result<std::string> encode_png(std::span<const std::uint8_t> pixels, std::uint32_t width, std::uint32_t height,
                               int channels, std::size_t stride, int compression_level) {
  if (channels != 1 && channels != 3) return fail(Errc::invalid_argument, "PNG: {} channels (1 or 3 are supported)", channels);
  if (width == 0 || height == 0) return fail(Errc::invalid_argument, "PNG: empty image");
  if (pixels.size() < stride * (height - 1) + static_cast<std::size_t>(width) * channels) {
    return fail(Errc::invalid_argument, "PNG: pixel buffer too small");
  }
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  if (png == nullptr) return fail(Errc::resource_exhausted, "PNG: cannot create the encoder");
  png_infop info = png_create_info_struct(png);
  std::string out;
  if (info == nullptr || setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, info ? &info : nullptr);
    return fail(Errc::internal, "PNG: encoding failed");
  }
  png_set_write_fn(png, &out, append_data, flush_nothing);
  png_set_IHDR(png, info, width, height, 8, channels == 1 ? PNG_COLOR_TYPE_GRAY : PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level(png, compression_level);
  if (compression_level <= 1) png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_NONE);  // speed over size
  png_write_info(png, info);
  for (std::uint32_t y = 0; y < height; ++y) {
    png_write_row(png, const_cast<png_bytep>(pixels.data() + stride * y));
  }
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return out;
}

Result<void> write_png(const std::filesystem::path& file, std::span<const std::uint8_t> pixels, std::uint32_t width,
                       std::uint32_t height, int channels) {
  auto data = encode_png(pixels, width, height, channels, static_cast<std::size_t>(width) * channels);
  if (!data) return fail(data.error());
  return write_file_atomic(file, *data);
}

Result<std::string> frame_to_png(const Frame& frame, int compression_level) {
  LITHOSCAN_TRY(frame.validate());
  const std::size_t n = frame.pixel_count();
  // Pixels are 8- or 16-bit integers: the percentiles from a histogram are the k-th smallest values
  // (what sorting gives), and the stretch is a table over the values.
  const std::size_t levels = frame.pixel_type() == PixelType::u8 ? 256 : 65536;
  std::vector<std::uint64_t> histogram(levels, 0);
  for (std::uint32_t y = 0; y < frame.height(); ++y) {
    for (std::uint32_t x = 0; x < frame.width(); ++x) ++histogram[static_cast<std::size_t>(frame.at(x, y))];
  }
  auto kth = [&](std::size_t k) {  // the k-th smallest value, from 0
    std::uint64_t seen = 0;
    for (std::size_t v = 0; v < levels; ++v) {
      seen += histogram[v];
      if (seen > k) return static_cast<double>(v);
    }
    return static_cast<double>(levels - 1);
  };
  const double lo = kth(static_cast<std::size_t>(0.001 * static_cast<double>(n - 1)));
  const double hi = std::max(kth(static_cast<std::size_t>(0.999 * static_cast<double>(n - 1))), lo + 1.0);
  std::vector<std::uint8_t> table(levels);
  for (std::size_t v = 0; v < levels; ++v) {
    table[v] = static_cast<std::uint8_t>(std::clamp(std::lround(255.0 * (static_cast<double>(v) - lo) / (hi - lo)), 0L, 255L));
  }
  std::vector<std::uint8_t> grey(n);
  for (std::uint32_t y = 0; y < frame.height(); ++y) {
    for (std::uint32_t x = 0; x < frame.width(); ++x) {
      grey[static_cast<std::size_t>(y) * frame.width() + x] = table[static_cast<std::size_t>(frame.at(x, y))];
    }
  }
  return encode_png(grey, frame.width(), frame.height(), 1, frame.width(), compression_level);
}

}  // namespace lithoscan::formats
