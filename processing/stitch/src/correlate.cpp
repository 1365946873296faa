// SPDX-License-Identifier: GPL-3.0-or-later
// 3D phase correlation of two overlap windows with FFTW, a Gaussian-shaped peak and a three-point
// Gaussian fit for the sub-voxel position.
//
// The normalised cross-power spectrum R(k) = A(k) conj(B(k)) / |A(k) conj(B(k))| of two windows whose
// contents are displaced by s is exp(i 2 pi k.s / N) (Kuglin & Hines 1975); its inverse transform is a
// delta at s, and sampled on the voxel grid a sub-voxel s spreads over the neighbours as a periodic sinc
// (Foroosh, Zerubia & Berthod 2002). We multiply R(k) by a Gaussian G(k) = exp(-2 pi^2 sigma^2 |k/N|^2):
// the inverse is then a sampled Gaussian of width sigma centred at s (up to noise), the high spatial
// frequencies where the detector noise dominates the phase are down-weighted, and the three-point
// Gaussian estimator, exact for a sampled Gaussian (Willert & Gharib 1991; Nobach & Honkanen 2005),
// gives the sub-voxel position per axis. References in docs/processing-stitch.md.
#include <fftw3.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <map>
#include <memory>
#include <mutex>
#include <numbers>
#include <tuple>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/stitch.hpp"

