// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/image.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace lithoscan::processing::image {
namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

cv::Mat view_of(const Frame& f) {
  const int type = f.pixel_type() == PixelType::u8 ? CV_8UC1 : CV_16UC1;
  // OpenCV wants a non-const pointer; the matrix is only read.
  return cv::Mat(static_cast<int>(f.height()), static_cast<int>(f.width()), type,
                 const_cast<std::byte*>(f.data().data()));
}

}  // namespace

void rgb_to_grey(std::span<const std::uint8_t> rgb, std::span<std::uint8_t> grey) {
  const std::size_t n = std::min(rgb.size() / 3, grey.size());
  for (std::size_t i = 0; i < n; ++i) {
    const double v = 0.299 * rgb[3 * i] + 0.587 * rgb[3 * i + 1] + 0.114 * rgb[3 * i + 2];
    grey[i] = static_cast<std::uint8_t>(std::clamp(std::lround(v), 0L, 255L));
  }
}

Frame equalize_histogram(const Frame& in) {
  Frame out = Frame::allocate(in.width(), in.height(), PixelType::u8);
  out.copy_placement_from(in);
  const double hw = static_cast<double>(in.pixel_count());
  auto dst = out.mutable_pixels8();
  auto apply = [&](auto src, std::size_t levels) {
    std::vector<std::uint64_t> hist(levels, 0);
    for (auto v : src) ++hist[v];
    // Eq. (1): the cumulative histogram up to and including p, over h * w, times 256, minus 1.
    std::vector<std::uint8_t> map(levels, 0);
    std::uint64_t cumulative = 0;
    for (std::size_t p = 0; p < levels; ++p) {
      cumulative += hist[p];
      const double o = static_cast<double>(cumulative) / hw * 256.0 - 1.0;
      map[p] = static_cast<std::uint8_t>(std::clamp(std::lround(o), 0L, 255L));
    }
    for (std::size_t i = 0; i < src.size(); ++i) dst[i] = map[src[i]];
  };
  if (in.pixel_type() == PixelType::u8) {
    apply(in.pixels8(), 256);
  } else {
    apply(in.pixels16(), 65536);
  }
  return out;
}

Frame clahe(const Frame& in, const ClaheParams& params) {
  Frame out = Frame::allocate(in.width(), in.height(), in.pixel_type());
  out.copy_placement_from(in);
  out.significant_bits = in.significant_bits;
  const int tiles = std::max(1, params.tiles);
  auto op = cv::createCLAHE(std::max(0.0, params.clip_limit), cv::Size(tiles, tiles));
  cv::Mat result;
  op->apply(view_of(in), result);
  std::memcpy(out.mutable_data().data(), result.data, out.bytes());
  return out;
}

FloatImage to_float(const Frame& in) {
  FloatImage out(in.width(), in.height());
  if (in.pixel_type() == PixelType::u8) {
    auto src = in.pixels8();
    std::transform(src.begin(), src.end(), out.pixels.begin(), [](std::uint8_t v) { return static_cast<float>(v); });
  } else {
    auto src = in.pixels16();
    std::transform(src.begin(), src.end(), out.pixels.begin(), [](std::uint16_t v) { return static_cast<float>(v); });
  }
  return out;
}

FloatImage mean_filter(const FloatImage& in, int size) {
  if (size <= 1 || in.size() == 0) return in;
  FloatImage out(in.width, in.height);
  const cv::Mat src(static_cast<int>(in.height), static_cast<int>(in.width), CV_32FC1, const_cast<float*>(in.pixels.data()));
  cv::Mat dst(static_cast<int>(in.height), static_cast<int>(in.width), CV_32FC1, out.pixels.data());
  cv::blur(src, dst, cv::Size(size, size), cv::Point(-1, -1), cv::BORDER_REPLICATE);
  return out;
}

namespace {
int gaussian_size(double sigma) { return 2 * static_cast<int>(std::ceil(3.0 * sigma)) + 1; }
// Sum of the squared weights of the 1D kernel: what it multiplies white noise's variance by along one axis.
double squared_weights(double sigma) {
  const cv::Mat k = cv::getGaussianKernel(gaussian_size(sigma), sigma, CV_64F);
  return k.dot(k);
}
}  // namespace

double sigma_for_noise_reduction(double factor) {
  if (!(factor > 1.0)) return 0.0;
  // The separable kernel's weights are g_i g_j, so white noise's deviation is multiplied by
  // sqrt(sum (g_i g_j)^2) = sum g_i^2.
  const double target = 1.0 / factor;
  double lo = 0.05, hi = 0.5 * factor + 1.0;        // sum of squares falls from about 1 to below target
  for (int i = 0; i < 50; ++i) {
    const double mid = 0.5 * (lo + hi);
    (squared_weights(mid) > target ? lo : hi) = mid;
  }
  return hi;
}

