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

namespace {

// The display stretch of a frame: a table from each pixel value to 8 bits, linear between the 0.1 and
// 99.9 percentiles of its pixels on a grid of `step` (1: every pixel; the histogram's k-th smallest
// values, what sorting gives for 8- and 16-bit integers).
template <typename T>
std::vector<std::uint8_t> png_stretch_table(std::span<const T> px, std::uint32_t width, std::uint32_t height, std::uint32_t step) {
  const std::size_t levels = std::size_t{1} << (8 * sizeof(T));
  std::vector<std::uint32_t> histogram(levels, 0);
  std::size_t n = 0;
  for (std::uint32_t y = 0; y < height; y += step) {
    const T* row = px.data() + static_cast<std::size_t>(y) * width;
    for (std::uint32_t x = 0; x < width; x += step, ++n) ++histogram[row[x]];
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
  return table;
}

// Mean of each bin x bin block (the partial blocks at the right and bottom edges over the pixels they
// hold), through the stretch table (from one pixel of each block: the live view's reduced frames cost
// one pass over the pixels, not two).
template <typename T>
GreyImage png_binned_grey(std::span<const T> px, std::uint32_t width, std::uint32_t height, std::uint32_t bin) {
  const auto table = png_stretch_table(px, width, height, bin);
  GreyImage out;
  out.bin = bin;
  out.width = (width + bin - 1) / bin;
  out.height = (height + bin - 1) / bin;
  out.pixels.resize(static_cast<std::size_t>(out.width) * out.height);
  if (bin == 1) {
    for (std::size_t i = 0; i < px.size(); ++i) out.pixels[i] = static_cast<char>(table[px[i]]);
    return out;
  }
  std::vector<std::uint64_t> sums(out.width);
  for (std::uint32_t oy = 0; oy < out.height; ++oy) {
    std::fill(sums.begin(), sums.end(), 0);
    const std::uint32_t y0 = oy * bin, y1 = std::min(height, y0 + bin);
    for (std::uint32_t y = y0; y < y1; ++y) {
      const T* row = px.data() + static_cast<std::size_t>(y) * width;
      for (std::uint32_t ox = 0, x = 0; ox < out.width; ++ox) {
        std::uint64_t sum = 0;
        for (const std::uint32_t x1 = std::min(width, x + bin); x < x1; ++x) sum += row[x];
        sums[ox] += sum;
      }
    }
    for (std::uint32_t ox = 0; ox < out.width; ++ox) {
      const std::uint32_t x0 = ox * bin, x1 = std::min(width, x0 + bin);
      const std::uint64_t count = std::uint64_t{x1 - x0} * (y1 - y0);
      out.pixels[static_cast<std::size_t>(oy) * out.width + ox] = static_cast<char>(table[(sums[ox] + count / 2) / count]);
    }
  }
  return out;
}

}  // namespace

Result<GreyImage> frame_to_grey(const Frame& frame, std::uint32_t bin) {
  LITHOSCAN_TRY(frame.validate());
  bin = std::max<std::uint32_t>(1, bin);
  if (frame.pixel_type() == PixelType::u8) return png_binned_grey(frame.pixels8(), frame.width(), frame.height(), bin);
  return png_binned_grey(frame.pixels16(), frame.width(), frame.height(), bin);
}

Result<std::string> frame_to_png(const Frame& frame, int compression_level) {
  auto grey = frame_to_grey(frame, 1);
  if (!grey) return fail(grey.error());
  return encode_png(std::span(reinterpret_cast<const std::uint8_t*>(grey->pixels.data()), grey->pixels.size()), grey->width,
                    grey->height, 1, grey->width, compression_level);
}

}  // namespace lithoscan::formats
