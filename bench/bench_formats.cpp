// SPDX-License-Identifier: GPL-3.0-or-later
// Point cloud readers from the page cache: LAS read (LasReader chunks into LasPoints, and read_las to
// a PointCloud) on a generated 4 M-point format 3 file; LAZ decode of the LAZ files in
// ../shared/data/real/las when present. Figures: points per second (items_per_second, CPU time).
// The CLI's heavy commands run with glibc.malloc.hugetlb=1 (core/huge_pages.hpp); read_las to a
// PointCloud first-touches ~80 bytes a point, so run it the same way to compare:
//   GLIBC_TUNABLES=glibc.malloc.hugetlb=1 build/release/bench/bench_formats
// OME-Zarr: OmeZarrWriter (slices in, 2x pyramid computed, chunks compressed, written atomically,
// metadata grown per z-row) against a minimal loop that compresses the same chunks (the pyramid's
// included, made beforehand) with the same blosc settings and writes them one after another to plain
// files. Figure: level-0 bytes per second. Files go to $TMPDIR (the writer without fdatasync, like the
// loop; /sync:1 adds the writer's fdatasync of every chunk):
//   build/release/bench/bench_formats --benchmark_filter='Zarr' --benchmark_repetitions=5
#include <benchmark/benchmark.h>
#include <blosc.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <random>

#include <fmt/format.h>

#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ome_zarr.hpp"

namespace {

using namespace lithoscan;
using namespace lithoscan::formats;

const std::filesystem::path& las_file() {
  static const std::filesystem::path file = [] {
    const auto f = std::filesystem::temp_directory_path() / "lithoscan-bench-formats.las";
    PointCloud c;
    constexpr std::size_t n = 4'000'000;
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(0.0, 100.0);
    c.points.resize(n);
    c.colors.resize(n);
    c.intensity.resize(n);
    auto& cls = c.scalars["classification"];
    auto& gps = c.scalars["gps_time"];
    cls.resize(n), gps.resize(n);
    for (std::size_t k = 0; k < n; ++k) {
      c.points[k] = {650000.0 + u(rng), 5100000.0 + u(rng), 400.0 + u(rng) / 10};
      c.colors[k] = {static_cast<std::uint8_t>(k), 100, 200};
      c.intensity[k] = static_cast<float>(k % 4000);
      cls[k] = static_cast<float>(k % 8);
      gps[k] = static_cast<float>(k) * 1e-5f;
    }
    LasWriteOptions o;
    o.scale = 0.001;
    if (!write_las(f, c, o)) std::abort();
    return f;
  }();
  return file;
}

void BM_LasReadRecords(benchmark::State& state) {
  const auto& f = las_file();
  std::uint64_t points = 0;
  LasPoints chunk;
  for (auto _ : state) {
    auto r = LasReader::open(f);
    if (!r) std::abort();
    while (true) {
      auto n = r->read(chunk, 1 << 16);
      if (!n || *n == 0) break;
      points += *n;
    }
    benchmark::DoNotOptimize(chunk.x.data());
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(points));
}
BENCHMARK(BM_LasReadRecords)->Unit(benchmark::kMillisecond);

void BM_LasReadToCloud(benchmark::State& state) {
  const auto& f = las_file();
  std::uint64_t points = 0;
  for (auto _ : state) {
    auto r = read_las(f);
    if (!r) std::abort();
    points += r->cloud.size();
    benchmark::DoNotOptimize(r->cloud.points.data());
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(points));
}
BENCHMARK(BM_LasReadToCloud)->Unit(benchmark::kMillisecond);

void BM_LazDecode(benchmark::State& state, const char* name) {
  const auto f = std::filesystem::path(LITHOSCAN_SOURCE_DIR) / "../shared/data/real/las" / name;
  if (!std::filesystem::exists(f)) {
    state.SkipWithError("../shared/data/real/las is absent");
    return;
  }
  std::uint64_t points = 0;
  LasPoints chunk;
  for (auto _ : state) {
    auto r = LasReader::open(f);
    if (!r) {
      state.SkipWithError(r.error().message.c_str());
      return;
    }
    while (true) {
      auto n = r->read(chunk, 1 << 16);
      if (!n) {
        state.SkipWithError(n.error().message.c_str());
        return;
      }
      if (*n == 0) break;
      points += *n;
    }
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(points));
}
BENCHMARK_CAPTURE(BM_LazDecode, autzen_trim_format3, "autzen_trim.laz")->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_LazDecode, simple_format3, "simple.laz")->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_LazDecode, simple_copc_format7, "simple.copc.laz")->Unit(benchmark::kMillisecond);

}  // namespace

