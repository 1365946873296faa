// SPDX-License-Identifier: GPL-3.0-or-later
// Stages 4 and 5: eq. 1 grey, eqs. 2-3 Sobel, eqs. 4-6 normal-angle gradients, and MSEdge (a pyramid,
// Canny per level, the levels fused at full size, Guo-Hall thinning). OpenCV (core + imgproc) is used for
// Canny's non-maximum suppression and hysteresis only, on the gradients computed here.
#include <algorithm>
#include <cmath>
#include <numbers>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {
namespace {

// Fixed-point gain of the int16 gradients handed to cv::Canny (its dx/dy overload takes CV_16S).
constexpr double kCannyGain = 8.0;

// A pixel whose whole 3 x 3 window is valid.
bool window_valid(const Mask& valid, int x, int y) {
  if (x < 1 || y < 1 || x >= valid.width - 1 || y >= valid.height - 1) return false;
  for (int j = -1; j <= 1; ++j)
    for (int i = -1; i <= 1; ++i)
      if (valid.at(x + i, y + j) == 0) return false;
  return true;
}

float angle_deg(const float* n0, const float* n1, const float* n2, std::size_t p, std::size_t q) {
  const float d = n0[p] * n0[q] + n1[p] * n1[q] + n2[p] * n2[q];
  const float l = std::sqrt((n0[p] * n0[p] + n1[p] * n1[p] + n2[p] * n2[p]) * (n0[q] * n0[q] + n1[q] * n1[q] + n2[q] * n2[q]));
  if (!(l > 0)) return 0.0f;
  return std::acos(std::clamp(d / l, -1.0f, 1.0f)) * static_cast<float>(180.0 / std::numbers::pi);
}

}  // namespace

ImageF grey_eq1(const ImageF& rgb) {
  ImageF g(rgb.width, rgb.height, 1);
  const float* r = rgb.plane(0);
  const float* gg = rgb.plane(1);
  const float* b = rgb.plane(2);
  for (std::size_t p = 0; p < rgb.pixels(); ++p) g.data[p] = (r[p] * 30.0f + gg[p] * 59.0f + b[p] * 11.0f) / 100.0f;
  return g;
}

Gradient sobel(const ImageF& grey, const Mask& valid) {
  const int W = grey.width, H = grey.height;
  Gradient g{ImageF(W, H, 1), ImageF(W, H, 1)};
  parallel_for(0, static_cast<std::size_t>(H), [&](std::size_t yy) {
    const int y = static_cast<int>(yy);
    for (int x = 0; x < W; ++x) {
      if (!window_valid(valid, x, y)) continue;
      const float a = grey.at(x - 1, y - 1), b = grey.at(x, y - 1), c = grey.at(x + 1, y - 1);
      const float d = grey.at(x - 1, y), f = grey.at(x + 1, y);
      const float gq = grey.at(x - 1, y + 1), h = grey.at(x, y + 1), i = grey.at(x + 1, y + 1);
      g.gx.at(x, y) = (c + 2 * f + i) - (a + 2 * d + gq);  // eq. 2
      g.gy.at(x, y) = (a + 2 * b + c) - (gq + 2 * h + i);  // eq. 3
    }
  });
  return g;
}

