// SPDX-License-Identifier: GPL-3.0-or-later
// The image stages of trace extraction (processing/traces, no CGAL): each against a slow, obviously
// correct reference or a case whose answer is known by construction, and the two OpenCV ximgproc peers
// on the points where the paper and OpenCV meet or part.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/ximgproc.hpp>

#include "lithoscan/processing/traces/stages.hpp"

using namespace lithoscan;
using namespace lithoscan::processing::traces;

namespace {

// Random half-planes of colour plus Gaussian noise, in [0, 1]: a small normal or texture map.
ImageF piecewise(int w, int h, int channels, std::uint32_t seed, float noise_sigma) {
  ImageF img(w, h, channels);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::normal_distribution<float> n(0.0f, noise_sigma);
  struct Cut {
    float a, b, c, col[3];
  };
  std::vector<Cut> cuts(5);
  for (auto& k : cuts) {
    const float t = 6.2831853f * u(rng);
    k = {std::cos(t), std::sin(t), (0.3f + 0.4f * u(rng)) * static_cast<float>(std::min(w, h)), {0.25f * u(rng), 0.25f * u(rng), 0.25f * u(rng)}};
  }
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < channels; ++c) {
        float v = 0.2f;
        for (const auto& k : cuts)
          if (k.a * static_cast<float>(x) + k.b * static_cast<float>(y) > k.c) v += k.col[c];
        img.at(x, y, c) = std::clamp(v + n(rng), 0.0f, 1.0f);
      }
  return img;
}

Mask from_cv(const cv::Mat& m) {
  Mask out(m.cols, m.rows, 1, 0);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x) out.at(x, y) = m.at<std::uint8_t>(y, x);
  return out;
}

cv::Mat plane_mat(const ImageF& img, int c) { return cv::Mat(img.height, img.width, CV_32F, const_cast<float*>(img.plane(c))).clone(); }

}  // namespace

// ----------------------------------------------------------------------------- rolling guidance filter

TEST(RollingGuidanceFilter, TheGaussianStepIsANormalisedGaussian) {
  const ImageF img = piecewise(40, 32, 3, 1, 0.05f);
  const Mask all(40, 32, 1, 1);
  const double sigma = 2.5;
  const int r = 5;
  const ImageF g = gaussian_masked(img, all, sigma, r);
  for (int y = 0; y < img.height; ++y) {
    for (int x = 0; x < img.width; ++x) {
      for (int c = 0; c < 3; ++c) {
        double s = 0, w = 0;
        for (int j = -r; j <= r; ++j)
          for (int i = -r; i <= r; ++i) {
            const int xx = x + i, yy = y + j;
            if (xx < 0 || yy < 0 || xx >= img.width || yy >= img.height) continue;
            const double k = std::exp(-(i * i + j * j) / (2 * sigma * sigma));
            s += k * static_cast<double>(img.at(xx, yy, c));
            w += k;
          }
        ASSERT_NEAR(g.at(x, y, c), s / w, 2e-5) << x << "," << y;
      }
    }
  }
}

TEST(RollingGuidanceFilter, TheSeparableJointBilateralStaysCloseToTheFull2DFilter) {
  const ImageF img = piecewise(64, 48, 3, 2, 0.04f);
  const Mask all(64, 48, 1, 1);
  const ImageF guide = gaussian_masked(img, all, 3.0, 6);
  const ImageF fast = joint_bilateral_separable(img, guide, all, 3.0, 0.1, 6);
  const ImageF slow = joint_bilateral_reference(img, guide, all, 3.0, 0.1, 6);
  double sum = 0, worst = 0;
  for (std::size_t i = 0; i < fast.data.size(); ++i) {
    const double d = std::abs(fast.data[i] - slow.data[i]);
    sum += d;
    worst = std::max(worst, d);
  }
  // The separable form is an approximation (Pham & van Vliet 2005): the same filter in flat regions and
  // along axis-aligned edges, a few percent of the contrast off at corners.
  EXPECT_LT(sum / static_cast<double>(fast.data.size()), 0.004);
  EXPECT_LT(worst, 0.06);
  // Without range weights both are the same Gaussian.
  const ImageF fg = joint_bilateral_separable(img, guide, all, 3.0, std::numeric_limits<double>::infinity(), 6);
  const ImageF sg = joint_bilateral_reference(img, guide, all, 3.0, 0.0, 6);
  for (std::size_t i = 0; i < fg.data.size(); ++i) ASSERT_NEAR(fg.data[i], sg.data[i], 2e-5);
}

