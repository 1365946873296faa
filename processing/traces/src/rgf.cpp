// SPDX-License-Identifier: GPL-3.0-or-later
// Stage 3: the rolling guidance filter (Zhang, Shen, Xu, Jia 2014) as the trace paper applies it. Speed
// comes from three choices, each documented in docs/processing-traces.md and measured in bench/:
//  - the joint bilateral step runs separably (a horizontal then a vertical pass with the same guide),
//    O(r) instead of O(r^2) per pixel;
//  - the inner loops run over contiguous rows of planar images and are compiled twice (AVX2 and the
//    baseline, chosen at load time by the CPU), with exp() replaced by a 5th-order 2^x polynomial
//    (relative error < 2e-4, far below what a filter weight needs);
//  - rows are split over the cores.
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/traces/stages.hpp"

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define LITHOSCAN_SIMD_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define LITHOSCAN_SIMD_CLONES
#endif

namespace lithoscan::processing::traces {
namespace {

// exp(-a) for a >= 0: 2^(-a log2 e) split into an integer power (built in the exponent bits) and a
// polynomial for the fraction in [-0.5, 0.5] (rounding by the 1.5 x 2^23 trick). Branch-free, so that
// the loops below vectorise.
[[gnu::always_inline]] inline float exp_neg(float a) {
  const float x = std::max(-a * 1.44269504f, -125.0f);
  const float r = (x + 12582912.0f) - 12582912.0f;
  const float f = x - r;
  const int i = static_cast<int>(r);
  const float p = 1.0f + f * (0.69314718f + f * (0.24022651f + f * (0.05550411f + f * (0.00961813f + f * 0.00133336f))));
  return p * std::bit_cast<float>((i + 127) << 23);
}

// acc[c * stride + x] += w(x) * in_c(x), wsum(x) += w(x), w = wk * mask * exp(-|gc - go|^2 * inv).
template <int C>
[[gnu::always_inline]] inline void accumulate(float* __restrict acc, std::size_t stride, const float* const* gc, const float* const* go,
                                              const float* const* in, const float* __restrict mask, float wk, float inv, int n) {
  float* __restrict wsum = acc + C * stride;
  const float* __restrict g0 = gc[0];
  const float* __restrict o0 = go[0];
  const float* __restrict i0 = in[0];
  float* __restrict a0 = acc;
  if constexpr (C == 1) {
    for (int x = 0; x < n; ++x) {
      const float d = g0[x] - o0[x];
      const float w = wk * mask[x] * exp_neg(d * d * inv);
      a0[x] += w * i0[x];
      wsum[x] += w;
    }
  } else {
    const float* __restrict g1 = gc[1];
    const float* __restrict g2 = gc[2];
    const float* __restrict o1 = go[1];
    const float* __restrict o2 = go[2];
    const float* __restrict i1 = in[1];
    const float* __restrict i2 = in[2];
    float* __restrict a1 = acc + stride;
    float* __restrict a2 = acc + 2 * stride;
    for (int x = 0; x < n; ++x) {
      const float d0 = g0[x] - o0[x], d1 = g1[x] - o1[x], d2 = g2[x] - o2[x];
      const float w = wk * mask[x] * exp_neg((d0 * d0 + d1 * d1 + d2 * d2) * inv);
      a0[x] += w * i0[x];
      a1[x] += w * i1[x];
      a2[x] += w * i2[x];
      wsum[x] += w;
    }
  }
}

LITHOSCAN_SIMD_CLONES void accumulate1(float* acc, std::size_t stride, const float* const* gc, const float* const* go, const float* const* in,
                                       const float* mask, float wk, float inv, int n) {
  accumulate<1>(acc, stride, gc, go, in, mask, wk, inv, n);
}
LITHOSCAN_SIMD_CLONES void accumulate3(float* acc, std::size_t stride, const float* const* gc, const float* const* go, const float* const* in,
                                       const float* mask, float wk, float inv, int n) {
  accumulate<3>(acc, stride, gc, go, in, mask, wk, inv, n);
}

void accumulate_any(int channels, float* acc, std::size_t stride, const float* const* gc, const float* const* go, const float* const* in,
                    const float* mask, float wk, float inv, int n) {
  if (channels == 1) accumulate1(acc, stride, gc, go, in, mask, wk, inv, n);
  else accumulate3(acc, stride, gc, go, in, mask, wk, inv, n);
}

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
  const int W = input.width, H = input.height, C = input.channels;
  const auto stride = static_cast<std::size_t>(W);
  const std::size_t plane = input.pixels();
  parallel_for(0, static_cast<std::size_t>(H), [&](std::size_t yy) {
    const int y = static_cast<int>(yy);
    std::vector<float> acc(static_cast<std::size_t>(C + 1) * stride, 0.0f);
    const float* gc[3];
    const float* go[3];
    const float* in[3];
    const std::size_t row = static_cast<std::size_t>(y) * stride;
    if (horizontal) {
      for (int k = -radius; k <= radius; ++k) {
        const int x0 = std::max(0, -k), x1 = std::min(W, W - k);
        if (x1 <= x0) continue;
        for (int c = 0; c < C; ++c) {
          gc[c] = guide.data.data() + static_cast<std::size_t>(c) * plane + row + static_cast<std::size_t>(x0);
          go[c] = gc[c] + k;
          in[c] = input.data.data() + static_cast<std::size_t>(c) * plane + row + static_cast<std::size_t>(x0 + k);
        }
        accumulate_any(C, acc.data() + x0, stride, gc, go, in, maskf.data() + row + static_cast<std::size_t>(x0 + k),
                       ws[static_cast<std::size_t>(std::abs(k))], inv, x1 - x0);
      }
    } else {
      for (int j = -radius; j <= radius; ++j) {
        const int yo = y + j;
        if (yo < 0 || yo >= H) continue;
        const std::size_t orow = static_cast<std::size_t>(yo) * stride;
        for (int c = 0; c < C; ++c) {
          gc[c] = guide.data.data() + static_cast<std::size_t>(c) * plane + row;
          go[c] = guide.data.data() + static_cast<std::size_t>(c) * plane + orow;
          in[c] = input.data.data() + static_cast<std::size_t>(c) * plane + orow;
        }
        accumulate_any(C, acc.data(), stride, gc, go, in, maskf.data() + orow, ws[static_cast<std::size_t>(std::abs(j))], inv, W);
      }
    }
    const float* wsum = acc.data() + static_cast<std::size_t>(C) * stride;
    for (int c = 0; c < C; ++c) {
      float* o = out.data.data() + static_cast<std::size_t>(c) * plane + row;
      const float* a = acc.data() + static_cast<std::size_t>(c) * stride;
      const float* m = maskf.data() + row;
      for (int x = 0; x < W; ++x) o[x] = (m[x] > 0 && wsum[x] > 0) ? a[x] / wsum[x] : 0.0f;
    }
  });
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
