// SPDX-License-Identifier: GPL-3.0-or-later
// Stage 3: the rolling guidance filter (Zhang, Shen, Xu, Jia 2014) as the trace paper applies it. Speed
// comes from three choices, each documented in docs/processing-traces.md and measured in bench/:
//  - the joint bilateral step runs separably (a horizontal then a vertical pass with the same guide),
//    O(r) instead of O(r^2) per pixel;
//  - each block of 16 pixels keeps its sums in registers over all taps (GCC vector extensions), the
//    kernels are compiled for AVX-512, AVX2 and the baseline (chosen at load time), exp() is a
//    5th-order 2^x polynomial (relative error < 3e-6); the vertical pass runs in strips of columns so
//    that the rows it reads stay in cache;
//  - rows are split over the cores.
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/traces/stages.hpp"

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define LITHOSCAN_SIMD_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define LITHOSCAN_SIMD_CLONES
#endif

namespace lithoscan::processing::traces {
namespace {

// exp(-a) for a >= 0: 2^(-a log2 e) split into an integer power (built in the exponent bits) and a
// polynomial for the fraction in [-0.5, 0.5] (rounding by the 1.5 x 2^23 trick): branch-free, in vectors.
// 16 floats: one zmm register with AVX-512, two ymm with AVX2, four xmm in the baseline build.
using vf = float __attribute__((vector_size(64)));
using vi = std::int32_t __attribute__((vector_size(64)));
constexpr int kLanes = 16;

[[gnu::always_inline]] inline vf load(const float* p) {
  vf v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
[[gnu::always_inline]] inline void store(float* p, vf v) { std::memcpy(p, &v, sizeof(v)); }
[[gnu::always_inline]] inline vf splat(float x) { return vf{} + x; }

[[gnu::always_inline]] inline vf exp_neg(vf a) {
  vf x = -a * 1.44269504f;
  x = x < splat(-125.0f) ? splat(-125.0f) : x;
  const vf r = (x + 12582912.0f) - 12582912.0f;
  const vf f = x - r;
  const vi i = __builtin_convertvector(r, vi);
  const vf p = 1.0f + f * (0.69314718f + f * (0.24022651f + f * (0.05550411f + f * (0.00961813f + f * 0.00133336f))));
  const vi bits = (i + 127) << 23;
  vf scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

// Rows handed to a kernel: C guide planes, C input planes and the mask, each a pointer to the pixel the
// kernel computes (horizontal: into a padded row copy; vertical: into the image).
struct Taps {
  const float* g[3];
  const float* in[3];
  const float* m;
  std::ptrdiff_t step;  // between taps: 1 (horizontal) or the row stride (vertical)
};

// One output block of kLanes pixels: sum over taps k in [-r, r] of w_k * mask * exp(-|g0 - g_k|^2 inv),
// accumulated in registers. `first`/`last` clip the taps (image edges in the vertical pass).
template <int C>
[[gnu::always_inline]] inline void block(const Taps& t, const float* ws, int first, int last, float inv, vf* out, vf& wsum) {
  vf g0[C], acc[C];
  for (int c = 0; c < C; ++c) {
    g0[c] = load(t.g[c]);
    acc[c] = vf{};
  }
  vf wsv = vf{};
  for (int k = first; k <= last; ++k) {
    const std::ptrdiff_t o = k * t.step;
    vf d2 = vf{};
    for (int c = 0; c < C; ++c) {
      const vf d = g0[c] - load(t.g[c] + o);
      d2 += d * d;
    }
    const vf w = ws[k < 0 ? -k : k] * load(t.m + o) * exp_neg(d2 * inv);
    for (int c = 0; c < C; ++c) acc[c] += w * load(t.in[c] + o);
    wsv += w;
  }
  for (int c = 0; c < C; ++c) out[c] = acc[c];
  wsum = wsv;
}

// The same for one pixel (the columns left over at the right edge in the vertical pass).
template <int C>
float pixel(const Taps& t, const float* ws, int first, int last, float inv, float* out) {
  float acc[3] = {0, 0, 0}, wsum = 0;
  for (int k = first; k <= last; ++k) {
    const std::ptrdiff_t o = k * t.step;
    float d2 = 0;
    for (int c = 0; c < C; ++c) {
      const float d = t.g[c][0] - t.g[c][o];
      d2 += d * d;
    }
    const vf e = exp_neg(splat(d2 * inv));
    const float w = ws[k < 0 ? -k : k] * t.m[o] * e[0];
    for (int c = 0; c < C; ++c) acc[c] += w * t.in[c][o];
    wsum += w;
  }
  for (int c = 0; c < C; ++c) out[c] = acc[c];
  return wsum;
}

struct PassArgs {
  const ImageF* input;
  const ImageF* guide;
  const float* mask;
  ImageF* out;
  const float* ws;
  int radius;
  float inv;
};

// Horizontal: one row, from zero-padded copies so that no tap leaves the buffer.
template <int C>
[[gnu::always_inline]] inline void hrow(const PassArgs& a, int y, std::vector<float>& pad) {
  const int W = a.input->width, r = a.radius;
  const std::size_t plen = static_cast<std::size_t>(W + 2 * r + kLanes);
  pad.assign(plen * static_cast<std::size_t>(2 * C + 1), 0.0f);
  const std::size_t row = static_cast<std::size_t>(y) * static_cast<std::size_t>(W);
  for (int c = 0; c < C; ++c) {
    std::memcpy(pad.data() + static_cast<std::size_t>(c) * plen + static_cast<std::size_t>(r), a.guide->plane(c) + row, sizeof(float) * static_cast<std::size_t>(W));
    std::memcpy(pad.data() + static_cast<std::size_t>(C + c) * plen + static_cast<std::size_t>(r), a.input->plane(c) + row, sizeof(float) * static_cast<std::size_t>(W));
  }
  std::memcpy(pad.data() + static_cast<std::size_t>(2 * C) * plen + static_cast<std::size_t>(r), a.mask + row, sizeof(float) * static_cast<std::size_t>(W));
  for (int x = 0; x < W; x += kLanes) {
    Taps t{};
    for (int c = 0; c < C; ++c) {
      t.g[c] = pad.data() + static_cast<std::size_t>(c) * plen + static_cast<std::size_t>(r + x);
      t.in[c] = pad.data() + static_cast<std::size_t>(C + c) * plen + static_cast<std::size_t>(r + x);
    }
    t.m = pad.data() + static_cast<std::size_t>(2 * C) * plen + static_cast<std::size_t>(r + x);
    t.step = 1;
    vf acc[C], wsum;
    block<C>(t, a.ws, -r, r, a.inv, acc, wsum);
    const vf m0 = load(t.m);
    const int n = std::min(kLanes, W - x);
    for (int c = 0; c < C; ++c) {
      const vf v = (m0 > 0.0f && wsum > 0.0f) ? acc[c] / wsum : vf{};
      float tmp[kLanes];
      store(tmp, v);
      std::memcpy(a.out->plane(c) + row + static_cast<std::size_t>(x), tmp, sizeof(float) * static_cast<std::size_t>(n));
    }
  }
}

// Vertical: a strip of columns [x0, x1), every row, so that the 2r + 1 rows a block reads stay in cache.
template <int C>
[[gnu::always_inline]] inline void vstrip(const PassArgs& a, int x0, int x1) {
  const int W = a.input->width, H = a.input->height, r = a.radius;
  for (int y = 0; y < H; ++y) {
    const int first = std::max(-r, -y), last = std::min(r, H - 1 - y);
    const std::size_t row = static_cast<std::size_t>(y) * static_cast<std::size_t>(W);
    auto taps_at = [&](int x) {
      Taps t{};
      for (int c = 0; c < C; ++c) {
        t.g[c] = a.guide->plane(c) + row + static_cast<std::size_t>(x);
        t.in[c] = a.input->plane(c) + row + static_cast<std::size_t>(x);
      }
      t.m = a.mask + row + static_cast<std::size_t>(x);
      t.step = W;
      return t;
    };
    int x = x0;
    for (; x + kLanes <= x1; x += kLanes) {
      const Taps t = taps_at(x);
      vf acc[C], wsum;
      block<C>(t, a.ws, first, last, a.inv, acc, wsum);
      const vf m0 = load(t.m);
      for (int c = 0; c < C; ++c) store(a.out->plane(c) + row + static_cast<std::size_t>(x), (m0 > 0.0f && wsum > 0.0f) ? acc[c] / wsum : vf{});
    }
    for (; x < x1; ++x) {
      const Taps t = taps_at(x);
      float acc[3];
      const float wsum = pixel<C>(t, a.ws, first, last, a.inv, acc);
      for (int c = 0; c < C; ++c) a.out->plane(c)[row + static_cast<std::size_t>(x)] = (t.m[0] > 0 && wsum > 0) ? acc[c] / wsum : 0.0f;
    }
  }
}

LITHOSCAN_SIMD_CLONES void hrow1(const PassArgs& a, int y, std::vector<float>& pad) { hrow<1>(a, y, pad); }
LITHOSCAN_SIMD_CLONES void hrow3(const PassArgs& a, int y, std::vector<float>& pad) { hrow<3>(a, y, pad); }
LITHOSCAN_SIMD_CLONES void vstrip1(const PassArgs& a, int x0, int x1) { vstrip<1>(a, x0, x1); }
LITHOSCAN_SIMD_CLONES void vstrip3(const PassArgs& a, int x0, int x1) { vstrip<3>(a, x0, x1); }

std::vector<float> spatial_weights(double sigma_s, int radius) {
  std::vector<float> w(static_cast<std::size_t>(radius) + 1);
  for (int k = 0; k <= radius; ++k) w[static_cast<std::size_t>(k)] = static_cast<float>(std::exp(-0.5 * k * k / (sigma_s * sigma_s)));
  return w;
}

// Preconditions (a caller's bug otherwise): 1 or 3 channels, guide and mask of the input's size.
bool shapes_ok(const ImageF& input, const ImageF& guide, const Mask& mask) {
  return (input.channels == 1 || input.channels == 3) && guide.width == input.width && guide.height == input.height &&
         guide.channels == input.channels && mask.width == input.width && mask.height == input.height;
}

// One separable joint bilateral pass. horizontal: along rows; else along columns. `inv` = 1 / (2 sr^2)
// (0 makes it a plain normalised Gaussian).
void pass(const ImageF& input, const ImageF& guide, const std::vector<float>& maskf, ImageF& out, const std::vector<float>& ws, int radius,
          float inv, bool horizontal) {
  const PassArgs a{&input, &guide, maskf.data(), &out, ws.data(), radius, inv};
  const bool three = input.channels == 3;
  if (horizontal) {
    parallel_for(0, static_cast<std::size_t>(input.height), [&](std::size_t y) {
      thread_local std::vector<float> pad;
      if (three) hrow3(a, static_cast<int>(y), pad);
      else hrow1(a, static_cast<int>(y), pad);
    });
  } else {
    constexpr int kStrip = 256;
    const int strips = (input.width + kStrip - 1) / kStrip;
    parallel_for(0, static_cast<std::size_t>(strips), [&](std::size_t s) {
      const int x0 = static_cast<int>(s) * kStrip, x1 = std::min(input.width, x0 + kStrip);
      if (three) vstrip3(a, x0, x1);
      else vstrip1(a, x0, x1);
    });
  }
}

std::vector<float> mask_as_float(const Mask& mask) {
  std::vector<float> m(mask.pixels());
  for (std::size_t i = 0; i < m.size(); ++i) m[i] = mask.data[i] != 0 ? 1.0f : 0.0f;
  return m;
}

}  // namespace

ImageF joint_bilateral_separable(const ImageF& input, const ImageF& guide, const Mask& mask, double sigma_s, double sigma_r, int radius) {
  if (!shapes_ok(input, guide, mask)) return {};
  const auto maskf = mask_as_float(mask);
  const auto ws = spatial_weights(sigma_s, radius);
  const float inv = sigma_r > 0 && std::isfinite(sigma_r) ? static_cast<float>(1.0 / (2.0 * sigma_r * sigma_r)) : 0.0f;
  ImageF tmp(input.width, input.height, input.channels), out(input.width, input.height, input.channels);
  pass(input, guide, maskf, tmp, ws, radius, inv, true);
  pass(tmp, guide, maskf, out, ws, radius, inv, false);
  return out;
}

ImageF gaussian_masked(const ImageF& input, const Mask& mask, double sigma_s, int radius) {
  return joint_bilateral_separable(input, input, mask, sigma_s, std::numeric_limits<double>::infinity(), radius);
}

ImageF rolling_guidance_filter(const ImageF& input, const Mask& mask, const RgfParams& params) {
  const int radius = std::max(1, static_cast<int>(std::ceil(params.radius_sigmas * params.sigma_s)));
  // Step 1: small structure removal (the Gaussian). Step 2: iterative edge recovery, the input filtered
  // with the previous result as the guide. The Gaussian is the first of `iterations`.
  ImageF j = gaussian_masked(input, mask, params.sigma_s, radius);
  for (int t = 1; t < params.iterations; ++t) j = joint_bilateral_separable(input, j, mask, params.sigma_s, params.sigma_r, radius);
  return j;
}

ImageF joint_bilateral_reference(const ImageF& input, const ImageF& guide, const Mask& mask, double sigma_s, double sigma_r, int radius) {
  if (!shapes_ok(input, guide, mask)) return {};
  const int W = input.width, H = input.height, C = input.channels;
  ImageF out(W, H, C);
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      if (mask.at(x, y) == 0) continue;
      double sum[3] = {0, 0, 0}, wsum = 0;
      for (int j = -radius; j <= radius; ++j) {
        for (int i = -radius; i <= radius; ++i) {
          const int xx = x + i, yy = y + j;
          if (xx < 0 || yy < 0 || xx >= W || yy >= H || mask.at(xx, yy) == 0) continue;
          double d2 = 0;
          for (int c = 0; c < C; ++c) {
            const double d = guide.at(x, y, c) - guide.at(xx, yy, c);
            d2 += d * d;
          }
          const double w = std::exp(-(i * i + j * j) / (2 * sigma_s * sigma_s)) * (sigma_r > 0 ? std::exp(-d2 / (2 * sigma_r * sigma_r)) : 1.0);
          for (int c = 0; c < C; ++c) sum[c] += w * static_cast<double>(input.at(xx, yy, c));
          wsum += w;
        }
      }
      for (int c = 0; c < C; ++c) out.at(x, y, c) = static_cast<float>(sum[c] / wsum);
    }
  }
  return out;
}

}  // namespace lithoscan::processing::traces
