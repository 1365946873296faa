// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/segment.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include <Eigen/Dense>

namespace lithoscan::image {
namespace {

constexpr int kHistBins = 4096;

using Coeffs = std::array<double, 6>;

// F(x, y) = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2 with u, v in [-1, 1] across the slice.
struct Quadratic {
  Coeffs c{};
  std::uint32_t width = 1, height = 1;
  [[nodiscard]] double u_of(double x) const { return (x + 0.5) / width * 2.0 - 1.0; }
  [[nodiscard]] double v_of(double y) const { return (y + 0.5) / height * 2.0 - 1.0; }
  [[nodiscard]] double at(double x, double y) const {
    const double u = u_of(x), v = v_of(y);
    return c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v;
  }
  [[nodiscard]] double mean() const {  // over the square [-1, 1]^2: E[u^2] = E[v^2] = 1/3
    return c[0] + (c[3] + c[5]) / 3.0;
  }
};

struct TileSample {
  double x, y, value, weight;
};

// Weighted least squares of a quadratic through tile medians; a constant when there are too few tiles.
Quadratic fit_quadratic(const std::vector<TileSample>& samples, std::uint32_t width, std::uint32_t height) {
  Quadratic q;
  q.width = width;
  q.height = height;
  double wsum = 0.0, vsum = 0.0;
  for (const auto& s : samples) {
    wsum += s.weight;
    vsum += s.weight * s.value;
  }
  q.c[0] = wsum > 0 ? vsum / wsum : 0.0;
  if (samples.size() < 10) return q;
  Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> b = Eigen::Matrix<double, 6, 1>::Zero();
  for (const auto& s : samples) {
    const double u = q.u_of(s.x), v = q.v_of(s.y);
    const Eigen::Matrix<double, 6, 1> phi{1.0, u, v, u * u, u * v, v * v};
    a += s.weight * phi * phi.transpose();
    b += s.weight * s.value * phi;
  }
  // A little ridge on the non-constant terms keeps the fit tame where tiles cover the field unevenly.
  for (int i = 1; i < 6; ++i) a(i, i) += 1e-3 * wsum;
  const Eigen::Matrix<double, 6, 1> x = a.ldlt().solve(b);
  if (!x.allFinite()) return q;
  for (int i = 0; i < 6; ++i) q.c[static_cast<std::size_t>(i)] = x[i];
  return q;
}

// Median of the masked values in each tile of a `tiles` x `tiles` grid, as fit samples.
std::vector<TileSample> tile_medians(const FloatImage& f, const std::vector<std::uint8_t>& mask, int tiles,
                                     std::size_t min_count) {
  const std::uint32_t tw = (f.width + static_cast<std::uint32_t>(tiles) - 1) / static_cast<std::uint32_t>(tiles);
  const std::uint32_t th = (f.height + static_cast<std::uint32_t>(tiles) - 1) / static_cast<std::uint32_t>(tiles);
  std::vector<std::vector<float>> buckets(static_cast<std::size_t>(tiles) * static_cast<std::size_t>(tiles));
  for (std::uint32_t y = 0; y < f.height; ++y) {
    const std::size_t ty = y / th;
    for (std::uint32_t x = 0; x < f.width; ++x) {
      const std::size_t i = std::size_t{y} * f.width + x;
      if (mask[i]) buckets[ty * static_cast<std::size_t>(tiles) + x / tw].push_back(f.pixels[i]);
    }
  }
  std::vector<TileSample> out;
  const double cap = 0.25 * tw * th;  // a tile full of pore counts as much as one a quarter full
  for (std::size_t k = 0; k < buckets.size(); ++k) {
    auto& b = buckets[k];
    if (b.size() < min_count) continue;
    auto mid = b.begin() + static_cast<std::ptrdiff_t>(b.size() / 2);
    std::nth_element(b.begin(), mid, b.end());
    const double cx = (static_cast<double>(k % static_cast<std::size_t>(tiles)) + 0.5) * tw - 0.5;
    const double cy = (static_cast<double>(k / static_cast<std::size_t>(tiles)) + 0.5) * th - 0.5;
    out.push_back({std::min(cx, f.width - 1.0), std::min(cy, f.height - 1.0), static_cast<double>(*mid),
                   std::min(cap, static_cast<double>(b.size()))});
  }
  return out;
}

// Erodes a mask by its 4-neighbourhood (pixels at the slice border keep their own value).
std::vector<std::uint8_t> erode4(const std::vector<std::uint8_t>& m, std::uint32_t w, std::uint32_t h) {
  std::vector<std::uint8_t> out(m.size(), 0);
  for (std::uint32_t y = 0; y < h; ++y) {
    for (std::uint32_t x = 0; x < w; ++x) {
      const std::size_t i = std::size_t{y} * w + x;
      if (!m[i]) continue;
      const bool l = x == 0 || m[i - 1], r = x + 1 == w || m[i + 1];
      const bool u = y == 0 || m[i - w], d = y + 1 == h || m[i + w];
      out[i] = static_cast<std::uint8_t>(l && r && u && d);
    }
  }
  return out;
}

// Sum of `values * mask` and of `mask` over a (2r+1)^2 window clipped to the image, for every pixel.
void masked_box_sums(const FloatImage& f, const std::vector<std::uint8_t>& mask, int r, std::vector<double>& sum,
                     std::vector<double>& count) {
  const std::size_t w = f.width, h = f.height;
  std::vector<double> row_sum(w * h), row_cnt(w * h);
  for (std::size_t y = 0; y < h; ++y) {
    double s = 0.0, c = 0.0;
    const std::size_t base = y * w;
    // Prefix over the row, then window differences.
    std::vector<double> ps(w + 1, 0.0), pc(w + 1, 0.0);
    for (std::size_t x = 0; x < w; ++x) {
      const bool in = mask[base + x] != 0;
      s += in ? static_cast<double>(f.pixels[base + x]) : 0.0;
      c += in ? 1.0 : 0.0;
      ps[x + 1] = s;
      pc[x + 1] = c;
    }
    for (std::size_t x = 0; x < w; ++x) {
      const std::size_t lo = x >= static_cast<std::size_t>(r) ? x - static_cast<std::size_t>(r) : 0;
      const std::size_t hi = std::min(w, x + static_cast<std::size_t>(r) + 1);
      row_sum[base + x] = ps[hi] - ps[lo];
      row_cnt[base + x] = pc[hi] - pc[lo];
    }
  }
  sum.assign(w * h, 0.0);
  count.assign(w * h, 0.0);
  std::vector<double> ps(h + 1), pc(h + 1);
  for (std::size_t x = 0; x < w; ++x) {
    ps[0] = pc[0] = 0.0;
    for (std::size_t y = 0; y < h; ++y) {
      ps[y + 1] = ps[y] + row_sum[y * w + x];
      pc[y + 1] = pc[y] + row_cnt[y * w + x];
    }
    for (std::size_t y = 0; y < h; ++y) {
      const std::size_t lo = y >= static_cast<std::size_t>(r) ? y - static_cast<std::size_t>(r) : 0;
      const std::size_t hi = std::min(h, y + static_cast<std::size_t>(r) + 1);
      sum[y * w + x] = ps[hi] - ps[lo];
      count[y * w + x] = pc[hi] - pc[lo];
    }
  }
}

// Robust spread (1.4826 x median absolute deviation) of the masked residuals f - model.
double robust_sigma(const FloatImage& f, const std::vector<std::uint8_t>& mask, const Quadratic& model) {
  std::vector<float> r;
  r.reserve(f.size() / 4);
  // Every 3rd pixel is plenty for a spread.
  for (std::uint32_t y = 0; y < f.height; y += 3) {
    for (std::uint32_t x = 0; x < f.width; x += 3) {
      const std::size_t i = std::size_t{y} * f.width + x;
      if (mask[i]) r.push_back(static_cast<float>(std::fabs(static_cast<double>(f.pixels[i]) - model.at(x, y))));
    }
  }
  if (r.empty()) return 0.0;
  auto mid = r.begin() + static_cast<std::ptrdiff_t>(r.size() / 2);
  std::nth_element(r.begin(), mid, r.end());
  return 1.4826 * static_cast<double>(*mid);
}

}  // namespace

std::string_view segment_method_name(SegmentMethod m) noexcept {
  switch (m) {
    case SegmentMethod::adaptive: return "adaptive";
    case SegmentMethod::threshold: return "threshold";
    case SegmentMethod::global_otsu: return "global-otsu";
  }
  return "adaptive";
}

Result<SegmentMethod> parse_segment_method(std::string_view name) {
  if (name == "adaptive") return SegmentMethod::adaptive;
  if (name == "threshold") return SegmentMethod::threshold;
  if (name == "global-otsu" || name == "otsu") return SegmentMethod::global_otsu;
  return fail(Errc::invalid_argument, "segmentation method '{}' is unknown (allowed: adaptive, threshold, global-otsu)", name);
}

SegmentedSlice Segmenter::next(const FloatImage& in) {
  ++slices_;
  FloatImage f = in;
  const auto fs = static_cast<float>(params_.full_scale);
  if (!params_.pores_bright) {
    for (auto& v : f.pixels) v = fs - v;
  }
  switch (params_.method) {
    case SegmentMethod::threshold: {
      SegmentedSlice s;
      s.iso = static_cast<float>(params_.pores_bright ? params_.threshold : params_.full_scale - params_.threshold);
      s.field = std::move(f);
      return s;
    }
    case SegmentMethod::global_otsu: {
      if (hist_.empty()) hist_.assign(kHistBins, 0.0);
      const double scale = kHistBins / std::max(1e-9, params_.full_scale);
      for (float v : f.pixels) {
        const auto i = static_cast<long>(static_cast<double>(v) * scale);
        hist_[static_cast<std::size_t>(std::clamp(i, 0L, static_cast<long>(kHistBins - 1)))] += 1.0;
      }
      SegmentedSlice s;
      s.iso = std::numeric_limits<float>::quiet_NaN();
      s.field = std::move(f);
      return s;
    }
    case SegmentMethod::adaptive: break;
  }
  return adaptive(f);
}

double Segmenter::global_threshold() const {
  if (hist_.empty()) return 0.0;
  return otsu_threshold(hist_, 0.0, params_.full_scale);
}

SegmentedSlice Segmenter::adaptive(const FloatImage& f) {
  const std::uint32_t w = f.width, h = f.height;
  const std::size_t n = f.size();
  SegmentedSlice out;
  out.iso = static_cast<float>(params_.level);
  const int tiles = std::clamp(params_.tiles, 1, static_cast<int>(std::min(w, h)));
  const int window = params_.matrix_window > 0 ? params_.matrix_window : 2 * static_cast<int>(std::max(1u, w / 32)) + 1;
  const int radius = std::max(1, window / 2);
  const std::size_t min_tile = std::max<std::size_t>(8, (std::size_t{w} / static_cast<std::size_t>(tiles)) *
                                                            (std::size_t{h} / static_cast<std::size_t>(tiles)) / 200);

  // Pass 0: the slice's Otsu threshold splits pores from matrix well enough to find their interiors.
  const auto [mn, mx] = std::minmax_element(f.pixels.begin(), f.pixels.end());
  if (!(*mx > *mn)) {  // a flat slice: nothing to see
    out.field = FloatImage(w, h, 0.0f);
    out.pores_found = false;
    ++no_pore_slices_;
    pore_levels_.push_back(0.0);
    matrix_levels_.push_back(*mn);
    return out;
  }
  const auto t0 = static_cast<float>(otsu_threshold(f.pixels, *mn, *mx, 512));
  std::vector<std::uint8_t> pore(n), matrix(n);
  for (std::size_t i = 0; i < n; ++i) {
    pore[i] = f.pixels[i] > t0;
    matrix[i] = !pore[i];
  }

  FloatImage g(w, h);
  std::vector<double> bsum, bcnt;
  Quadratic pore_q, matrix_q;
  bool valid = false;
  for (int pass = 0; pass < 2; ++pass) {
    const auto interior = erode4(pore, w, h);
    const auto clear = erode4(matrix, w, h);
    pore_q = fit_quadratic(tile_medians(f, interior, tiles, min_tile), w, h);
    matrix_q = fit_quadratic(tile_medians(f, clear, tiles, min_tile), w, h);
    const double sigma = std::max(robust_sigma(f, clear, matrix_q), 1e-6);
    const double separation = pore_q.mean() - matrix_q.mean();
    const bool has_interior = std::any_of(interior.begin(), interior.end(), [](std::uint8_t v) { return v != 0; });
    valid = has_interior && separation >= params_.min_separation * sigma;
    if (!valid && pass == 0) {
      if (!pore_fit_) break;  // nothing seen yet: the slice is all matrix
      pore_q.c = *pore_fit_;  // carry the previous slice's pore level
    } else if (valid && pore_fit_ && params_.carry > 0.0) {
      for (std::size_t k = 0; k < 6; ++k) pore_q.c[k] = (1.0 - params_.carry) * pore_q.c[k] + params_.carry * (*pore_fit_)[k];
    }
    // The matrix level near each pixel, shrunk toward the slice-wide fit where few matrix pixels are near.
    masked_box_sums(f, clear, radius, bsum, bcnt);
    const double prior = 0.05 * window * window;
    for (std::uint32_t y = 0; y < h; ++y) {
      for (std::uint32_t x = 0; x < w; ++x) {
        const std::size_t i = std::size_t{y} * w + x;
        const double bf = matrix_q.at(x, y);
        const double b = (bsum[i] + prior * bf) / (bcnt[i] + prior);
        const double fl = pore_q.at(x, y);
        const double span = std::max(fl - b, 2.0 * sigma);
        g.pixels[i] = static_cast<float>((static_cast<double>(f.pixels[i]) - b) / span);
      }
    }
    if (!valid) break;
    // Pass 1 refines the masks with the occupancy: rims (partial occupancy) are neither pore nor matrix.
    for (std::size_t i = 0; i < n; ++i) {
      pore[i] = g.pixels[i] > 0.75f;
      matrix[i] = g.pixels[i] < 0.25f;
    }
  }
  if (!valid && !pore_fit_) {
    out.field = FloatImage(w, h, 0.0f);
    out.pores_found = false;
  } else {
    out.field = std::move(g);
    out.pores_found = valid;
  }
  if (valid) pore_fit_ = pore_q.c;
  if (!out.pores_found) ++no_pore_slices_;
  out.pore_level = pore_q.mean();
  out.matrix_level = matrix_q.mean();
  pore_levels_.push_back(out.pore_level);
  matrix_levels_.push_back(out.matrix_level);
  return out;
}

nlohmann::json Segmenter::summary() const {
  nlohmann::json j;
  j["method"] = segment_method_name(params_.method);
  j["pores_bright"] = params_.pores_bright;
  j["slices"] = slices_;
  if (params_.method == SegmentMethod::adaptive) {
    j["level"] = params_.level;
    j["tiles"] = params_.tiles;
    j["matrix_window_px"] = params_.matrix_window;
    j["min_separation"] = params_.min_separation;
    j["carry"] = params_.carry;
    j["slices_without_pores"] = no_pore_slices_;
    auto rounded = [](const std::vector<double>& v) {
      std::vector<double> o;
      o.reserve(v.size());
      for (double x : v) o.push_back(std::round(x * 100.0) / 100.0);
      return o;
    };
    j["pore_level_per_slice"] = rounded(pore_levels_);
    j["matrix_level_per_slice"] = rounded(matrix_levels_);
  } else if (params_.method == SegmentMethod::threshold) {
    j["threshold"] = params_.threshold;
  } else {
    j["threshold"] = params_.pores_bright ? global_threshold() : params_.full_scale - global_threshold();
  }
  return j;
}

}  // namespace lithoscan::image