TEST(RollingGuidanceFilter, PixelsOutsideTheMaskCarryNoWeightAndStayZero) {
  ImageF a = piecewise(48, 40, 3, 3, 0.03f);
  Mask m(48, 40, 1, 1);
  for (int y = 0; y < 40; ++y)
    for (int x = 30; x < 48; ++x) m.at(x, y) = 0;
  ImageF b = a;
  for (int y = 0; y < 40; ++y)
    for (int x = 30; x < 48; ++x)
      for (int c = 0; c < 3; ++c) b.at(x, y, c) = 1.0f - a.at(x, y, c);  // change what the mask hides
  const RgfParams p{3.0, 0.05, 4, 2.0};
  const ImageF fa = rolling_guidance_filter(a, m, p), fb = rolling_guidance_filter(b, m, p);
  for (int y = 0; y < 40; ++y)
    for (int x = 0; x < 48; ++x)
      for (int c = 0; c < 3; ++c) {
        if (x < 30) ASSERT_FLOAT_EQ(fa.at(x, y, c), fb.at(x, y, c));
        else ASSERT_EQ(fa.at(x, y, c), 0.0f);
      }
}

TEST(RollingGuidanceFilter, RemovesSmallStructuresAndKeepsTheLargeEdgeSharp) {
  // A step from 0.2 to 0.8 at x = 40, with 2 x 2 specks of +0.25 scattered on both sides.
  const int W = 80, H = 60;
  ImageF img(W, H, 1);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) img.at(x, y) = x < 40 ? 0.2f : 0.8f;
  std::vector<std::pair<int, int>> specks{{10, 10}, {20, 30}, {12, 45}, {55, 12}, {65, 35}, {60, 50}};
  for (auto [sx, sy] : specks)
    for (int j = 0; j < 2; ++j)
      for (int i = 0; i < 2; ++i) img.at(sx + i, sy + j) = img.at(sx + i, sy + j) + (sx < 40 ? 0.25f : -0.25f);
  const Mask all(W, H, 1, 1);
  const ImageF out = rolling_guidance_filter(img, all, RgfParams{});
  for (auto [sx, sy] : specks) {
    const float base = sx < 40 ? 0.2f : 0.8f;
    EXPECT_LT(std::abs(out.at(sx, sy) - base), 0.25f * 0.2f) << "speck at " << sx << "," << sy;  // below 20 % of its contrast
  }
  // The step: from 10 % to 90 % of the way within 3 pixels in the middle row.
  const int y = 25;
  int first = -1, last = -1;
  for (int x = 0; x < W; ++x) {
    const float t = (out.at(x, y) - 0.2f) / 0.6f;
    if (first < 0 && t > 0.1f) first = x;
    if (t < 0.9f) last = x;
  }
  EXPECT_LE(last - first + 1, 3) << "10 % at " << first << ", 90 % after " << last;
  // A plain Gaussian of the same sigma blurs it over many more pixels.
  const ImageF g = gaussian_masked(img, all, 5.0, 10);
  int gfirst = -1, glast = -1;
  for (int x = 0; x < W; ++x) {
    const float t = (g.at(x, y) - 0.2f) / 0.6f;
    if (gfirst < 0 && t > 0.1f) gfirst = x;
    if (t < 0.9f) glast = x;
  }
  EXPECT_GE(glast - gfirst + 1, 10);
}

TEST(RollingGuidanceFilter, OpenCvsVersionStartsWithABilateralWhereThePaperStartsWithAGaussian) {
  // With one iteration, cv::ximgproc::rollingGuidanceFilter is a joint bilateral guided by the input
  // itself (a bilateral filter); the paper's first step (ours) is a Gaussian.
  const ImageF img = piecewise(64, 64, 1, 4, 0.03f);
  const cv::Mat src = plane_mat(img, 0);
  cv::Mat rgf1, bilateral, gauss;
  cv::ximgproc::rollingGuidanceFilter(src, rgf1, 9, 0.05, 3.0, 1);
  cv::ximgproc::jointBilateralFilter(src, src, bilateral, 9, 0.05, 3.0);
  cv::GaussianBlur(src, gauss, cv::Size(9, 9), 3.0, 3.0, cv::BORDER_REFLECT_101);
  EXPECT_LT(cv::norm(rgf1, bilateral, cv::NORM_INF), 1e-5);
  EXPECT_GT(cv::norm(rgf1, gauss, cv::NORM_INF), 0.05);
  const Mask all(64, 64, 1, 1);
  const ImageF ours = rolling_guidance_filter(img, all, RgfParams{3.0, 0.05, 1, 4.0 / 3.0});
  cv::Mat ours_mat = plane_mat(ours, 0);
  // Ours after one iteration is the Gaussian (edges differ: OpenCV reflects, we renormalise).
  const cv::Rect inner(8, 8, 48, 48);
  EXPECT_LT(cv::norm(ours_mat(inner), gauss(inner), cv::NORM_INF), 2e-4);
}

