// SPDX-License-Identifier: GPL-3.0-or-later
// Per-slice image preprocessing of paper 000 (section 3.2): colour to grey, histogram equalization as
// eq. (1), contrast-limited adaptive histogram equalization (CLAHE), mean filter. The confocal
// reconstructor (processing/confocal) calls preprocess() once per slice from its consume(); the
// functions are pure and reentrant (no shared state), so any thread may call them.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"

namespace lithoscan::processing::image {

// A single-channel float image, rows top to bottom. Values keep the unit of their source (DN) unless
// a function says otherwise.
struct FloatImage {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::vector<float> pixels;

  FloatImage() = default;
  FloatImage(std::uint32_t w, std::uint32_t h, float value = 0.0f) : width(w), height(h), pixels(std::size_t{w} * h, value) {}
  [[nodiscard]] float at(std::uint32_t x, std::uint32_t y) const noexcept { return pixels[std::size_t{y} * width + x]; }
  [[nodiscard]] float& at(std::uint32_t x, std::uint32_t y) noexcept { return pixels[std::size_t{y} * width + x]; }
  [[nodiscard]] std::size_t size() const noexcept { return pixels.size(); }
};

// Grey = 0.299 R + 0.587 G + 0.114 B (ITU-R BT.601 luma, the weights the TIFF reader uses as well),
// interleaved 8-bit RGB in, 8-bit grey out.
void rgb_to_grey(std::span<const std::uint8_t> rgb, std::span<std::uint8_t> grey);

// Histogram equalization exactly as paper 000 eq. (1): O(p) = (sum_{k=0..p} hist(k)) / (h w) * 256 - 1,
// rounded to the nearest integer and clamped to [0, 255] (the formula gives -1 + 256/(hw) for the
// darkest grey when it is rare). 16-bit frames use a 65536-bin histogram; the output is 8-bit either way.
Frame equalize_histogram(const Frame& in);

struct ClaheParams {
  double clip_limit = 2.0;  // OpenCV's clip limit (multiple of the uniform bin height)
  int tiles = 8;            // tiles per side
};
// CLAHE through OpenCV (cv::createCLAHE); the pixel type is kept.
Frame clahe(const Frame& in, const ClaheParams& params);

FloatImage to_float(const Frame& in);

// size x size box mean, borders replicated (cv::blur). size 1 copies.
FloatImage mean_filter(const FloatImage& in, int size);

// The standard deviation (px) of the Gaussian whose discrete kernel (OpenCV's, radius ceil(3 sigma))
// divides the standard deviation of white noise by `factor` (> 1; 0 otherwise): the sum of the 1D
// kernel's squared weights is 1 / factor, found by bisection.
double sigma_for_noise_reduction(double factor);
// In-plane Gaussian smoothing with that kernel, borders replicated; sigma <= 0 returns the input.
FloatImage gaussian_filter(const FloatImage& in, double sigma);

// A box mean across `size` consecutive slices (odd; 1 = off), centred, the first and last slice replicated
// beyond the stack. The axial PSF spans several z steps (FWHM 3.2 um at 20x / 0.5 and 488 nm, z step 1 um),
// so this lowers the noise while barely widening it, where an in-plane mean blurs the undersampled lateral
// detail. Streaming with a delay of size / 2 slices: push() returns the slices that are complete,
// flush_one() the rest, one at a time, once the last slice is in.
//
// The window can change from slice to slice between `size` and `max_size` (set_size()): the delay is then
// max_size / 2 slices, and with max_size == size the output is that of the fixed window.
class ZMean {
 public:
  explicit ZMean(int size, int max_size = 0)
      : r_(static_cast<std::size_t>(std::max(0, size / 2))), rmax_(std::max(r_, static_cast<std::size_t>(std::max(0, max_size / 2)))) {}
  std::vector<FloatImage> push(FloatImage slice);
  // The next slice after the last one is in (one at a time, so that set_size() between them applies);
  // false when none is left.
  bool flush_one(FloatImage& out);
  // The window of the slices emitted from now on (odd; clamped to [1, max_size]).
  void set_size(int size) { r_ = std::min(rmax_, static_cast<std::size_t>(std::max(0, size / 2))); }
  [[nodiscard]] int size() const noexcept { return static_cast<int>(2 * r_ + 1); }

 private:
  FloatImage average(std::size_t e, std::size_t known) const;
  std::size_t r_, rmax_;
  std::vector<FloatImage> window_;  // slices base_ .. base_ + window_.size() - 1
  std::size_t base_ = 0, pushed_ = 0, emitted_ = 0;
};

struct PreprocessParams {
  bool equalize = false;  // eq. (1); off by default: measured worse on the phantom (docs/processing-confocal.md)
  bool clahe = false;     // off by default for the same reason
  ClaheParams clahe_params{};
  int mean_size = 3;      // 3 x 3 mean filter (the paper's); 1 switches it off
};

// Wall time of each stage in seconds (accumulated over calls by the caller).
struct PreprocessTimes {
  double equalize_s = 0.0;
  double clahe_s = 0.0;
  double mean_s = 0.0;
};

// The chain in the paper's order: [equalize] -> [CLAHE] -> float -> [mean filter]. A frame that fails
// validate() (a truncated transfer) is refused.
Result<FloatImage> preprocess(const Frame& in, const PreprocessParams& params, PreprocessTimes* times = nullptr);

// Otsu's threshold of `values` on a `bins`-bin histogram over [lo, hi]; returns the threshold value.
double otsu_threshold(std::span<const float> values, float lo, float hi, int bins = 256);
// Otsu on a ready histogram (bin centres at lo + (i + 0.5) (hi - lo) / bins).
double otsu_threshold(std::span<const double> histogram, double lo, double hi);

}  // namespace lithoscan::processing::image