Gradient normal_angle_gradient(const ImageF& normals, const Mask& valid) {
  const int W = normals.width, H = normals.height;
  const auto w = static_cast<std::size_t>(W);
  const float* n0 = normals.plane(0);
  const float* n1 = normals.plane(1);
  const float* n2 = normals.plane(2);
  // hz(x, y): angle between (x-1, y) and (x+1, y); vt(x, y): between (x, y-1) and (x, y+1). Each is
  // shared by three windows, so compute it once.
  ImageF hz(W, H, 1), vt(W, H, 1);
  parallel_for(1, static_cast<std::size_t>(std::max(1, H - 1)), [&](std::size_t y) {
    for (int x = 1; x < W - 1; ++x) {
      const std::size_t p = y * w + static_cast<std::size_t>(x);
      hz.data[p] = angle_deg(n0, n1, n2, p - 1, p + 1);
      vt.data[p] = angle_deg(n0, n1, n2, p - w, p + w);
    }
  });
  Gradient g{ImageF(W, H, 1), ImageF(W, H, 1)};
  parallel_for(0, static_cast<std::size_t>(H), [&](std::size_t yy) {
    const int y = static_cast<int>(yy);
    for (int x = 0; x < W; ++x) {
      if (!window_valid(valid, x, y)) continue;
      // Rows of the window: theta_ac (y-1), theta_df (y), theta_ig (y+1): eq. 5. Columns: eq. 6.
      const float gx = hz.at(x, y - 1) + 2 * hz.at(x, y) + hz.at(x, y + 1);
      const float gy = vt.at(x - 1, y) + 2 * vt.at(x, y) + vt.at(x + 1, y);
      // The diagonal the change runs along: the sign of sum_c dn_c/dx * dn_c/dy.
      const std::size_t p = static_cast<std::size_t>(y) * w + static_cast<std::size_t>(x);
      float jxy = 0;
      for (const float* n : {n0, n1, n2}) jxy += (n[p + 1] - n[p - 1]) * (n[p + w] - n[p - w]);
      g.gx.at(x, y) = gx;
      g.gy.at(x, y) = jxy < 0 ? -gy : gy;
    }
  });
  return g;
}

Mask canny(const Gradient& gradient, const Mask& valid, double low, double high) {
  const int W = gradient.gx.width, H = gradient.gx.height;
  cv::Mat dx(H, W, CV_16SC1), dy(H, W, CV_16SC1);
  for (int y = 0; y < H; ++y) {
    auto* px = dx.ptr<std::int16_t>(y);
    auto* py = dy.ptr<std::int16_t>(y);
    for (int x = 0; x < W; ++x) {
      px[x] = static_cast<std::int16_t>(std::clamp(std::lround(static_cast<double>(gradient.gx.at(x, y)) * kCannyGain), -32767L, 32767L));
      py[x] = static_cast<std::int16_t>(std::clamp(std::lround(static_cast<double>(gradient.gy.at(x, y)) * kCannyGain), -32767L, 32767L));
    }
  }
  cv::Mat edges;
  cv::Canny(dx, dy, edges, low * kCannyGain, high * kCannyGain, true);
  Mask out(W, H, 1, 0);
  for (int y = 0; y < H; ++y) {
    const auto* e = edges.ptr<std::uint8_t>(y);
    for (int x = 0; x < W; ++x) out.at(x, y) = (e[x] != 0 && valid.at(x, y) != 0) ? 255 : 0;
  }
  return out;
}

void downsample_masked(const ImageF& image, const Mask& valid, int width, int height, ImageF& out, Mask& out_valid) {
  const int W = image.width, H = image.height, C = image.channels;
  out = ImageF(width, height, C);
  out_valid = Mask(width, height, 1, 0);
  parallel_for(0, static_cast<std::size_t>(height), [&](std::size_t yy) {
    const int Y = static_cast<int>(yy);
    const int y0 = Y * H / height, y1 = std::max(y0 + 1, (Y + 1) * H / height);
    for (int X = 0; X < width; ++X) {
      const int x0 = X * W / width, x1 = std::max(x0 + 1, (X + 1) * W / width);
      double sum[3] = {0, 0, 0};
      int n = 0;
      for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
          if (valid.at(x, y) == 0) continue;
          ++n;
          for (int c = 0; c < C; ++c) sum[c] += static_cast<double>(image.at(x, y, c));
        }
      if (2 * n < (x1 - x0) * (y1 - y0) || n == 0) continue;
      out_valid.at(X, Y) = 1;
      for (int c = 0; c < C; ++c) out.at(X, Y, c) = static_cast<float>(sum[c] / n);
    }
  });
}