namespace {

using namespace lithoscan;
using namespace lithoscan::formats;

// A 512 x 512 x 48 stack of three uint16 channels: smooth structure plus detector-like noise.
constexpr std::uint32_t kZW = 512, kZH = 512, kZSlices = 48, kZChannels = 3, kZChunkZ = 16, kZChunkXY = 256;

OmeMetadata zarr_meta() {
  OmeMetadata m;
  m.width = kZW;
  m.height = kZH;
  m.pixel_type = PixelType::u16;
  m.significant_bits = 12;
  for (std::uint32_t c = 0; c < kZChannels; ++c) m.channels.push_back({fmt::format("c{}", c), std::nullopt});
  return m;
}

const std::vector<FrameSet>& zarr_slices() {
  static const std::vector<FrameSet> slices = [] {
    std::vector<FrameSet> out;
    std::mt19937 rng(3);
    std::normal_distribution<double> noise(0.0, 12.0);
    for (std::uint32_t z = 0; z < kZSlices; ++z) {
      FrameSet set;
      for (std::uint32_t c = 0; c < kZChannels; ++c) {
        auto f = Frame::allocate(kZW, kZH, PixelType::u16);
        auto px = f.mutable_pixels16();
        for (std::uint32_t y = 0; y < kZH; ++y) {
          for (std::uint32_t x = 0; x < kZW; ++x) {
            const double v = 1500.0 + 900.0 * std::sin(x * 0.031 + z * 0.2 + c) * std::cos(y * 0.023) + noise(rng);
            px[std::size_t{y} * kZW + x] = static_cast<std::uint16_t>(std::clamp(v, 0.0, 4095.0));
          }
        }
        set.push_back(std::move(f));
      }
      out.push_back(std::move(set));
    }
    return out;
  }();
  return slices;
}

std::filesystem::path zarr_bench_dir(const char* name) {
  return std::filesystem::temp_directory_path() / fmt::format("lithoscan-bench-{}-{}", name, ::getpid());
}

void BM_OmeZarrWriter(benchmark::State& state) {
  const auto& slices = zarr_slices();
  const auto dir = zarr_bench_dir("zarr-writer");
  OmeZarrOptions o;
  o.codec = ZarrCodec::blosc_zstd;
  o.level = 3;
  o.chunk_z = kZChunkZ;
  o.chunk_xy = kZChunkXY;
  o.sync = state.range(0) != 0;
  std::uint32_t levels = 0;
  for (auto _ : state) {
    state.PauseTiming();
    std::filesystem::remove_all(dir);
    state.ResumeTiming();
    auto w = OmeZarrWriter::create(dir / "s.ome.zarr", zarr_meta(), kZSlices, o);
    if (!w) std::abort();
    for (const auto& s : slices) {
      if (!w->append_slice(s)) std::abort();
    }
    if (!w->finish()) std::abort();
    levels = w->levels();
  }
  std::filesystem::remove_all(dir);
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * kZW * kZH * 2 * kZChannels * kZSlices);
  state.counters["levels"] = levels;
}
BENCHMARK(BM_OmeZarrWriter)->ArgName("sync")->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// The same chunks made beforehand (level 0 and the 2 x 2 means of levels 1..3, chunk_z x 256 x 256,
// the last z-row padded), then only compression and sequential writes are timed.
void BM_ZarrMinimalLoop(benchmark::State& state) {
  const auto& slices = zarr_slices();
  std::vector<std::vector<std::uint16_t>> chunks;
  {
    std::vector<std::vector<std::vector<std::uint16_t>>> planes(kZChannels);  // [c][z] level-k plane
    std::uint32_t w = kZW, h = kZH;
    for (std::uint32_t c = 0; c < kZChannels; ++c) {
      for (const auto& s : slices) planes[c].emplace_back(s[c].pixels16().begin(), s[c].pixels16().end());
    }
    for (int k = 0; k < 4; ++k) {
      const std::uint32_t cw = std::min(kZChunkXY, w), ch = std::min(kZChunkXY, h);
      for (std::uint32_t c = 0; c < kZChannels; ++c) {
        for (std::uint32_t z0 = 0; z0 < kZSlices; z0 += kZChunkZ) {
          for (std::uint32_t y0 = 0; y0 < h; y0 += ch) {
            for (std::uint32_t x0 = 0; x0 < w; x0 += cw) {
              std::vector<std::uint16_t> t(std::size_t{kZChunkZ} * ch * cw, 0);
              for (std::uint32_t z = z0; z < std::min(kZSlices, z0 + kZChunkZ); ++z) {
                for (std::uint32_t y = 0; y < ch && y0 + y < h; ++y) {
                  for (std::uint32_t x = 0; x < cw && x0 + x < w; ++x) {
                    t[(std::size_t{z - z0} * ch + y) * cw + x] = planes[c][z][std::size_t{y0 + y} * w + x0 + x];
                  }
                }
              }
              chunks.push_back(std::move(t));
            }
          }
        }
      }
      if (k == 3) break;
      const std::uint32_t w2 = (w + 1) / 2, h2 = (h + 1) / 2;
      for (auto& per_c : planes) {
        for (auto& p : per_c) {
          std::vector<std::uint16_t> q(std::size_t{w2} * h2);
          for (std::uint32_t y = 0; y < h2; ++y) {
            for (std::uint32_t x = 0; x < w2; ++x) {
              const std::size_t i = std::size_t{2 * y} * w + 2 * x;
              q[std::size_t{y} * w2 + x] = static_cast<std::uint16_t>((p[i] + p[i + 1] + p[i + w] + p[i + w + 1] + 2U) / 4U);
            }
          }
          p = std::move(q);
        }
      }
      w = w2;
      h = h2;
    }
  }
  const auto dir = zarr_bench_dir("zarr-loop");
  std::vector<std::uint8_t> out;
  for (auto _ : state) {
    state.PauseTiming();
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    state.ResumeTiming();
    std::size_t n = 0;
    for (const auto& t : chunks) {
      const std::size_t raw = t.size() * 2;
      out.resize(raw + BLOSC_MAX_OVERHEAD);
      const int r = blosc_compress_ctx(3, BLOSC_SHUFFLE, 2, raw, t.data(), out.data(), out.size(), "zstd", 0, 1);
      if (r <= 0) std::abort();
      const auto file = dir / std::to_string(n++);
      const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (fd < 0 || ::write(fd, out.data(), static_cast<std::size_t>(r)) != r || ::close(fd) != 0) std::abort();
    }
  }
  std::filesystem::remove_all(dir);
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * kZW * kZH * 2 * kZChannels * kZSlices);
  state.counters["chunks"] = static_cast<double>(chunks.size());
}
BENCHMARK(BM_ZarrMinimalLoop)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