// ----------------------------------------------------------------------------- thinning

TEST(GuoHallThinning, GivesTheSamePixelsAsXimgproc) {
  std::mt19937 rng(5);
  for (int trial = 0; trial < 24; ++trial) {
    const int w = 40 + static_cast<int>(rng() % 120), h = 30 + static_cast<int>(rng() % 90);
    cv::Mat m(h, w, CV_8UC1, cv::Scalar(0));
    std::uniform_int_distribution<int> px(-5, w + 5), py(-5, h + 5), th(1, 9), kind(0, 2);
    for (int k = 0; k < 12; ++k) {
      switch (kind(rng)) {
        case 0: cv::line(m, {px(rng), py(rng)}, {px(rng), py(rng)}, cv::Scalar(255), th(rng)); break;
        case 1: cv::circle(m, {px(rng), py(rng)}, th(rng) * 2, cv::Scalar(255), -1); break;
        default: cv::rectangle(m, cv::Rect(px(rng), py(rng), th(rng) * 3, th(rng) * 2), cv::Scalar(255), -1); break;
      }
    }
    cv::Mat ref;
    cv::ximgproc::thinning(m, ref, cv::ximgproc::THINNING_GUOHALL);
    const Mask ours = guo_hall_thinning(from_cv(m));
    const Mask expect = from_cv(ref);
    std::size_t differ = 0;
    for (std::size_t i = 0; i < ours.data.size(); ++i) differ += ours.data[i] != expect.data[i];
    ASSERT_EQ(differ, 0u) << "trial " << trial << " (" << w << " x " << h << ")";
  }
}

TEST(GuoHallThinning, LeavesOnePixelAcrossAThickBar) {
  Mask m(60, 30, 1, 0);
  for (int y = 10; y < 17; ++y)
    for (int x = 5; x < 55; ++x) m.at(x, y) = 255;
  const Mask t = guo_hall_thinning(m);
  for (int x = 10; x < 50; ++x) {
    int n = 0;
    for (int y = 0; y < 30; ++y) n += t.at(x, y) != 0;
    EXPECT_EQ(n, 1) << "column " << x;
  }
}

// ----------------------------------------------------------------------------- chains and fusion

namespace {
Mask draw(int w, int h, const std::vector<Pixel>& pixels) {
  Mask m(w, h, 1, 0);
  for (const auto& p : pixels) m.at(p[0], p[1]) = 255;
  return m;
}
}  // namespace

TEST(LinkChains, AStraightLineIsOneChainInOrder) {
  std::vector<Pixel> line;
  for (int x = 3; x < 40; ++x) line.push_back({x, 7});
  const auto chains = link_chains(draw(50, 15, line));
  ASSERT_EQ(chains.size(), 1u);
  ASSERT_EQ(chains[0].size(), line.size());
  const bool forward = chains[0].front() == line.front();
  for (std::size_t i = 0; i < line.size(); ++i) EXPECT_EQ(chains[0][forward ? i : line.size() - 1 - i], line[i]);
}

TEST(LinkChains, AStaircaseIsOneChainNotAChainOfJunctions) {
  std::vector<Pixel> stairs;
  for (int k = 0; k < 15; ++k) {
    stairs.push_back({2 + 2 * k, 2 + k});
    stairs.push_back({3 + 2 * k, 2 + k});
  }
  const auto chains = link_chains(draw(40, 20, stairs));
  ASSERT_EQ(chains.size(), 1u);
  EXPECT_EQ(chains[0].size(), stairs.size());
}