Result<MsEdgeResult> msedge(const ImageF& image, const Mask& valid, EdgeSource source, const MsEdgeParams& params) {
  if (params.scales.empty()) return fail(Errc::invalid_argument, "--scales: at least one scale is needed");
  if (!(params.low > 0) || !(params.high >= params.low)) {
    return fail(Errc::invalid_argument, "Canny thresholds {} / {}: need 0 < low <= high", params.low, params.high);
  }
  const int W = image.width, H = image.height;
  MsEdgeResult r;
  r.fused = Mask(W, H, 1, 0);
  for (double s : params.scales) {
    if (!(s > 0) || s > 1) return fail(Errc::invalid_argument, "--scales: {} is not in (0, 1]", s);
    ImageF level;
    Mask level_valid;
    const ImageF* img = &image;
    const Mask* val = &valid;
    if (s < 1) {
      const int w = std::max(8, static_cast<int>(std::lround(W * s))), h = std::max(8, static_cast<int>(std::lround(H * s)));
      downsample_masked(image, valid, w, h, level, level_valid);
      if (source == EdgeSource::normal) {
        for (std::size_t p = 0; p < level.pixels(); ++p) {
          const float l = std::sqrt(level.plane(0)[p] * level.plane(0)[p] + level.plane(1)[p] * level.plane(1)[p] +
                                    level.plane(2)[p] * level.plane(2)[p]);
          if (l > 0)
            for (int c = 0; c < 3; ++c) level.plane(c)[p] /= l;
        }
      }
      img = &level;
      val = &level_valid;
    }
    const Gradient g = source == EdgeSource::texture ? sobel(*img, *val) : normal_angle_gradient(*img, *val);
    const Mask e = canny(g, *val, params.low, params.high);
    std::size_t count = 0;
    for (auto v : e.data) count += v != 0;
    r.edge_pixels.push_back(count);
    // Back to full size (nearest), ORed.
    const int w = e.width, h = e.height;
    parallel_for(0, static_cast<std::size_t>(H), [&](std::size_t yy) {
      const int y = static_cast<int>(yy);
      const int ys = std::min(h - 1, y * h / H);
      for (int x = 0; x < W; ++x) {
        if (valid.at(x, y) == 0) continue;
        if (e.at(std::min(w - 1, x * w / W), ys) != 0) r.fused.at(x, y) = 255;
      }
    });
  }
  if (params.close_px > 0) {
    cv::Mat fused(H, W, CV_8UC1, r.fused.data.data());
    const int d = 2 * params.close_px + 1;
    cv::morphologyEx(fused, fused, cv::MORPH_CLOSE, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(d, d)));
    // Small enclosed holes (what closing leaves inside a band) are filled too, so that thinning does
    // not turn them into loops.
    cv::Mat background, labels, stats, centroids;
    cv::compare(fused, 0, background, cv::CMP_EQ);
    const int n = cv::connectedComponentsWithStats(background, labels, stats, centroids, 4, CV_32S);
    const int max_hole = 4 * d * d;
    std::vector<std::uint8_t> fill(static_cast<std::size_t>(n), 0);
    for (int l = 1; l < n; ++l) {
      const int x = stats.at<int>(l, cv::CC_STAT_LEFT), y = stats.at<int>(l, cv::CC_STAT_TOP);
      const int w = stats.at<int>(l, cv::CC_STAT_WIDTH), h = stats.at<int>(l, cv::CC_STAT_HEIGHT);
      const bool touches_border = x == 0 || y == 0 || x + w == W || y + h == H;
      fill[static_cast<std::size_t>(l)] = !touches_border && stats.at<int>(l, cv::CC_STAT_AREA) <= max_hole;
    }
    for (int y = 0; y < H; ++y) {
      const int* lab = labels.ptr<int>(y);
      for (int x = 0; x < W; ++x) {
        const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(W) + static_cast<std::size_t>(x);
        if (fill[static_cast<std::size_t>(lab[x])]) r.fused.data[p] = 255;
        if (valid.data[p] == 0) r.fused.data[p] = 0;
      }
    }
  }
  if (params.border_px > 0) {
    cv::Mat inside(H, W, CV_8UC1, const_cast<std::uint8_t*>(valid.data.data()));
    cv::Mat eroded;
    const int d = 2 * params.border_px + 1;
    cv::erode(inside, eroded, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(d, d)), cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, 0);
    for (int y = 0; y < H; ++y) {
      const auto* e = eroded.ptr<std::uint8_t>(y);
      for (int x = 0; x < W; ++x)
        if (e[x] == 0) r.fused.at(x, y) = 0;
    }
  }
  r.thinned = guo_hall_thinning(r.fused);
  return r;
}

}  // namespace lithoscan::processing::traces
