// SPDX-License-Identifier: GPL-3.0-or-later
// Per-slice cost of the confocal reconstruction (what consume() does while a scan runs): preprocessing,
// the z mean, adaptive segmentation, one marching-cubes slab, and the whole consume(), on 753 x 753
// slices of the simulated microscope (20x / 0.5, 488 nm, the default photon levels); and two pieces of
// the rest: the eq. 8 face kernel (one face, and four at once), and on a marching-cubes gyroid of 10 M
// faces the finish's topology pass and preview.png's rasteriser (both ways it draws). Results go to
// BENCHMARKS.md; run with --benchmark_repetitions=5 --benchmark_report_aggregates_only=true.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <random>

#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/image.hpp"
#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/processing/mesh.hpp"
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
  processing::image::PreprocessParams p;
  p.mean_size = static_cast<int>(state.range(0));
  p.equalize = state.range(1) != 0;
  p.clahe = state.range(1) != 0;
  std::size_t i = 0;
  for (auto _ : state) benchmark::DoNotOptimize(processing::image::preprocess(slices()[i++ % 8], p));
}
BENCHMARK(BM_Preprocess)->Args({1, 0})->Args({3, 0})->Args({3, 1})->ArgNames({"mean", "he_clahe"})->Unit(benchmark::kMillisecond);

void BM_ZMean(benchmark::State& state) {
  processing::image::ZMean z(3);
  const auto f = processing::image::to_float(slices()[0]);
  for (auto _ : state) benchmark::DoNotOptimize(z.push(f));
}
BENCHMARK(BM_ZMean)->Unit(benchmark::kMillisecond);

void BM_SegmentAdaptive(benchmark::State& state) {
  std::vector<processing::image::FloatImage> in;
  for (const auto& f : slices()) in.push_back(processing::image::to_float(f));
  processing::image::Segmenter seg({});
  std::size_t i = 0;
  for (auto _ : state) benchmark::DoNotOptimize(seg.next(in[i++ % in.size()]));
}
BENCHMARK(BM_SegmentAdaptive)->Unit(benchmark::kMillisecond);

void BM_MarchingCubesSlab(benchmark::State& state) {
  std::vector<processing::image::FloatImage> fields;
  processing::image::Segmenter seg({});
  for (const auto& f : slices()) fields.push_back(seg.next(processing::image::to_float(f)).field);
  processing::mesh::StreamingMarchingCubes mc(kSide, kSide, {kPixel, kPixel, 1.0}, 0.5f);
  std::size_t i = 0;
  for (auto _ : state) {
    mc.add_slice(fields[i++ % fields.size()].pixels);
    if (mc.mesh().faces.size() > 20'000'000) {
      state.PauseTiming();
      mc = processing::mesh::StreamingMarchingCubes(kSide, kSide, {kPixel, kPixel, 1.0}, 0.5f);
      state.ResumeTiming();
    }
  }
}
BENCHMARK(BM_MarchingCubesSlab)->Unit(benchmark::kMillisecond);

// The whole per-slice work of the default reconstruction (statistics, preprocessing, z mean,
// segmentation, marching cubes).
void BM_ConsumeSlice(benchmark::State& state) {
  processing::confocal::ReconstructParams p;
  p.voxel = VoxelSize{kPixel, kPixel, 1.0};
  p.texture = false;
  auto rec = std::make_unique<processing::confocal::StackReconstructor>(p);
  std::uint32_t i = 0;
  for (auto _ : state) {
    auto r = rec->consume(slices()[i % 8], i);
    if (!r) state.SkipWithError(r.error().message.c_str());
    ++i;
  }
}
BENCHMARK(BM_ConsumeSlice)->Unit(benchmark::kMillisecond);

