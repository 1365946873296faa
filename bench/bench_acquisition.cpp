// SPDX-License-Identifier: GPL-3.0-or-later
// Acquisition throughput: the simulated confocal at time scale 0 (slices per second, 3 channels), and
// the OME-TIFF writer next to a plain sequential write of the same bytes with the same durability
// (one fdatasync per slice), both in the same process and run, in a folder given by
// LITHOSCAN_BENCH_DIR (default: the current directory), so that the disk is the same.
#include <benchmark/benchmark.h>
#include <fcntl.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <random>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"

using namespace lithoscan;
namespace fs = std::filesystem;

namespace {

fs::path bench_dir() {
  const char* d = std::getenv("LITHOSCAN_BENCH_DIR");
  fs::path p = d && *d ? fs::path(d) : fs::current_path() / "bench-out";
  fs::create_directories(p);
  return p;
}

acquisition::Instrument sim() {
  auto doc = parse_config(acquisition::builtin_sim_confocal_profile(), "built-in");
  auto inst = acquisition::open_instrument(*doc, backends::builtin_registry());
  if (!inst) std::abort();
  return std::move(*inst);
}

// Whole runs of 8 slices (3 channels, 8 bit) through the engine, stored with fsync.
void BM_SimulatedAcquisition(benchmark::State& state) {
  log::set_level("warn");
  const auto format = static_cast<std::uint32_t>(state.range(0));
  auto inst = sim();
  acquisition::AcquisitionEngine engine(*inst.microscope);
  acquisition::ZStackPlan plan;
  plan.settings.format_x = plan.settings.format_y = format;
  plan.slices = 8;
  plan.start_um = 10;
  plan.time_scale = 0.0;
  const fs::path base = bench_dir() / "acq";
  int run = 0;
  std::uint64_t slices = 0;
  for (auto _ : state) {
    const fs::path folder = base / std::to_string(run++);
    fs::remove_all(folder);
    auto r = engine.run(plan, folder, nullptr);
    if (!r || r->state != acquisition::RunState::done) state.SkipWithError("run failed");
    slices += plan.slices;
    state.PauseTiming();
    fs::remove_all(folder);
    state.ResumeTiming();
  }
  state.counters["slices_per_s"] = benchmark::Counter(static_cast<double>(slices), benchmark::Counter::kIsRate);
  state.counters["MB_per_s"] = benchmark::Counter(static_cast<double>(slices) * format * format * 3 / 1e6, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SimulatedAcquisition)->Arg(512)->Arg(1024)->Arg(2048)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(3);

FrameSet random_slice(std::uint32_t n, std::uint32_t channels, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  FrameSet out;
  for (std::uint32_t c = 0; c < channels; ++c) {
    auto f = Frame::allocate(n, n, PixelType::u16);
    for (auto& v : f.mutable_pixels16()) v = static_cast<std::uint16_t>(rng());
    out.push_back(f);
  }
  return out;
}

// The same pixels one byte off a page: the durable writer then takes the page-cache path (pwritev, the
// writeback started per slice, fdatasync) instead of O_DIRECT, as it did before 2026-12-25.
FrameSet off_page(const FrameSet& in) {
  FrameSet out;
  for (const auto& f : in) {
    auto keep = std::shared_ptr<std::byte[]>(new std::byte[f.bytes() + 4097]);
    auto* base = reinterpret_cast<std::byte*>((reinterpret_cast<std::uintptr_t>(keep.get()) + 4095) & ~std::uintptr_t{4095}) + 1;
    std::memcpy(base, f.data().data(), f.bytes());
    out.push_back(Frame::wrap(f.width(), f.height(), f.pixel_type(), base, f.bytes(), keep));
    out.back().channel = f.channel;
  }
  return out;
}

constexpr std::uint32_t kSlices = 24;
constexpr std::uint32_t kChannels = 3;

// Writer: 24 slices of 3 channels of n x n uint16, one fdatasync'd slice at a time; the third argument
// 1: page-aligned frames (O_DIRECT where the writer syncs), 0: the same one byte off a page.
void BM_OmeTiffWriter(benchmark::State& state) {
  const auto n = static_cast<std::uint32_t>(state.range(0));
  const bool sync = state.range(1) != 0;
  const FrameSet slice = state.range(2) != 0 ? random_slice(n, kChannels, 1) : off_page(random_slice(n, kChannels, 1));
  formats::OmeMetadata meta;
  meta.width = meta.height = n;
  meta.pixel_type = PixelType::u16;
  meta.channels = {{"fluorescence", 488.0}, {"reflection", 488.0}, {"transmission", {}}};
  const fs::path file = bench_dir() / "writer.ome.tif";
  std::uint64_t bytes = 0;
  for (auto _ : state) {
    fs::remove(file);
    auto w = formats::OmeTiffWriter::create(file, meta, kSlices, formats::TiffFlavour::automatic, sync);
    if (!w) state.SkipWithError("create failed");
    for (std::uint32_t z = 0; z < kSlices; ++z) {
      if (!w->append_slice(slice, z, 0)) state.SkipWithError("append failed");
    }
    (void)w->close();
    bytes += std::uint64_t{kSlices} * kChannels * n * n * 2;
  }
  fs::remove(file);
  state.SetBytesProcessed(static_cast<std::int64_t>(bytes));
}
BENCHMARK(BM_OmeTiffWriter)->ArgsProduct({{1024, 2048}, {1, 0}, {1, 0}})->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2.0);

// The peer: write() of the same pixel bytes to a plain file, fdatasync after each slice.
void BM_PlainSequentialWrite(benchmark::State& state) {
  const auto n = static_cast<std::uint32_t>(state.range(0));
  const bool sync = state.range(1) != 0;
  const FrameSet slice = random_slice(n, kChannels, 1);
  const fs::path file = bench_dir() / "plain.raw";
  std::uint64_t bytes = 0;
  for (auto _ : state) {
    fs::remove(file);
    const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    for (std::uint32_t z = 0; z < kSlices; ++z) {
      for (const auto& f : slice) {
        const auto d = f.data();
        std::size_t done = 0;
        while (done < d.size()) {
          const ssize_t w = ::write(fd, d.data() + done, d.size() - done);
          if (w <= 0) {
            state.SkipWithError("write failed");
            break;
          }
          done += static_cast<std::size_t>(w);
        }
      }
      if (sync) ::fdatasync(fd);
    }
    ::fsync(fd);
    ::close(fd);
    bytes += std::uint64_t{kSlices} * kChannels * n * n * 2;
  }
  fs::remove(file);
  state.SetBytesProcessed(static_cast<std::int64_t>(bytes));
}
BENCHMARK(BM_PlainSequentialWrite)->ArgsProduct({{1024, 2048}, {1, 0}})->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2.0);

}  // namespace

BENCHMARK_MAIN();