TEST(LinkChains, ACrossingJoinsTheStraightContinuationsAndASpurIsPruned) {
  std::vector<Pixel> px;
  for (int x = 2; x <= 40; ++x) px.push_back({x, 20});
  for (int y = 2; y <= 38; ++y)
    if (y != 20) px.push_back({21, y});
  for (int k = 1; k <= 3; ++k) px.push_back({10, 20 - k});  // a 3-pixel spur on the horizontal line
  const auto chains = link_chains(draw(45, 45, px));
  ASSERT_EQ(chains.size(), 2u);
  std::vector<std::size_t> sizes{chains[0].size(), chains[1].size()};
  std::sort(sizes.begin(), sizes.end());
  EXPECT_EQ(sizes[0], 37u);  // vertical, through the crossing pixel
  EXPECT_EQ(sizes[1], 39u);  // horizontal, without the spur
}

TEST(LinkChains, AClosedLoopIsOneChainThatEndsWhereItStarts) {
  std::vector<Pixel> px;
  for (int x = 5; x <= 25; ++x) px.push_back({x, 5}), px.push_back({x, 15});
  for (int y = 6; y <= 14; ++y) px.push_back({5, y}), px.push_back({25, y});
  const auto chains = link_chains(draw(30, 20, px));
  ASSERT_EQ(chains.size(), 1u);
  EXPECT_EQ(chains[0].front(), chains[0].back());
  EXPECT_EQ(chains[0].size(), px.size() + 1);
}

TEST(Fusion, DropsATextureChainThatRunsAlongANormalChainAndKeepsOneThatCrossesIt) {
  Chain normal, along, across, half;
  for (int x = 10; x < 90; ++x) normal.push_back({x, 50});
  for (int x = 12; x < 80; ++x) along.push_back({x, 52});  // 2 px off: next to it with radius 2
  for (int y = 10; y < 90; ++y) across.push_back({40, y});
  for (int x = 52; x < 132; ++x) half.push_back({x, 49});  // x 52..91: 40 of 80 pixels beside the normal chain
  const auto r = fuse({normal}, {along, across, half}, 140, 100, 0.5, 2);
  ASSERT_EQ(r.normal.size(), 1u);
  ASSERT_EQ(r.texture_dropped.size(), 1u);
  EXPECT_EQ(r.texture_dropped[0], along);
  ASSERT_EQ(r.texture_kept.size(), 2u);  // a share of exactly 0.5 is not "more than" 0.5
  const auto strict = fuse({normal}, {half}, 140, 100, 0.49, 2);
  EXPECT_EQ(strict.texture_dropped.size(), 1u);
}

// ----------------------------------------------------------------------------- gradients and maps

TEST(Gradients, GreyIsEquationOne) {
  ImageF rgb(2, 1, 3);
  rgb.at(0, 0, 0) = 255, rgb.at(0, 0, 1) = 0, rgb.at(0, 0, 2) = 0;
  rgb.at(1, 0, 0) = 10, rgb.at(1, 0, 1) = 20, rgb.at(1, 0, 2) = 30;
  const ImageF g = grey_eq1(rgb);
  EXPECT_FLOAT_EQ(g.at(0, 0), 255.0f * 30 / 100);
  EXPECT_FLOAT_EQ(g.at(1, 0), (10.0f * 30 + 20.0f * 59 + 30.0f * 11) / 100);
}

TEST(Gradients, SobelIsEquationsTwoAndThree) {
  ImageF img(5, 5, 1);
  std::mt19937 rng(6);
  for (auto& v : img.data) v = static_cast<float>(rng() % 256);
  const Mask all(5, 5, 1, 1);
  const Gradient g = sobel(img, all);
  for (int y = 1; y < 4; ++y)
    for (int x = 1; x < 4; ++x) {
      const float a = img.at(x - 1, y - 1), b = img.at(x, y - 1), c = img.at(x + 1, y - 1), d = img.at(x - 1, y), f = img.at(x + 1, y);
      const float gg = img.at(x - 1, y + 1), h = img.at(x, y + 1), i = img.at(x + 1, y + 1);
      EXPECT_FLOAT_EQ(g.gx.at(x, y), c - a + 2 * f - 2 * d + i - gg);
      EXPECT_FLOAT_EQ(g.gy.at(x, y), a - gg + 2 * b - 2 * h + c - i);
    }
  EXPECT_EQ(g.gx.at(0, 2), 0.0f);  // the window leaves the image
}

