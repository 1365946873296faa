// SPDX-License-Identifier: GPL-3.0-or-later
// Per-slice cost of the confocal reconstruction (what consume() does while a scan runs): preprocessing,
// the z mean, adaptive segmentation, one marching-cubes slab, and the whole consume(), on 753 x 753
// slices of the simulated microscope (20x / 0.5, 488 nm, the default photon levels); and two pieces of
// the finish: preview.png's rasteriser on a marching-cubes gyroid of 4.7 M faces. Results go to
// BENCHMARKS.md; run with --benchmark_repetitions=5 --benchmark_report_aggregates_only=true.
#include <benchmark/benchmark.h>

#include <cmath>
#include <memory>

#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/image.hpp"
#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/processing/segment.hpp"
#include "lithoscan/simulators/confocal/imaging.hpp"
#include "lithoscan/simulators/confocal/phantom.hpp"

using namespace lithoscan;

namespace {

constexpr std::uint32_t kSide = 753;
constexpr double kPixel = 777.8174593052022 / 753.0;  // 20x, zoom 1 (hal/optics.hpp)

// Eight consecutive slices at 20 um depth, rendered once.
const std::vector<Frame>& slices() {
  static const std::vector<Frame> frames = [] {
    sim::PhantomParams pp;
    pp.size_um = {900.0, 900.0, 120.0};
    sim::RockPhantom phantom(pp);
    phantom.index_for_imaging(sim::kImagingPadding);
    std::vector<Frame> out;
    for (int z = 0; z < 8; ++z) {
      sim::ImagingParams ip;
      ip.width = ip.height = kSide;
      ip.pixel_x_um = ip.pixel_y_um = kPixel;
      ip.origin_um = {60.0, 60.0, 0.0};
      ip.z_um = 20.0 + z;
      ip.slice_index = 20 + z;
      ip.lateral_sigma_um = 0.2114;
      ip.axial_sigma_um = 1.3612;
      out.push_back(sim::render_slice(phantom, ip, {{sim::ChannelKind::fluorescence, "fluorescence", 0, 1.0, 0}}).front());
    }
    return out;
  }();
  return frames;
}

void BM_Preprocess(benchmark::State& state) {
  image::PreprocessParams p;
  p.mean_size = static_cast<int>(state.range(0));
  p.equalize = state.range(1) != 0;
  p.clahe = state.range(1) != 0;
  std::size_t i = 0;
  for (auto _ : state) benchmark::DoNotOptimize(image::preprocess(slices()[i++ % 8], p));
}
BENCHMARK(BM_Preprocess)->Args({1, 0})->Args({3, 0})->Args({3, 1})->ArgNames({"mean", "he_clahe"})->Unit(benchmark::kMillisecond);

void BM_ZMean(benchmark::State& state) {
  image::ZMean z(3);
  const auto f = image::to_float(slices()[0]);
  for (auto _ : state) benchmark::DoNotOptimize(z.push(f));
}
BENCHMARK(BM_ZMean)->Unit(benchmark::kMillisecond);

void BM_SegmentAdaptive(benchmark::State& state) {
  std::vector<image::FloatImage> in;
  for (const auto& f : slices()) in.push_back(image::to_float(f));
  image::Segmenter seg({});
  std::size_t i = 0;
  for (auto _ : state) benchmark::DoNotOptimize(seg.next(in[i++ % in.size()]));
}
BENCHMARK(BM_SegmentAdaptive)->Unit(benchmark::kMillisecond);

void BM_MarchingCubesSlab(benchmark::State& state) {
  std::vector<image::FloatImage> fields;
  image::Segmenter seg({});
  for (const auto& f : slices()) fields.push_back(seg.next(image::to_float(f)).field);
  mesh::StreamingMarchingCubes mc(kSide, kSide, {kPixel, kPixel, 1.0}, 0.5f);
  std::size_t i = 0;
  for (auto _ : state) {
    mc.add_slice(fields[i++ % fields.size()].pixels);
    if (mc.mesh().faces.size() > 20'000'000) {
      state.PauseTiming();
      mc = mesh::StreamingMarchingCubes(kSide, kSide, {kPixel, kPixel, 1.0}, 0.5f);
      state.ResumeTiming();
    }
  }
}
BENCHMARK(BM_MarchingCubesSlab)->Unit(benchmark::kMillisecond);

// The whole per-slice work of the default reconstruction (statistics, preprocessing, z mean,
// segmentation, marching cubes).
void BM_ConsumeSlice(benchmark::State& state) {
  confocal::ReconstructParams p;
  p.voxel = VoxelSize{kPixel, kPixel, 1.0};
  p.texture = false;
  auto rec = std::make_unique<confocal::StackReconstructor>(p);
  std::uint32_t i = 0;
  for (auto _ : state) {
    auto r = rec->consume(slices()[i % 8], i);
    if (!r) state.SkipWithError(r.error().message.c_str());
    ++i;
  }
}
BENCHMARK(BM_ConsumeSlice)->Unit(benchmark::kMillisecond);

// A mesh with the face size of a marching-cubes model (sub-voxel triangles) and many surfaces behind one
// another: the gyroid sin x cos y + sin y cos z + sin z cos x = 0 with a period of 24 voxels, 512 x 512 x 96.
const TriangleMesh& gyroid() {
  static const TriangleMesh m = [] {
    constexpr std::uint32_t kW = 512, kD = 96;
    std::vector<float> v(std::size_t{kW} * kW * kD);
    const double k = 2.0 * 3.14159265358979 / 24.0;
    for (std::uint32_t z = 0; z < kD; ++z) {
      for (std::uint32_t y = 0; y < kW; ++y) {
        for (std::uint32_t x = 0; x < kW; ++x) {
          v[(std::size_t{z} * kW + y) * kW + x] = static_cast<float>(std::sin(k * x) * std::cos(k * y) + std::sin(k * y) * std::cos(k * z) +
                                                                     std::sin(k * z) * std::cos(k * x));
        }
      }
    }
    return mesh::marching_cubes(v, kW, kW, kD, {kPixel, kPixel, 1.0}, 0.0f);
  }();
  return m;
}

void BM_RenderPreview(benchmark::State& state) {
  const auto& m = gyroid();
  for (auto _ : state) benchmark::DoNotOptimize(confocal::render_preview(m));
  state.counters["faces"] = static_cast<double>(m.faces.size());
}
BENCHMARK(BM_RenderPreview)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
