// SPDX-License-Identifier: GPL-3.0-or-later
// bench_camera_pipeline: how many frames per second of Aravis's in-process fake camera reach stored,
// fsync'd OME-TIFF slices with no frame lost. The camera runs free at --rate; the acquisition thread
// takes every frame (zero-copy) and hands it through a BoundedQueue to a writer thread that appends
// it as a slice (the engine's path: group commit, --max-group slices stored with one round of
// fdatasyncs; --max-group 1 = append + fdatasync per slice). A frame is lost when its frame id
// skips one, or the stream counts an underrun or a failure. With --search the rate is lowered from
// --rate by 5 % steps until a run of --frames frames loses none; that rate is the sustained one.
//   bench_camera_pipeline --width 512 --height 512 --format Mono8 --frames 2000 --rate 1000 --search
// Prints one JSON object per run.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <thread>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/drivers/aravis/aravis_camera.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"

using namespace lithoscan;
using Clock = std::chrono::steady_clock;

namespace {

struct RunResult {
  double rate_hz = 0;
  double fps = 0;
  std::uint64_t frames = 0, lost = 0, underruns = 0, failures = 0, copied = 0;
  std::size_t queue_high_water = 0;
  double write_s = 0, sync_s = 0;
  double durable_p50_ms = 0, durable_p99_ms = 0;  // frame received -> its group durable
  std::size_t groups = 0;
  std::string error;
};

RunResult run(std::uint32_t w, std::uint32_t h, const std::string& format, std::uint32_t frames, double rate,
              const std::filesystem::path& dir, bool fsync, std::size_t max_group) {
  RunResult out;
  out.rate_hz = rate;
  drivers::aravis::AravisOptions o;
  o.device_id = "Fake_1";
  o.buffers = 64;
  drivers::aravis::AravisCamera cam("camera", o);
  auto set = [&](const char* p, hal::PropertyValue v) {
    if (auto r = cam.set(p, v); !r) out.error = r.error().describe();
  };
  set("pixel_format", format);
  set("roi_width", static_cast<std::int64_t>(w));
  set("roi_height", static_cast<std::int64_t>(h));
  set("trigger", std::string("free_run"));
  set("exposure_us", 10000.0);
  set("frame_rate_hz", rate);
  if (auto r = cam.initialize(); !r) {
    out.error = r.error().describe();
    return out;
  }
  formats::OmeMetadata meta;
  meta.width = w;
  meta.height = h;
  meta.pixel_type = format == "Mono16" ? PixelType::u16 : PixelType::u8;
  meta.significant_bits = format == "Mono16" ? 16 : 8;
  meta.channels.push_back({"fluorescence", std::nullopt});
  const auto file = dir / fmt::format("stack-{}x{}-{}-{:.0f}.ome.tif", w, h, format, rate);
  std::filesystem::remove(file);
  auto writer = formats::OmeTiffWriter::create(file, meta, frames, formats::TiffFlavour::automatic, fsync);
  if (!writer) {
    out.error = writer.error().describe();
    return out;
  }
  using Received = std::pair<Frame, Clock::time_point>;
  BoundedQueue<Received> queue(32);
  std::atomic<bool> write_failed{false};
  std::vector<double> durable_ms;
  std::thread writer_thread([&] {
    Received first;
    std::uint32_t k = 0;
    std::vector<Received> group;
    std::vector<FrameSet> sets;
    std::vector<formats::OmeTiffWriter::SliceToWrite> slices;
    while (queue.pop(first, std::chrono::seconds(30)) == QueueStatus::ok) {
      group.clear();
      group.push_back(std::move(first));
      while (group.size() < max_group) {
        auto more = queue.try_pop();
        if (!more) break;
        group.push_back(std::move(*more));
      }
      sets.clear();
      slices.clear();
      for (auto& g : group) sets.push_back(FrameSet{g.first});
      for (auto& frame_set : sets) slices.push_back({&frame_set, static_cast<double>(k++), 0.0, std::nullopt});
      if (!writer->append_slices(slices)) write_failed = true;
      const auto now = Clock::now();
      for (const auto& g : group) durable_ms.push_back(std::chrono::duration<double, std::milli>(now - g.second).count());
      ++out.groups;
    }
  });
  if (auto r = cam.start_stream(); !r) out.error = r.error().describe();
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  cam.discard_pending();
  const auto base = cam.stream_counters();
  std::uint64_t previous = 0;
  const auto t0 = Clock::now();
  for (std::uint32_t i = 0; i < frames && out.error.empty(); ++i) {
    auto f = cam.next_frame(Clock::now() + std::chrono::seconds(5));
    if (!f) {
      out.error = f.error().describe();
      break;
    }
    // Frame ids are 16-bit on the fake camera and skip 0.
    if (i > 0) {
      const std::uint64_t step = (f->sequence + 65536 - previous) % 65536;
      const std::uint64_t expected = previous == 65535 ? 2 : 1;
      if (step > expected) out.lost += step - expected;
    }
    previous = f->sequence;
    if (queue.push(Received{std::move(*f), Clock::now()}, std::chrono::seconds(30)) != QueueStatus::ok) out.error = "the writer stopped taking slices";
    ++out.frames;
  }
  queue.close();
  writer_thread.join();
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  const auto c = cam.stream_counters();
  cam.stop_stream();
  out.underruns = c.underruns - base.underruns;
  out.failures = c.failures - base.failures;
  out.copied = c.copied;
  out.lost += out.failures + out.underruns;  // an underrun is a frame the camera had no buffer for
  out.fps = static_cast<double>(out.frames) / seconds;
  out.queue_high_water = queue.counters().high_water;
  out.write_s = writer->counters().write_seconds;
  out.sync_s = writer->counters().sync_seconds;
  if (write_failed) out.error = "a slice could not be written";
  if (!durable_ms.empty()) {
    std::sort(durable_ms.begin(), durable_ms.end());
    out.durable_p50_ms = durable_ms[durable_ms.size() / 2];
    out.durable_p99_ms = durable_ms[std::min(durable_ms.size() - 1, durable_ms.size() * 99 / 100)];
  }
  writer->close();
  std::filesystem::remove(file);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  log::set_level("warn");
  CLI::App app{"Fake GenICam camera -> stored OME-TIFF slices, sustained frame rate with zero lost frames"};
  std::uint32_t w = 512, h = 512, frames = 2000;
  std::string format = "Mono8", dir = ".";
  double rate = 1000.0;
  bool search = false, no_fsync = false;
  std::size_t max_group = 16;
  app.add_option("--width", w)->capture_default_str();
  app.add_option("--height", h)->capture_default_str();
  app.add_option("--format", format)->check(CLI::IsMember({"Mono8", "Mono16"}))->capture_default_str();
  app.add_option("--frames", frames)->capture_default_str();
  app.add_option("--rate", rate, "Camera frame rate (Hz); the fake camera goes up to 1000")->capture_default_str();
  app.add_option("--dir", dir, "Where the stack is written (then removed)")->capture_default_str();
  app.add_flag("--search", search, "Lower the rate by 5 % until no frame is lost");
  app.add_flag("--no-fsync", no_fsync, "Do not fsync (nor write past the page cache): the page-cache path without durability");
  app.add_option("--max-group", max_group, "Group commit: slices stored with one round of fdatasyncs (1 = one by one; the engine's default is 16)")
      ->check(CLI::Range(1, 1024))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  if (auto r = drivers::aravis::select_interfaces({"Fake"}); !r) {
    fmt::print(stderr, "{}\n", r.error().describe());
    return 1;
  }
  while (true) {
    const auto r = run(w, h, format, frames, rate, dir, !no_fsync, max_group);
    fmt::print("{{\"width\": {}, \"height\": {}, \"format\": \"{}\", \"camera_rate_hz\": {:.1f}, \"frames\": {}, \"fps_stored\": {:.1f}, "
               "\"lost\": {}, \"underruns\": {}, \"failures\": {}, \"copied\": {}, \"queue_high_water\": {}, \"write_s\": {:.3f}, "
               "\"sync_s\": {:.3f}, \"fsync\": {}, \"max_group\": {}, \"groups\": {}, \"durable_p50_ms\": {:.2f}, \"durable_p99_ms\": {:.2f}, "
               "\"error\": \"{}\"}}\n",
               w, h, format, r.rate_hz, r.frames, r.fps, r.lost, r.underruns, r.failures, r.copied, r.queue_high_water, r.write_s,
               r.sync_s, !no_fsync, max_group, r.groups, r.durable_p50_ms, r.durable_p99_ms, r.error);
    std::fflush(stdout);
    if (!search || (r.lost == 0 && r.error.empty()) || rate < 1.0) break;
    rate = std::floor(rate * 0.95);
  }
  return 0;
}