namespace {
ImageF two_normals(int w, int h, const Eigen::Vector3f& a, const Eigen::Vector3f& b, const std::function<bool(int, int)>& side) {
  ImageF n(w, h, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const Eigen::Vector3f v = side(x, y) ? b : a;
      for (int c = 0; c < 3; ++c) n.at(x, y, c) = v[c];
    }
  return n;
}
}  // namespace

TEST(Gradients, TheNormalAngleGradientOfASharpCreaseIsFourTimesItsAngle) {
  const float t = 40.0f * static_cast<float>(std::numbers::pi) / 180.0f;
  const Eigen::Vector3f a(0, 0, 1), b(std::sin(t), 0, std::cos(t));
  const ImageF n = two_normals(20, 12, a, b, [](int x, int) { return x >= 10; });
  const Gradient g = normal_angle_gradient(n, Mask(20, 12, 1, 1));
  EXPECT_NEAR(g.gx.at(9, 5), 160.0f, 1e-2f);   // theta_ac + 2 theta_df + theta_ig, eq. 5
  EXPECT_NEAR(g.gx.at(10, 5), 160.0f, 1e-2f);
  EXPECT_NEAR(g.gx.at(5, 5), 0.0f, 1e-2f);
  EXPECT_NEAR(g.gy.at(9, 5), 0.0f, 1e-2f);     // eq. 6: no change along y
}

TEST(Gradients, TheNormalAngleGradientTellsTheTwoDiagonalsApart) {
  const Eigen::Vector3f a(0, 0, 1), b(0.6f, 0, 0.8f);
  const ImageF main_diag = two_normals(30, 30, a, b, [](int x, int y) { return x > y; });
  const ImageF anti_diag = two_normals(30, 30, a, b, [](int x, int y) { return x + y > 29; });
  const Mask all(30, 30, 1, 1);
  const Gradient gm = normal_angle_gradient(main_diag, all), ga = normal_angle_gradient(anti_diag, all);
  // Across x = y the change runs along (1, -1) (y down): opposite signs. Across x + y = 29: along (1, 1).
  EXPECT_GT(gm.gx.at(15, 15), 0.0f);
  EXPECT_LT(gm.gy.at(15, 15), 0.0f);
  EXPECT_GT(ga.gx.at(15, 14), 0.0f);
  EXPECT_GT(ga.gy.at(15, 14), 0.0f);
}

TEST(Maps, TheNormalMapIsRgbEqualsNPlusOneOverTwoTimes255) {
  ImageF n(3, 1, 3);
  const Eigen::Vector3f v[3] = {{0, 1, 0}, {1, 0, 0}, Eigen::Vector3f(0.3f, -0.5f, 0.81f).normalized()};
  for (int x = 0; x < 3; ++x)
    for (int c = 0; c < 3; ++c) n.at(x, 0, c) = v[x][c];
  const auto rgb = encode_normal_map(n, Mask(3, 1, 1, 1));
  EXPECT_EQ(rgb.at(0, 0, 0), 128);  // the paper's example: (0, 1, 0) -> (128, 255, 128)
  EXPECT_EQ(rgb.at(0, 0, 1), 255);
  EXPECT_EQ(rgb.at(0, 0, 2), 128);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(2.0f * rgb.at(2, 0, c) / 255.0f - 1.0f, v[2][c], 1.0f / 255.0f);  // v = 2 rgb / 255 - 1
}

TEST(MsEdge, FindsAStepAtEveryScaleAndThinsItToOneLineOnTheStep) {
  const int W = 128, H = 96;
  ImageF grey(W, H, 1);
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0.0f, 2.0f);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) grey.at(x, y) = (x < 61 ? 60.0f : 160.0f) + noise(rng);
  MsEdgeParams p;
  p.border_px = 4;
  auto r = msedge(grey, Mask(W, H, 1, 1), EdgeSource::texture, p);
  ASSERT_TRUE(r) << r.error().describe();
  ASSERT_EQ(r->edge_pixels.size(), 3u);
  for (auto n : r->edge_pixels) EXPECT_GT(n, 0u);
  for (int y = 8; y < H - 8; ++y) {
    int n = 0, at = -1;
    for (int x = 0; x < W; ++x)
      if (r->thinned.at(x, y)) ++n, at = x;
    EXPECT_EQ(n, 1) << "row " << y;
    EXPECT_LE(std::abs(at - 60.5), 2.5) << "row " << y;
  }
}

