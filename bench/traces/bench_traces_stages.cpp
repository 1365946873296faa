// SPDX-License-Identifier: GPL-3.0-or-later
// bench_traces_stages: the two stages that dominate trace extraction at 4096 x 4096, timed beside their
// OpenCV ximgproc peers in the same run: our rolling guidance filter (Gaussian start, separable joint
// bilateral) against cv::ximgproc::rollingGuidanceFilter (bilateral start, full 2D joint bilateral), and
// our border-list Guo-Hall thinning against cv::ximgproc::thinning(THINNING_GUOHALL) (which must give the
// same pixels; the unit tests check that).
//
//   bench_traces_stages --benchmark_filter=Rgf --benchmark_min_time=1
#include <random>

#include <benchmark/benchmark.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/ximgproc.hpp>

#include "lithoscan/processing/traces/stages.hpp"

namespace tr = lithoscan::processing::traces;

namespace {

// A piecewise-constant 3-channel image (random half-planes) with noise, in [0, 1]: like a normal map.
tr::ImageF synthetic(int n, std::uint32_t seed) {
  tr::ImageF img(n, n, 3);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::normal_distribution<float> noise(0.0f, 0.03f);
  struct Cut {
    float a, b, c;
    float col[3];
  };
  std::vector<Cut> cuts(12);
  for (auto& k : cuts) {
    const float t = 6.2831853f * u(rng);
    k = {std::cos(t), std::sin(t), n * (0.2f + 0.6f * u(rng)), {u(rng) * 0.3f, u(rng) * 0.3f, u(rng) * 0.3f}};
  }
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x)
      for (int c = 0; c < 3; ++c) {
        float v = 0.3f;
        for (const auto& k : cuts)
          if (k.a * x + k.b * y > k.c) v += k.col[c];
        img.at(x, y, c) = std::clamp(v + noise(rng), 0.0f, 1.0f);
      }
  return img;
}

// Edge-like binary image: thick random lines (3-9 px), a few percent of the pixels set.
tr::Mask lines(int n, std::uint32_t seed) {
  cv::Mat m(n, n, CV_8UC1, cv::Scalar(0));
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> p(0, n - 1), w(3, 9);
  for (int i = 0; i < n / 16; ++i) cv::line(m, {p(rng), p(rng)}, {p(rng), p(rng)}, cv::Scalar(255), w(rng));
  tr::Mask out(n, n, 1, 0);
  std::memcpy(out.data.data(), m.data, out.data.size());
  return out;
}

void BM_RgfOurs(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const tr::ImageF img = synthetic(n, 1);
  const tr::Mask mask(n, n, 1, 1);
  tr::RgfParams p;  // sigma_s 5, sigma_r 0.05, 10 iterations
  for (auto _ : state) benchmark::DoNotOptimize(tr::rolling_guidance_filter(img, mask, p).data.data());
  state.counters["Mpx/s"] = benchmark::Counter(static_cast<double>(n) * n * 1e-6, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_RgfXimgproc(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const tr::ImageF img = synthetic(n, 1);
  std::vector<cv::Mat> planes;
  for (int c = 0; c < 3; ++c) planes.emplace_back(n, n, CV_32F, const_cast<float*>(img.plane(c)));
  cv::Mat src, dst;
  cv::merge(planes, src);
  // The same sigmas and iterations; d = -1 lets OpenCV pick its radius (1.5 sigma_s).
  for (auto _ : state) {
    cv::ximgproc::rollingGuidanceFilter(src, dst, -1, 0.05, 5.0, 10);
    benchmark::DoNotOptimize(dst.data);
  }
  state.counters["Mpx/s"] = benchmark::Counter(static_cast<double>(n) * n * 1e-6, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_ThinningOurs(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const tr::Mask m = lines(n, 2);
  for (auto _ : state) benchmark::DoNotOptimize(tr::guo_hall_thinning(m).data.data());
}

void BM_ThinningXimgproc(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  tr::Mask m = lines(n, 2);
  const cv::Mat src(n, n, CV_8UC1, m.data.data());
  cv::Mat dst;
  for (auto _ : state) {
    cv::ximgproc::thinning(src, dst, cv::ximgproc::THINNING_GUOHALL);
    benchmark::DoNotOptimize(dst.data);
  }
}

}  // namespace

BENCHMARK(BM_RgfOurs)->Arg(1024)->Arg(4096)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_RgfXimgproc)->Arg(1024)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_ThinningOurs)->Arg(1024)->Arg(4096)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_ThinningXimgproc)->Arg(1024)->Arg(4096)->Unit(benchmark::kMillisecond)->UseRealTime();

BENCHMARK_MAIN();
