// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/segment.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include <Eigen/Dense>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::image {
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

SegmentedSlice Segmenter::next(FloatImage f) {
  ++slices_;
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

namespace {

// Per block of b x b pixels: sums and counts of the pixels taken as pore interior and as clear matrix.
struct BlockSums {
  std::uint32_t bw = 0, bh = 0, b = 1;
  std::vector<double> pore_sum, matrix_sum;
  std::vector<std::uint32_t> pore_n, matrix_n;
  void reset(std::uint32_t w, std::uint32_t h, std::uint32_t block) {
    b = block;
    bw = (w + b - 1) / b;
    bh = (h + b - 1) / b;
    pore_sum.assign(std::size_t{bw} * bh, 0.0);
    matrix_sum.assign(std::size_t{bw} * bh, 0.0);
    pore_n.assign(std::size_t{bw} * bh, 0);
    matrix_n.assign(std::size_t{bw} * bh, 0);
  }
  // Adds row `row` (of block row by) to the sums: `classify(x, value)` is +1 pore, -1 matrix, 0 neither.
  // Block by block, each block's sums in registers; the additions are in the same order as pixel by pixel
  // into the arrays, so the sums are the same to the bit.
  template <class Classify>
  void add_row(std::size_t by, const float* row, std::uint32_t w, const Classify& classify) {
    for (std::uint32_t x0 = 0, bx = 0; x0 < w; x0 += b, ++bx) {
      const std::size_t k = by * bw + bx;
      double ps = pore_sum[k], ms = matrix_sum[k];
      std::uint32_t pn = pore_n[k], mn = matrix_n[k];
      for (std::uint32_t x = x0, x1 = std::min(w, x0 + b); x < x1; ++x) {
        const int c = classify(x, row[x]);
        if (c > 0) {
          ps += static_cast<double>(row[x]);
          ++pn;
        } else if (c < 0) {
          ms += static_cast<double>(row[x]);
          ++mn;
        }
      }
      pore_sum[k] = ps;
      matrix_sum[k] = ms;
      pore_n[k] = pn;
      matrix_n[k] = mn;
    }
  }
};

// Bilinear interpolation of a block-centre grid to pixels, row by row.
struct BlockInterp {
  std::vector<std::uint32_t> x0, x1;
  std::vector<float> fx;
  std::uint32_t b = 1, bw = 1, bh = 1;
  void setup(std::uint32_t w, std::uint32_t block, std::uint32_t blocks_w, std::uint32_t blocks_h) {
    b = block;
    bw = blocks_w;
    bh = blocks_h;
    x0.resize(w);
    x1.resize(w);
    fx.resize(w);
    for (std::uint32_t x = 0; x < w; ++x) {
      const double u = (x + 0.5) / b - 0.5;
      const auto i0 = static_cast<std::uint32_t>(std::clamp(std::floor(u), 0.0, static_cast<double>(bw - 1)));
      x0[x] = i0;
      x1[x] = std::min(i0 + 1, bw - 1);
      fx[x] = static_cast<float>(std::clamp(u - i0, 0.0, 1.0));
    }
  }
  // Values of `grid` (bw x bh) along row y into `out` (width entries): linear between block centres,
  // constant beyond the first and last, filled run by run.
  void row(const std::vector<float>& grid, std::uint32_t y, std::vector<float>& tmp, float* out, std::uint32_t w) const {
    const double v = (y + 0.5) / b - 0.5;
    const auto j0 = static_cast<std::uint32_t>(std::clamp(std::floor(v), 0.0, static_cast<double>(bh - 1)));
    const std::uint32_t j1 = std::min(j0 + 1, bh - 1);
    const auto fy = static_cast<float>(std::clamp(v - j0, 0.0, 1.0));
    tmp.resize(bw);
    const float* r0 = grid.data() + std::size_t{j0} * bw;
    const float* r1 = grid.data() + std::size_t{j1} * bw;
    for (std::uint32_t i = 0; i < bw; ++i) tmp[i] = r0[i] + fy * (r1[i] - r0[i]);
    // Block centre i sits at pixel (i + 0.5) b - 0.5.
    const double half = 0.5 * b - 0.5;
    std::uint32_t x = 0;
    const auto first = static_cast<std::uint32_t>(std::min<double>(w, std::ceil(half)));
    for (; x < first; ++x) out[x] = tmp[0];
    for (std::uint32_t i = 0; i + 1 < bw && x < w; ++i) {
      const double c1 = (i + 1.5) * b - 0.5;
      const auto end = static_cast<std::uint32_t>(std::min<double>(w, std::ceil(c1)));
      const float step = (tmp[i + 1] - tmp[i]) / static_cast<float>(b);
      float val = tmp[i] + step * static_cast<float>(static_cast<double>(x) - ((i + 0.5) * b - 0.5));
      for (; x < end; ++x, val += step) out[x] = val;
    }
    for (; x < w; ++x) out[x] = tmp[bw - 1];
  }
};

}  // namespace

SegmentedSlice Segmenter::adaptive(const FloatImage& f) {
  const std::uint32_t w = f.width, h = f.height;
  SegmentedSlice out;
  out.iso = static_cast<float>(params_.level);
  auto record = [&](double pore, double matrix, bool found) {
    out.pores_found = found;
    out.pore_level = pore;
    out.matrix_level = matrix;
    if (!found) ++no_pore_slices_;
    pore_levels_.push_back(pore);
    matrix_levels_.push_back(matrix);
  };

  // The slice's histogram (every other pixel of every other row is plenty): Otsu's threshold, the
  // medians of both classes and the spread of the lower one.
  float mn = std::numeric_limits<float>::infinity(), mx = -mn;
  for (std::uint32_t y = 0; y < h; y += 2) {
    const float* row = f.pixels.data() + std::size_t{y} * w;
    for (std::uint32_t x = 0; x < w; x += 2) {
      mn = std::min(mn, row[x]);
      mx = std::max(mx, row[x]);
    }
  }
  if (!(mx > mn)) {
    out.field = FloatImage(w, h, 0.0f);
    record(0.0, static_cast<double>(mn), false);
    return out;
  }
  constexpr int kBins = 1024;
  std::vector<double> hist(kBins, 0.0);
  const double lo = mn, width = (static_cast<double>(mx) - lo) / kBins;
  for (std::uint32_t y = 0; y < h; y += 2) {
    const float* row = f.pixels.data() + std::size_t{y} * w;
    for (std::uint32_t x = 0; x < w; x += 2) {
      hist[static_cast<std::size_t>(std::min(kBins - 1, static_cast<int>((static_cast<double>(row[x]) - lo) / width)))] += 1.0;
    }
  }
  const double t0 = otsu_threshold(hist, lo, static_cast<double>(mx));
  const auto split = static_cast<std::size_t>(std::clamp((t0 - lo) / width, 0.0, static_cast<double>(kBins)));
  auto median_of = [&](std::size_t b0, std::size_t b1) {
    double total = 0;
    for (std::size_t i = b0; i < b1; ++i) total += hist[i];
    double acc = 0;
    for (std::size_t i = b0; i < b1; ++i) {
      acc += hist[i];
      if (acc >= 0.5 * total) return lo + (static_cast<double>(i) + 0.5) * width;
    }
    return lo + (static_cast<double>(b1) - 0.5) * width;
  };
  const double b0 = median_of(0, split), f0 = median_of(split, kBins);
  double sigma = 0.0;
  {
    std::vector<double> dev(kBins, 0.0);
    double total = 0;
    for (std::size_t i = 0; i < split; ++i) {
      const double d = std::fabs(lo + (static_cast<double>(i) + 0.5) * width - b0);
      dev[std::min<std::size_t>(kBins - 1, static_cast<std::size_t>(d / width))] += hist[i];
      total += hist[i];
    }
    double acc = 0;
    for (std::size_t i = 0; i < static_cast<std::size_t>(kBins); ++i) {
      acc += dev[i];
      if (acc >= 0.5 * total) {
        sigma = 1.4826 * (static_cast<double>(i) + 0.5) * width;
        break;
      }
    }
    sigma = std::max(sigma, width);
  }

  const std::uint32_t block = std::max<std::uint32_t>(4, w / 64);
  BlockSums sums;
  BlockInterp interp;
  sums.reset(w, h, block);
  interp.setup(w, block, sums.bw, sums.bh);
  const std::uint32_t bw = sums.bw, bh = sums.bh;
  const int window = params_.matrix_window > 0 ? params_.matrix_window : 2 * static_cast<int>(std::max(1u, w / 32)) + 1;
  const int rb = std::max(1, static_cast<int>(std::lround(0.5 * window / block)));  // window radius in blocks
  const double prior = 0.05 * window * window;
  std::vector<float> pore_grid(std::size_t{bw} * bh), matrix_grid(std::size_t{bw} * bh);

  // Accumulates the block sums. `make_classifier()` gives each block row its own classifier (they keep
  // per-row state): begin_row(y, row, scratch), then classify(x, value) = +1 pore interior, -1 clear
  // matrix, 0 neither.
  auto accumulate = [&](auto&& make_classifier) {
    std::fill(sums.pore_sum.begin(), sums.pore_sum.end(), 0.0);
    std::fill(sums.matrix_sum.begin(), sums.matrix_sum.end(), 0.0);
    std::fill(sums.pore_n.begin(), sums.pore_n.end(), 0u);
    std::fill(sums.matrix_n.begin(), sums.matrix_n.end(), 0u);
    parallel_for(0, bh, [&](std::size_t by) {
      auto classify = make_classifier();
      std::vector<float> scratch;
      for (std::uint32_t y = static_cast<std::uint32_t>(by) * block; y < std::min(h, static_cast<std::uint32_t>(by + 1) * block); ++y) {
        const float* row = f.pixels.data() + std::size_t{y} * w;
        classify.begin_row(y, row, scratch);
        sums.add_row(by, row, w, classify);
      }
    });
  };
  // Fits the pore level (quadratic over the blocks' pore means) and the matrix level (local masked mean over
  // the window of blocks, shrunk toward its own quadratic fit where few matrix pixels are near).
  Quadratic pore_q, matrix_q;
  auto fit = [&]() {
    std::vector<TileSample> ps, ms;
    const double cap = 0.25 * block * block;
    const std::uint32_t min_count = std::max<std::uint32_t>(4, block * block / 16);
    for (std::uint32_t by = 0; by < bh; ++by) {
      for (std::uint32_t bx = 0; bx < bw; ++bx) {
        const std::size_t k = std::size_t{by} * bw + bx;
        const double cx = (bx + 0.5) * block - 0.5, cy = (by + 0.5) * block - 0.5;
        if (sums.pore_n[k] >= min_count) ps.push_back({cx, cy, sums.pore_sum[k] / sums.pore_n[k], std::min(cap, static_cast<double>(sums.pore_n[k]))});
        if (sums.matrix_n[k] >= min_count) ms.push_back({cx, cy, sums.matrix_sum[k] / sums.matrix_n[k], std::min(cap, static_cast<double>(sums.matrix_n[k]))});
      }
    }
    pore_q = fit_quadratic(ps, w, h);
    matrix_q = fit_quadratic(ms, w, h);
    return !ps.empty();
  };
  auto matrix_local = [&]() {
    for (std::uint32_t by = 0; by < bh; ++by) {
      for (std::uint32_t bx = 0; bx < bw; ++bx) {
        double s = 0, c = 0;
        for (int j = -rb; j <= rb; ++j) {
          const int yy = static_cast<int>(by) + j;
          if (yy < 0 || yy >= static_cast<int>(bh)) continue;
          for (int i = -rb; i <= rb; ++i) {
            const int xx = static_cast<int>(bx) + i;
            if (xx < 0 || xx >= static_cast<int>(bw)) continue;
            const std::size_t k = static_cast<std::size_t>(yy) * bw + static_cast<std::size_t>(xx);
            s += sums.matrix_sum[k];
            c += sums.matrix_n[k];
          }
        }
        const double cx = (bx + 0.5) * block - 0.5, cy = (by + 0.5) * block - 0.5;
        const std::size_t k = std::size_t{by} * bw + bx;
        matrix_grid[k] = static_cast<float>((s + prior * matrix_q.at(cx, cy)) / (c + prior));
        pore_grid[k] = static_cast<float>(pore_q.at(cx, cy));
      }
    }
  };

  // Pass 0: classes by value around the slice's Otsu threshold.
  struct ByValue {
    double hi, lo;
    void begin_row(std::uint32_t, const float*, std::vector<float>&) {}
    int operator()(std::uint32_t, float v) const {
      const auto d = static_cast<double>(v);
      return d > hi ? 1 : d < lo ? -1 : 0;
    }
  };
  accumulate([&] { return ByValue{0.5 * (t0 + f0), 0.5 * (b0 + t0)}; });
  // Pores are blobs: most bright pixels have a bright neighbour. Noise above a threshold is scattered
  // (its share of bright right-hand neighbours is the bright fraction itself).
  double coherence = 0.0;
  {
    const auto hi = static_cast<float>(0.5 * (t0 + f0));
    std::uint64_t above = 0, pairs = 0;
    for (std::uint32_t y = 0; y < h; y += 2) {
      const float* row = f.pixels.data() + std::size_t{y} * w;
      for (std::uint32_t x = 0; x + 1 < w; ++x) {
        if (row[x] > hi) {
          ++above;
          pairs += row[x + 1] > hi;
        }
      }
    }
    coherence = above ? static_cast<double>(pairs) / static_cast<double>(above) : 0.0;
  }
  coherence_.push_back(coherence);
  bool valid = fit() && (pore_q.mean() - matrix_q.mean()) >= params_.min_separation * sigma && coherence >= params_.min_coherence;
  if (!valid && !pore_fit_) {
    out.field = FloatImage(w, h, 0.0f);
    record(pore_q.mean(), matrix_q.mean(), false);
    return out;
  }
  auto blend_carry = [&]() {
    if (!valid) {
      pore_q.c = *pore_fit_;  // no pores here: carry the previous slice's pore level
    } else if (pore_fit_ && params_.carry > 0.0) {
      // The previous slice's fit, scaled toward this slice's mean level by at most kMaxTrend: the carry
      // still steadies the level against what changes fast (a slice where the pores are few or out of
      // focus), without holding it back where it falls slowly with depth (attenuation and bleaching: about
      // 1 % a slice on the phantom).
      constexpr double kMaxTrend = 0.02;
      Quadratic prev = pore_q;
      prev.c = *pore_fit_;
      const double scale = prev.mean() > 0 && pore_q.mean() > 0 ? std::clamp(pore_q.mean() / prev.mean(), 1.0 - kMaxTrend, 1.0 + kMaxTrend) : 1.0;
      for (std::size_t k = 0; k < 6; ++k) pore_q.c[k] = (1.0 - params_.carry) * pore_q.c[k] + params_.carry * scale * (*pore_fit_)[k];
    }
  };
  blend_carry();
  matrix_local();
  const double min_span = 2.0 * sigma;
  if (valid) {
    // Pass 1: classes by occupancy (rims, with partial occupancy, are neither pore nor matrix).
    struct ByOccupancy {
      const BlockInterp* interp;
      const std::vector<float>* pore_grid;
      const std::vector<float>* matrix_grid;
      std::uint32_t w;
      double min_span;
      std::vector<float> fl, bl;
      std::vector<double> occupancy;
      // The row's occupancies in a loop of their own, which the compiler turns into vector divisions
      // (the division was most of this pass's time when it sat in the classifying loop).
      void begin_row(std::uint32_t y, const float* row, std::vector<float>& scratch) {
        fl.resize(w);
        bl.resize(w);
        occupancy.resize(w);
        interp->row(*pore_grid, y, scratch, fl.data(), w);
        interp->row(*matrix_grid, y, scratch, bl.data(), w);
        for (std::uint32_t x = 0; x < w; ++x) {
          const double b = bl[x], span = std::max(static_cast<double>(fl[x]) - b, min_span);
          occupancy[x] = (static_cast<double>(row[x]) - b) / span;
        }
      }
      int operator()(std::uint32_t x, float) const {
        const double g = occupancy[x];
        return g > 0.75 ? 1 : g < 0.25 ? -1 : 0;
      }
    };
    accumulate([&] { return ByOccupancy{&interp, &pore_grid, &matrix_grid, w, min_span, {}, {}, {}}; });
    valid = fit();
    blend_carry();
    matrix_local();
  }
  // The occupancy field.
  FloatImage g(w, h);
  parallel_for(0, h, [&](std::size_t y) {
    std::vector<float> scratch, fl(w), bl(w);
    interp.row(pore_grid, static_cast<std::uint32_t>(y), scratch, fl.data(), w);
    interp.row(matrix_grid, static_cast<std::uint32_t>(y), scratch, bl.data(), w);
    const float* src = f.pixels.data() + y * w;
    float* dst = g.pixels.data() + y * w;
    const auto ms = static_cast<float>(min_span);
    for (std::uint32_t x = 0; x < w; ++x) dst[x] = (src[x] - bl[x]) / std::max(fl[x] - bl[x], ms);
  });
  // Noise of the occupancy in the matrix (robust, one pixel in 16), and the smoothing that tames it.
  double noise = 0.0;
  {
    std::vector<float> v;
    v.reserve(g.size() / 4);
    for (std::uint32_t y = 0; y < h; y += 4) {
      const float* row = g.pixels.data() + std::size_t{y} * w;
      for (std::uint32_t x = (y / 4) % 4; x < w; x += 4) {
        if (row[x] < 0.25f) v.push_back(row[x]);
      }
    }
    if (!v.empty()) {
      auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
      std::nth_element(v.begin(), mid, v.end());
      const float med = *mid;
      for (auto& x : v) x = std::fabs(x - med);
      std::nth_element(v.begin(), mid, v.end());
      noise = 1.4826 * static_cast<double>(*mid);
    }
  }
  double smoothing = 0.0;  // box side or Gaussian sigma, px
  if (params_.max_noise > 0 && noise > params_.max_noise) {
    if (params_.smoothing == SegmentParams::Smoothing::gaussian) {
      smoothing = sigma_for_noise_reduction(std::min(noise / params_.max_noise, static_cast<double>(std::max(1, params_.max_smoothing))));
      g = gaussian_filter(g, smoothing);
    } else {
      int k = static_cast<int>(std::ceil(noise / params_.max_noise));
      if (k % 2 == 0) ++k;
      k = std::min(k, std::max(1, params_.max_smoothing | 1));
      if (k > 1) g = mean_filter(g, k);
      smoothing = k > 1 ? k : 0;
    }
  }
  noise_levels_.push_back(noise);
  smoothing_.push_back(smoothing);
  out.field = std::move(g);
  if (valid) pore_fit_ = pore_q.c;
  record(pore_q.mean(), matrix_q.mean(), valid);
  return out;
}

double ThinStructureBoost::scale_of(double peak, const BoostParams& p) {
  if (peak >= p.full_peak) return 1.0;
  if (peak >= p.thin_peak) return p.thin_peak + (1.0 - p.thin_peak) * (peak - p.thin_peak) / (p.full_peak - p.thin_peak);
  if (peak >= p.min_peak) return peak;
  if (peak <= 0.0) return 1.0;
  return 1.0 - (1.0 - p.min_peak) * peak / p.min_peak;
}

namespace {

// Separable running maximum over a (2r+1)^2 window, clipped at the borders.
FloatImage max_filter(const FloatImage& in, int r) {
  const std::size_t w = in.width, h = in.height;
  FloatImage tmp(in.width, in.height), out(in.width, in.height);
  const auto ru = static_cast<std::size_t>(std::max(0, r));
  for (std::size_t y = 0; y < h; ++y) {
    const float* row = in.pixels.data() + y * w;
    float* dst = tmp.pixels.data() + y * w;
    for (std::size_t x = 0; x < w; ++x) {
      const std::size_t lo = x >= ru ? x - ru : 0, hi = std::min(w - 1, x + ru);
      float m = row[lo];
      for (std::size_t k = lo + 1; k <= hi; ++k) m = std::max(m, row[k]);
      dst[x] = m;
    }
  }
  for (std::size_t y = 0; y < h; ++y) {
    const std::size_t lo = y >= ru ? y - ru : 0, hi = std::min(h - 1, y + ru);
    float* dst = out.pixels.data() + y * w;
    std::copy_n(tmp.pixels.data() + lo * w, w, dst);
    for (std::size_t k = lo + 1; k <= hi; ++k) {
      const float* src = tmp.pixels.data() + k * w;
      for (std::size_t x = 0; x < w; ++x) dst[x] = std::max(dst[x], src[x]);
    }
  }
  return out;
}

// Separable box sum over a (2r+1)^2 window, clipped at the borders (the count is the window's area inside).
FloatImage box_mean(const FloatImage& in, int r) {
  const std::size_t w = in.width, h = in.height;
  const auto ru = static_cast<std::size_t>(std::max(0, r));
  FloatImage tmp(in.width, in.height), out(in.width, in.height);
  std::vector<double> prefix(std::max(w, h) + 1);
  for (std::size_t y = 0; y < h; ++y) {
    const float* row = in.pixels.data() + y * w;
    prefix[0] = 0;
    for (std::size_t x = 0; x < w; ++x) prefix[x + 1] = prefix[x] + static_cast<double>(row[x]);
    for (std::size_t x = 0; x < w; ++x) {
      const std::size_t lo = x >= ru ? x - ru : 0, hi = std::min(w, x + ru + 1);
      tmp.pixels[y * w + x] = static_cast<float>((prefix[hi] - prefix[lo]) / static_cast<double>(hi - lo));
    }
  }
  for (std::size_t x = 0; x < w; ++x) {
    prefix[0] = 0;
    for (std::size_t y = 0; y < h; ++y) prefix[y + 1] = prefix[y] + static_cast<double>(tmp.pixels[y * w + x]);
    for (std::size_t y = 0; y < h; ++y) {
      const std::size_t lo = y >= ru ? y - ru : 0, hi = std::min(h, y + ru + 1);
      out.pixels[y * w + x] = static_cast<float>((prefix[hi] - prefix[lo]) / static_cast<double>(hi - lo));
    }
  }
  return out;
}

}  // namespace

std::vector<FloatImage> ThinStructureBoost::push(FloatImage occupancy) {
  maxed_.push_back(max_filter(occupancy, p_.radius_xy));
  summed_.push_back(box_mean(occupancy, p_.radius_xy));
  fields_.push_back(std::move(occupancy));
  ++pushed_;
  std::vector<FloatImage> out;
  // Slice `emitted_` is complete once radius_z slices after it are in.
  while (pushed_ >= emitted_ + 1 + static_cast<std::size_t>(std::max(0, p_.radius_z))) out.push_back(finish_front());
  return out;
}

std::vector<FloatImage> ThinStructureBoost::flush() {
  std::vector<FloatImage> out;
  while (emitted_ < pushed_) out.push_back(finish_front());
  return out;
}

FloatImage ThinStructureBoost::finish_front() {
  // fields_[0] is slice emitted_; the window holds slices from emitted_ - radius_z (those kept) on.
  const auto rz = static_cast<std::size_t>(std::max(0, p_.radius_z));
  const std::size_t first = emitted_ >= rz ? emitted_ - rz : 0;  // index of maxed_[0]
  const std::size_t self = emitted_ - first;
  const std::size_t last = std::min(maxed_.size() - 1, self + rz);
  FloatImage out = fields_[self];
  const std::size_t n = out.size();
  std::vector<float> peak(maxed_[self].pixels);
  std::vector<float> mean(n, 0.0f);
  const std::size_t k0 = self >= rz ? self - rz : 0;
  for (std::size_t k = k0; k <= last; ++k) {
    const auto& m = maxed_[k].pixels;
    const auto& a = summed_[k].pixels;
    for (std::size_t i = 0; i < n; ++i) {
      peak[i] = std::max(peak[i], m[i]);
      mean[i] += a[i];
    }
  }
  const auto slices = static_cast<float>(last - k0 + 1);
  for (std::size_t i = 0; i < n; ++i) {
    const double pk = static_cast<double>(peak[i]);
    const double scale = scale_of(pk, p_);
    if (scale >= 1.0) continue;
    const double share = pk > 0 ? static_cast<double>(mean[i] / slices) / pk : 1.0;
    const double thin = std::clamp((p_.plateau_share - share) / (p_.plateau_share - p_.thin_share), 0.0, 1.0);
    out.pixels[i] = static_cast<float>(static_cast<double>(out.pixels[i]) / (1.0 - thin * (1.0 - scale)));
  }
  ++emitted_;
  // Drop what no later slice needs: slices before emitted_ - radius_z.
  const std::size_t new_first = emitted_ >= rz ? emitted_ - rz : 0;
  const auto drop = static_cast<std::ptrdiff_t>(new_first - first);
  maxed_.erase(maxed_.begin(), maxed_.begin() + drop);
  summed_.erase(summed_.begin(), summed_.begin() + drop);
  fields_.erase(fields_.begin(), fields_.begin() + drop);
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
    j["max_noise"] = params_.max_noise;
    j["min_coherence"] = params_.min_coherence;
    j["coherence_per_slice"] = rounded(coherence_);
    j["noise_per_slice"] = rounded(noise_levels_);
    j["smoothing"] = params_.smoothing == SegmentParams::Smoothing::gaussian ? "gaussian" : "box";
    j["smoothing_px_per_slice"] = rounded(smoothing_);  // box side or Gaussian sigma; 0 = none
    j["pore_level_per_slice"] = rounded(pore_levels_);
    j["matrix_level_per_slice"] = rounded(matrix_levels_);
  } else if (params_.method == SegmentMethod::threshold) {
    j["threshold"] = params_.threshold;
  } else {
    j["threshold"] = params_.pores_bright ? global_threshold() : params_.full_scale - global_threshold();
  }
  return j;
}

}  // namespace lithoscan::processing::image