namespace lithoscan::processing::stitch {
namespace {

// The smallest n' >= n whose only prime factors are 2, 3, 5 and 7 (FFTW is fastest on those).
std::size_t good_size(std::size_t n) {
  for (std::size_t m = std::max<std::size_t>(n, 1);; ++m) {
    std::size_t r = m;
    for (std::size_t p : {2u, 3u, 5u, 7u}) {
      while (r % p == 0) r /= p;
    }
    if (r == 1) return m;
  }
}

struct FloatBuffer {
  float* p = nullptr;
  explicit FloatBuffer(std::size_t n) : p(fftwf_alloc_real(n)) {}
  ~FloatBuffer() { fftwf_free(p); }
  FloatBuffer(const FloatBuffer&) = delete;
  FloatBuffer& operator=(const FloatBuffer&) = delete;
};
struct ComplexBuffer {
  fftwf_complex* p = nullptr;
  explicit ComplexBuffer(std::size_t n) : p(fftwf_alloc_complex(n)) {}
  ~ComplexBuffer() { fftwf_free(p); }
  ComplexBuffer(const ComplexBuffer&) = delete;
  ComplexBuffer& operator=(const ComplexBuffer&) = delete;
};

// FFTW's planner is not thread-safe; executing a plan on new arrays is (fftw_execute_dft_r2c).
// Plans are made once per size (FFTW_ESTIMATE: no trial runs) and kept until the process exits.
struct Plans {
  fftwf_plan forward = nullptr, inverse = nullptr;
};
struct PlanCache {
  std::mutex mutex;
  std::map<std::tuple<std::size_t, std::size_t, std::size_t>, Plans> plans;
  ~PlanCache() {
    for (auto& [key, p] : plans) {
      fftwf_destroy_plan(p.forward);
      fftwf_destroy_plan(p.inverse);
    }
    fftwf_cleanup();
  }
};
Plans plans_for(std::size_t px, std::size_t py, std::size_t pz) {
  static PlanCache store;
  auto& mutex = store.mutex;
  auto& cache = store.plans;
  std::lock_guard lock(mutex);
  auto key = std::make_tuple(px, py, pz);
  if (auto it = cache.find(key); it != cache.end()) return it->second;
  const std::size_t n = px * py * pz, nc = (px / 2 + 1) * py * pz;
  FloatBuffer r(n);
  ComplexBuffer c(nc);
  Plans plans;
  // FFTW's arrays are row-major with the last index fastest: (z, y, x).
  plans.forward = fftwf_plan_dft_r2c_3d(static_cast<int>(pz), static_cast<int>(py), static_cast<int>(px), r.p, c.p, FFTW_ESTIMATE);
  plans.inverse = fftwf_plan_dft_c2r_3d(static_cast<int>(pz), static_cast<int>(py), static_cast<int>(px), c.p, r.p, FFTW_ESTIMATE);
  cache.emplace(key, plans);
  return plans;
}

// Separable cosine taper: 1 inside, falling to ~0 over `fraction` of each side.
std::vector<float> taper_1d(std::size_t n, double fraction) {
  std::vector<float> w(n, 1.0f);
  const double m = std::max(1.0, std::floor(fraction * static_cast<double>(n)));
  for (std::size_t i = 0; i < n; ++i) {
    const double d = std::min(static_cast<double>(i), static_cast<double>(n - 1 - i));
    if (d < m) w[i] = static_cast<float>(0.5 - 0.5 * std::cos(std::numbers::pi * (d + 0.5) / m));
  }
  return w;
}

struct Stats {
  double mean = 0, sd = 0;
};
Stats stats_of(const Volume& v) {
  double s = 0, ss = 0;
  for (float f : v.v) {
    const double x = f;
    s += x;
    ss += x * x;
  }
  const double n = static_cast<double>(std::max<std::size_t>(v.v.size(), 1));
  Stats st;
  st.mean = s / n;
  st.sd = std::sqrt(std::max(0.0, ss / n - st.mean * st.mean));
  return st;
}

// Standard deviation of the 2 x 2 x 2 block means over that of the voxels: ~0.35 for white noise
// (sqrt(1/8)), near 1 for structure larger than a voxel. A window below 0.45 has no texture to register.
double texture_ratio(const Volume& v, const Stats& st) {
  if (st.sd <= 0) return 0;
  const std::size_t bx = v.nx / 2, by = v.ny / 2, bz = std::max<std::size_t>(v.nz / 2, 1);
  const std::size_t dz = v.nz >= 2 ? 2 : 1;
  double s = 0, ss = 0;
  std::size_t n = 0;
  for (std::size_t z = 0; z < bz; ++z) {
    for (std::size_t y = 0; y < by; ++y) {
      for (std::size_t x = 0; x < bx; ++x) {
        double m = 0;
        for (std::size_t k = 0; k < dz; ++k) {
          m += static_cast<double>(v.at(2 * x, 2 * y, dz * z + k) + v.at(2 * x + 1, 2 * y, dz * z + k) +
                                   v.at(2 * x, 2 * y + 1, dz * z + k) + v.at(2 * x + 1, 2 * y + 1, dz * z + k));
        }
        m /= static_cast<double>(4 * dz);
        s += m;
        ss += m * m;
        ++n;
      }
    }
  }
  if (n == 0) return 0;
  const double mean = s / static_cast<double>(n);
  const double sd = std::sqrt(std::max(0.0, ss / static_cast<double>(n) - mean * mean));
  // For white noise the block means keep sqrt(1/(4 dz)) of the deviation; scale so that it reads 0.35.
  return sd / st.sd * std::sqrt(static_cast<double>(4 * dz) / 8.0);
}

// Pearson correlation of a(x + s) and b(x) over their common part; `count` the voxels in it.
double ncc_at(const Volume& a, const Volume& b, std::array<long, 3> s, std::size_t& count) {
  const long n[3] = {static_cast<long>(a.nx), static_cast<long>(a.ny), static_cast<long>(a.nz)};
  long lo[3], hi[3];
  for (int k = 0; k < 3; ++k) {
    lo[k] = std::max(0L, -s[k]);
    hi[k] = std::min(n[k], n[k] - s[k]);
    if (hi[k] <= lo[k]) {
      count = 0;
      return 0;
    }
  }
  double sa = 0, sb = 0, saa = 0, sbb = 0, sab = 0;
  for (long z = lo[2]; z < hi[2]; ++z) {
    for (long y = lo[1]; y < hi[1]; ++y) {
      const float* pa = &a.v[static_cast<std::size_t>(((z + s[2]) * n[1] + (y + s[1])) * n[0] + s[0])];
      const float* pb = &b.v[static_cast<std::size_t>((z * n[1] + y) * n[0])];
      for (long x = lo[0]; x < hi[0]; ++x) {
        const double va = pa[x], vb = pb[x];
        sa += va;
        sb += vb;
        saa += va * va;
        sbb += vb * vb;
        sab += va * vb;
      }
    }
  }
  const double m = static_cast<double>((hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]));
  count = static_cast<std::size_t>(m);
  const double cov = sab / m - (sa / m) * (sb / m);
  const double va = saa / m - (sa / m) * (sa / m), vb = sbb / m - (sb / m) * (sb / m);
  if (va <= 0 || vb <= 0) return 0;
  return cov / std::sqrt(va * vb);
}

}  // namespace