TEST(MsEdge, RefusesScalesOutsideZeroToOneAndThresholdsTheWrongWayRound) {
  const ImageF grey(16, 16, 1);
  MsEdgeParams p;
  p.scales = {1.0, 2.0};
  EXPECT_EQ(msedge(grey, Mask(16, 16, 1, 1), EdgeSource::texture, p).error().code, Errc::invalid_argument);
  p.scales = {1.0};
  p.low = 80, p.high = 40;
  EXPECT_EQ(msedge(grey, Mask(16, 16, 1, 1), EdgeSource::texture, p).error().code, Errc::invalid_argument);
}

// ----------------------------------------------------------------------------- rasterisation

namespace {
// A flat grid of n x n vertices over [0, size]^2 (z = 0), UV = (x, y).
std::pair<WorkMesh, UvMap> flat_grid(int n, double size) {
  WorkMesh m;
  UvMap uv;
  uv.method = "planar";
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d p(size * i / (n - 1), size * j / (n - 1), 0.0);
      m.vertices.push_back(p);
      m.normals.emplace_back(0, 0, 1);
      m.colours.push_back(Rgb{static_cast<std::uint8_t>(10 * i), static_cast<std::uint8_t>(10 * j), 99});
      uv.uv.emplace_back(p.x(), p.y());
    }
  for (int j = 0; j + 1 < n; ++j)
    for (int i = 0; i + 1 < n; ++i) {
      const auto a = static_cast<std::uint32_t>(j * n + i);
      m.faces.push_back({a, a + 1, a + static_cast<std::uint32_t>(n) + 1});
      m.faces.push_back({a, a + static_cast<std::uint32_t>(n) + 1, a + static_cast<std::uint32_t>(n)});
    }
  return {m, uv};
}
}  // namespace

TEST(Raster, EveryPixelCentreIsDrawnOnceAndItsBarycentricsGiveItBack) {
  auto [mesh, uv] = flat_grid(9, 2.0);
  RasterParams p;
  p.image_size = 100;
  p.margin_px = 3;
  auto r = rasterize(mesh, uv, p);
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_EQ(r->overlap_pixels, 0u);
  EXPECT_EQ(r->width, 100);
  EXPECT_EQ(r->covered_pixels, 94u * 94u);  // everything inside the margin
  for (int y = 0; y < r->height; ++y)
    for (int x = 0; x < r->width; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * static_cast<std::size_t>(r->width) + static_cast<std::size_t>(x);
      const std::int32_t t = r->triangle[i];
      const bool inside = x >= 3 && y >= 3 && x < 97 && y < 97;
      ASSERT_EQ(t >= 0, inside) << x << "," << y;
      if (t < 0) continue;
      const auto& f = mesh.faces[static_cast<std::size_t>(t)];
      const double b1 = r->bary1[i], b2 = r->bary2[i];
      const Eigen::Vector2d back = (1 - b1 - b2) * uv.uv[f[0]] + b1 * uv.uv[f[1]] + b2 * uv.uv[f[2]];
      const Eigen::Vector2d centre = uv_to_pixel(*r, back);
      ASSERT_NEAR(centre.x(), x + 0.5, 1e-4);
      ASSERT_NEAR(centre.y(), y + 0.5, 1e-4);
    }
  // Colours are interpolated: red grows with x, green with v (up the image).
  EXPECT_LT(r->texture.at(10, 50, 0), r->texture.at(90, 50, 0));
  EXPECT_GT(r->texture.at(50, 10, 1), r->texture.at(50, 90, 1));
}

TEST(Raster, TrianglesOnTopOfEachOtherAreCountedAsOverlap) {
  auto [mesh, uv] = flat_grid(3, 1.0);
  const auto faces = mesh.faces;
  mesh.faces.insert(mesh.faces.end(), faces.begin(), faces.end());
  RasterParams p;
  p.image_size = 64;
  auto r = rasterize(mesh, uv, p);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->overlap_pixels, r->covered_pixels);
}

TEST(Raster, ThePlanKeepsTheAspectAndCountsTheBytesBeforeAnythingIsAllocated) {
  const auto s = plan_raster(Eigen::Vector2d(0, 0), Eigen::Vector2d(20, 10), RasterParams{4096, 4}, true);
  EXPECT_EQ(s.width, 4096);
  EXPECT_EQ(s.height, 2048 + 4);  // (4096 - 8) / 2 + 8
  EXPECT_GT(s.bytes, static_cast<std::uint64_t>(s.width) * s.height * 64);
}