FloatImage gaussian_filter(const FloatImage& in, double sigma) {
  if (!(sigma > 0) || in.size() == 0) return in;
  FloatImage out(in.width, in.height);
  const cv::Mat src(static_cast<int>(in.height), static_cast<int>(in.width), CV_32FC1, const_cast<float*>(in.pixels.data()));
  cv::Mat dst(static_cast<int>(in.height), static_cast<int>(in.width), CV_32FC1, out.pixels.data());
  const int size = gaussian_size(sigma);
  cv::GaussianBlur(src, dst, cv::Size(size, size), sigma, sigma, cv::BORDER_REPLICATE);
  return out;
}

FloatImage ZMean::average(std::size_t e, std::size_t known) const {
  FloatImage out(window_.front().width, window_.front().height, 0.0f);
  const auto n = static_cast<std::ptrdiff_t>(known);
  const float w = 1.0f / static_cast<float>(2 * r_ + 1);
  for (std::ptrdiff_t k = -static_cast<std::ptrdiff_t>(r_); k <= static_cast<std::ptrdiff_t>(r_); ++k) {
    const auto z = std::clamp<std::ptrdiff_t>(static_cast<std::ptrdiff_t>(e) + k, 0, n - 1);
    const auto& src = window_[static_cast<std::size_t>(z) - base_].pixels;
    for (std::size_t i = 0; i < out.size(); ++i) out.pixels[i] += w * src[i];
  }
  return out;
}

std::vector<FloatImage> ZMean::push(FloatImage slice) {
  std::vector<FloatImage> out;
  if (rmax_ == 0) {
    out.push_back(std::move(slice));
    return out;
  }
  window_.push_back(std::move(slice));
  ++pushed_;
  while (pushed_ >= emitted_ + rmax_ + 1) {
    out.push_back(average(emitted_, pushed_));
    ++emitted_;
    // Keep slices from emitted_ - rmax_ on (and slice 0 while the start is replicated).
    while (emitted_ > rmax_ && base_ < emitted_ - rmax_) {
      window_.erase(window_.begin());
      ++base_;
    }
  }
  return out;
}

bool ZMean::flush_one(FloatImage& out) {
  if (rmax_ == 0 || emitted_ >= pushed_) return false;
  out = average(emitted_++, pushed_);
  return true;
}

Result<FloatImage> preprocess(const Frame& in, const PreprocessParams& params, PreprocessTimes* times) {
  LITHOSCAN_TRY(in.validate());
  Frame current = in;
  auto t0 = Clock::now();
  if (params.equalize) {
    current = equalize_histogram(current);
    if (times) times->equalize_s += seconds_since(t0);
  }
  if (params.clahe) {
    t0 = Clock::now();
    current = clahe(current, params.clahe_params);
    if (times) times->clahe_s += seconds_since(t0);
  }
  t0 = Clock::now();
  FloatImage f = mean_filter(to_float(current), params.mean_size);
  if (times) times->mean_s += seconds_since(t0);
  return f;
}

double otsu_threshold(std::span<const double> histogram, double lo, double hi) {
  const std::size_t bins = histogram.size();
  if (bins == 0) return lo;
  const double width = (hi - lo) / static_cast<double>(bins);
  double total = 0.0, sum = 0.0;
  for (std::size_t i = 0; i < bins; ++i) {
    total += histogram[i];
    sum += histogram[i] * static_cast<double>(i);
  }
  if (total <= 0.0) return lo;
  // Between-class variance for every split; with well separated modes it is flat across the gap, so take
  // the middle of the splits that reach the maximum (to within a relative 1e-9).
  std::vector<double> between(bins, -1.0);
  double w0 = 0.0, sum0 = 0.0, best = -1.0;
  for (std::size_t i = 0; i + 1 < bins; ++i) {
    w0 += histogram[i];
    sum0 += histogram[i] * static_cast<double>(i);
    const double w1 = total - w0;
    if (w0 <= 0.0 || w1 <= 0.0) continue;
    const double m0 = sum0 / w0, m1 = (sum - sum0) / w1;
    between[i] = w0 * w1 * (m0 - m1) * (m0 - m1);
    best = std::max(best, between[i]);
  }
  if (best < 0.0) return lo;
  std::size_t first = bins, last = 0;
  for (std::size_t i = 0; i + 1 < bins; ++i) {
    if (between[i] >= best * (1.0 - 1e-9)) {
      first = std::min(first, i);
      last = std::max(last, i);
    }
  }
  // The threshold is the upper edge of the last bin of the lower class.
  return lo + (0.5 * static_cast<double>(first + last) + 1.0) * width;
}

double otsu_threshold(std::span<const float> values, float lo, float hi, int bins) {
  if (values.empty() || !(hi > lo)) return static_cast<double>(lo);
  std::vector<double> hist(static_cast<std::size_t>(std::max(bins, 2)), 0.0);
  const double lo_d = static_cast<double>(lo);
  const double scale = static_cast<double>(hist.size()) / (static_cast<double>(hi) - lo_d);
  for (float v : values) {
    const auto i = static_cast<std::ptrdiff_t>((static_cast<double>(v) - lo_d) * scale);
    ++hist[static_cast<std::size_t>(std::clamp<std::ptrdiff_t>(i, 0, static_cast<std::ptrdiff_t>(hist.size()) - 1))];
  }
  return otsu_threshold(hist, lo_d, static_cast<double>(hi));
}

}  // namespace lithoscan::processing::image