Volume crop(const ImageStack& stack, std::array<std::size_t, 3> origin, std::array<std::size_t, 3> size) {
  Volume v(size[0], size[1], size[2]);
  for (std::size_t z = 0; z < size[2]; ++z) {
    const Frame& f = stack.slice(origin[2] + z);
    for (std::size_t y = 0; y < size[1]; ++y) {
      const std::size_t row = (origin[1] + y) * f.width() + origin[0];
      float* out = &v.at(0, y, z);
      if (f.pixel_type() == PixelType::u16) {
        const auto p = f.pixels16();
        for (std::size_t x = 0; x < size[0]; ++x) out[x] = p[row + x];
      } else {
        const auto p = f.pixels8();
        for (std::size_t x = 0; x < size[0]; ++x) out[x] = p[row + x];
      }
    }
  }
  return v;
}

ShiftEstimate phase_correlate(const Volume& a, const Volume& b, const CorrelationOptions& o) {
  ShiftEstimate est;
  const std::size_t n[3] = {a.nx, a.ny, a.nz};
  const Stats sta = stats_of(a), stb = stats_of(b);
  const double ta = texture_ratio(a, sta), tb = texture_ratio(b, stb);
  est.textured = ta >= 0.45 && tb >= 0.45;
  if (sta.sd <= 0 || stb.sd <= 0 || a.nx != b.nx || a.ny != b.ny || a.nz != b.nz) {
    est.textured = false;
    return est;
  }
  // Search limits per axis, and the padded size.
  long limit[3];
  std::size_t p[3];
  for (int k = 0; k < 3; ++k) {
    const double lim = std::min(o.max_shift[static_cast<std::size_t>(k)], 0.75 * static_cast<double>(n[k]));
    limit[k] = std::max(0L, static_cast<long>(std::floor(lim)));
    // Zeros only where the search reaches far into the window: elsewhere the wrapped content is a small
    // part, uncorrelated, and the search limit already excludes the aliases.
    const bool pad = 3 * limit[k] > static_cast<long>(n[k]);
    p[k] = n[k] == 1 ? 1 : good_size(n[k] + (pad ? static_cast<std::size_t>(limit[k]) : 0));
  }
  const std::size_t total = p[0] * p[1] * p[2], hx = p[0] / 2 + 1, nc = hx * p[1] * p[2];
  const std::vector<float> wx = taper_1d(n[0], o.taper), wy = taper_1d(n[1], o.taper);
  const std::vector<float> wz = n[2] > 1 ? taper_1d(n[2], o.taper) : std::vector<float>{1.0f};
  FloatBuffer ra(total), rb(total);
  ComplexBuffer ca(nc), cb(nc);
  auto fill = [&](const Volume& v, const Stats& st, float* out) {
    std::fill(out, out + total, 0.0f);
    for (std::size_t z = 0; z < n[2]; ++z) {
      for (std::size_t y = 0; y < n[1]; ++y) {
        const float w = wz[z] * wy[y];
        const float* in = v.v.data() + (z * v.ny + y) * v.nx;
        float* o_row = out + (z * p[1] + y) * p[0];
        const float mean = static_cast<float>(st.mean), inv = static_cast<float>(1.0 / st.sd);
        for (std::size_t x = 0; x < n[0]; ++x) o_row[x] = (in[x] - mean) * inv * w * wx[x];
      }
    }
  };
  fill(a, sta, ra.p);
  fill(b, stb, rb.p);
  const Plans plans = plans_for(p[0], p[1], p[2]);
  fftwf_execute_dft_r2c(plans.forward, ra.p, ca.p);
  fftwf_execute_dft_r2c(plans.forward, rb.p, cb.p);
  // Cross-power spectrum, normalised to unit magnitude, times the Gaussian.
  const double s2 = 2.0 * std::numbers::pi * std::numbers::pi * o.peak_sigma * o.peak_sigma;
  auto gauss = [&](std::size_t i, std::size_t len) {
    const double k = static_cast<double>(i <= len / 2 ? i : len - i) / static_cast<double>(len);
    return std::exp(-s2 * k * k);
  };
  std::vector<double> gx(hx), gy(p[1]), gz(p[2]);
  for (std::size_t i = 0; i < hx; ++i) gx[i] = gauss(i, p[0]);
  for (std::size_t i = 0; i < p[1]; ++i) gy[i] = gauss(i, p[1]);
  for (std::size_t i = 0; i < p[2]; ++i) gz[i] = gauss(i, p[2]);
  for (std::size_t z = 0; z < p[2]; ++z) {
    for (std::size_t y = 0; y < p[1]; ++y) {
      const double gyz = gy[y] * gz[z];
      fftwf_complex* qa = ca.p + (z * p[1] + y) * hx;
      const fftwf_complex* qb = cb.p + (z * p[1] + y) * hx;
      for (std::size_t x = 0; x < hx; ++x) {
        const float re = qa[x][0] * qb[x][0] + qa[x][1] * qb[x][1];
        const float im = qa[x][1] * qb[x][0] - qa[x][0] * qb[x][1];
        const float mag = std::sqrt(re * re + im * im);
        const float g = mag > 1e-30f ? static_cast<float>(gx[x] * gyz) / mag : 0.0f;
        qa[x][0] = re * g;
        qa[x][1] = im * g;
      }
    }
  }
  fftwf_execute_dft_c2r(plans.inverse, ca.p, ra.p);
  // The ideal peak (every phase agreeing) is the sum of G over the full spectrum.
  auto full_sum = [&](std::size_t len) {
    double s = 0;
    for (std::size_t i = 0; i < len; ++i) s += gauss(i, len);
    return s;
  };
  const double ideal = full_sum(p[0]) * full_sum(p[1]) * full_sum(p[2]);
  auto idx = [&](long i, std::size_t len) { return static_cast<std::size_t>((i % static_cast<long>(len) + static_cast<long>(len)) % static_cast<long>(len)); };
  auto value = [&](long x, long y, long z) { return double{ra.p[(idx(z, p[2]) * p[1] + idx(y, p[1])) * p[0] + idx(x, p[0])]}; };
  // The inverse of A conj(B) peaks at s where b(x) = a(x + s).
  double best = -1e300;
  long bi[3] = {0, 0, 0};
  for (long z = -limit[2]; z <= limit[2]; ++z) {
    for (long y = -limit[1]; y <= limit[1]; ++y) {
      for (long x = -limit[0]; x <= limit[0]; ++x) {
        const double v = value(x, y, z);
        if (v > best) {
          best = v;
          bi[0] = x;
          bi[1] = y;
          bi[2] = z;
        }
      }
    }
  }
  est.peak = best / ideal;
  // Three-point Gaussian fit per axis (parabola on the values where they are not all positive).
  for (int k = 0; k < 3; ++k) {
    est.shift[static_cast<std::size_t>(k)] = static_cast<double>(bi[k]);
    if (p[k] < 3) continue;
    long m[3] = {bi[0], bi[1], bi[2]}, q[3] = {bi[0], bi[1], bi[2]};
    m[k] -= 1;
    q[k] += 1;
    const double c0 = best, cm = value(m[0], m[1], m[2]), cp = value(q[0], q[1], q[2]);
    double d = 0;
    if (c0 > 0 && cm > 0 && cp > 0) {
      const double lm = std::log(cm), l0 = std::log(c0), lp = std::log(cp);
      const double den = 2.0 * (lm - 2.0 * l0 + lp);
      if (den < 0) d = (lm - lp) / den;
    } else {
      const double den = 2.0 * (cm - 2.0 * c0 + cp);
      if (den < 0) d = (cm - cp) / den;
    }
    est.shift[static_cast<std::size_t>(k)] = static_cast<double>(bi[k]) + std::clamp(d, -0.5, 0.5);
  }
  est.ncc = ncc_at(a, b, {bi[0], bi[1], bi[2]}, est.common_voxels);
  return est;
}

}  // namespace lithoscan::processing::stitch