// The terms of eq. 8 and their gradient for one face (what the optimiser's line search evaluates for each
// face of its region per trial step), through the entry points the tests use: face_energy (double), and
// face_energy8 (eight AVX2 lanes of float where the processor has them; it also packs the corners into
// lanes and back). Arg 0: one at a time, 1: eight at once. Faces near equilateral with a few slivers, as
// after marching cubes.
void BM_FaceEnergy(benchmark::State& state) {
  constexpr std::size_t kFaces = 4096;
  std::mt19937_64 rng(5);
  std::normal_distribution<double> jitter(0.0, 0.25);
  std::vector<std::array<Eigen::Vector3d, 3>> faces(kFaces);
  for (auto& f : faces) {
    f = {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(0.5, 0.866, 0)};
    for (auto& p : f) p += Eigen::Vector3d(jitter(rng), jitter(rng), jitter(rng));
  }
  const bool eight = state.range(0) != 0;
  std::array<Eigen::Vector3d, 3> g;
  std::array<std::array<Eigen::Vector3d, 3>, 8> g8;
  std::array<std::array<Eigen::Vector3d, 3>, 8> batch;
  for (auto _ : state) {
    double sum = 0;
    if (eight) {
      for (std::size_t i = 0; i < kFaces; i += 8) {
        std::copy(faces.begin() + static_cast<std::ptrdiff_t>(i), faces.begin() + static_cast<std::ptrdiff_t>(i + 8), batch.begin());
        const auto fe = processing::mesh::detail::face_energy8(batch, 0.43, 1.0, 1.0, 1.0, 1.0, &g8);
        sum += fe[0].angle + fe[7].angle + g8[3][2].x();
      }
    } else {
      for (const auto& f : faces) {
        const auto fe = processing::mesh::detail::face_energy(f[0], f[1], f[2], 0.43, 1.0, 1.0, 1.0, 1.0, &g);
        sum += fe.angle + g[2].x();
      }
    }
    benchmark::DoNotOptimize(sum);
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * kFaces));
  state.counters["vectorised"] = eight && processing::mesh::detail::faces8_vectorised() ? 1 : 0;
}
BENCHMARK(BM_FaceEnergy)->Arg(0)->Arg(1)->ArgName("eight")->Unit(benchmark::kMicrosecond);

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
    auto out = processing::mesh::marching_cubes(v, kW, kW, kD, {kPixel, kPixel, 1.0}, 0.0f);
    processing::mesh::compute_vertex_normals(out);  // as the reconstruction has them when it renders
    return out;
  }();
  return m;
}

// The connectivity the finish builds once (faces per vertex, edges and their face counts, boundary edges).
void BM_Topology(benchmark::State& state) {
  const auto& m = gyroid();
  for (auto _ : state) benchmark::DoNotOptimize(processing::mesh::Topology(m));
  state.counters["faces"] = static_cast<double>(m.faces.size());
}
BENCHMARK(BM_Topology)->Unit(benchmark::kMillisecond)->UseRealTime();

// Panels of 480 px (the default) and 320 px. render_preview draws a view's faces as their vertices when
// its mean edge is under 0.75 px on screen, and rasterises them otherwise; the counter `edge_px` is that
// mean for the top view (render_preview's scale: 94 % of the panel over the larger of the x and y spans).
void BM_RenderPreview(benchmark::State& state) {
  const auto& m = gyroid();
  const auto panel = static_cast<std::uint32_t>(state.range(0));
  for (auto _ : state) benchmark::DoNotOptimize(processing::confocal::render_preview(m, panel));
  Eigen::AlignedBox3d box;
  for (const auto& v : m.vertices) box.extend(v);
  double edge = 0.0;
  for (const auto& t : m.faces) edge += (m.vertices[t[1]] - m.vertices[t[0]]).norm();
  const Eigen::Vector3d span = box.sizes();
  state.counters["faces"] = static_cast<double>(m.faces.size());
  state.counters["edge_px"] = edge / static_cast<double>(m.faces.size()) * 0.94 * panel / std::max(span.x(), span.y());
}
BENCHMARK(BM_RenderPreview)->Arg(480)->Arg(320)->ArgName("panel")->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
