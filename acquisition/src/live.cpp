// SPDX-License-Identifier: GPL-3.0-or-later
// Live mode (live.hpp): a scan loop on the current settings into a newest-wins slot of one.
#include "lithoscan/acquisition/live.hpp"

#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::acquisition {

FrameStats frame_stats(const Frame& frame, std::size_t bins) {
  FrameStats s;
  const int bits = std::clamp<int>(frame.significant_bits, 1, frame.pixel_type() == PixelType::u8 ? 8 : 16);
  s.full_scale = (1u << bits) - 1u;
  s.histogram.assign(std::max<std::size_t>(bins, 1), 0);
  const std::size_t n = frame.pixel_count();
  if (n == 0 || frame.bytes() < frame.expected_bytes()) return s;
  const double per_bin = static_cast<double>(s.full_scale + 1) / static_cast<double>(s.histogram.size());
  auto add_all = [&](auto pixels) {
    std::uint32_t lo = s.full_scale, hi = 0;
    std::uint64_t sum = 0;
    for (const auto v : pixels) {
      const std::uint32_t x = std::min<std::uint32_t>(v, s.full_scale);
      lo = std::min(lo, x);
      hi = std::max(hi, x);
      sum += x;
      s.saturated += x == s.full_scale ? 1 : 0;
      ++s.histogram[std::min(s.histogram.size() - 1, static_cast<std::size_t>(x / per_bin))];
    }
    s.min = lo;
    s.max = hi;
    s.mean = static_cast<double>(sum) / static_cast<double>(n);
  };
  if (frame.pixel_type() == PixelType::u8) add_all(frame.pixels8());
  else add_all(frame.pixels16());
  s.saturated_fraction = static_cast<double>(s.saturated) / static_cast<double>(n);
  return s;
}

LiveScan::LiveScan(hal::ConfocalMicroscope& microscope, LiveOptions options)
    : microscope_(microscope), options_(std::move(options)) {}

Result<std::unique_ptr<LiveScan>> LiveScan::start(hal::ConfocalMicroscope& microscope, LiveOptions options) {
  if (options.channels.empty()) return fail(Errc::invalid_argument, "live mode needs a channel");
  std::vector<std::string> known;
  for (const auto* d : microscope.detectors()) known.push_back(d->channel());
  for (auto& c : options.channels) {
    c = hal::canonical_channel(c);
    if (!microscope.detector(c)) {
      return fail(Errc::invalid_argument, "channel '{}' has no detector (channels: {})", c, fmt::join(known, ", "));
    }
  }
  for (const auto* d : microscope.all_devices()) {
    if (d->locked_for_run()) return fail(Errc::busy, "a run holds the devices ({} is locked for the run): live mode waits until it ends", d->name());
  }
  std::unique_ptr<LiveScan> live(new LiveScan(microscope, std::move(options)));
  live->thread_ = std::thread([raw = live.get()] { raw->loop(); });
  log::get("acquisition")->info("live mode on ({})", fmt::join(live->options_.channels, ", "));
  return live;
}

LiveScan::~LiveScan() { stop(); }

void LiveScan::stop() {
  stopping_ = true;
  cv_.notify_all();
  if (thread_.joinable()) {
    thread_.join();
    const auto c = counters();
    log::get("acquisition")->info("live mode off: {} frames acquired, {} shown, {} dropped, {} errors", c.acquired, c.shown, c.dropped,
                                  c.errors);
  }
  cv_.notify_all();
}

void LiveScan::loop() {
  auto& head = microscope_.scan_head();
  std::uint64_t id = 0;
  while (!stopping_) {
    hal::ScanRequest request;
    request.z_index = -1;  // not a slice of a stack
    request.z_um = microscope_.focus().position_um();
    request.channels = options_.channels;
    request.deadline = std::chrono::steady_clock::now() + 2 * head.frame_time() + head.default_timeout();
    auto frames = head.scan(request);
    if (!frames) {
      {
        std::lock_guard lock(mutex_);
        ++counters_.errors;
        last_error_ = frames.error();
      }
      log::get("acquisition")->warn("live mode: {}", frames.error().describe());
      std::unique_lock lock(mutex_);
      cv_.wait_for(lock, options_.error_pause, [&] { return stopping_.load(); });
      continue;
    }
    auto f = std::make_shared<LiveFrame>();
    f->id = ++id;
    f->acquired = std::chrono::system_clock::now();
    f->z_um = request.z_um;
    f->frames = std::move(*frames);
    for (const auto& fr : f->frames) f->stats.push_back(frame_stats(fr));
    {
      std::lock_guard lock(mutex_);
      if (newest_ && newest_->id > shown_id_) ++counters_.dropped;
      newest_ = std::move(f);
      ++counters_.acquired;
      last_error_.reset();
    }
    cv_.notify_all();
  }
}

std::shared_ptr<const LiveFrame> LiveScan::newest() const {
  std::lock_guard lock(mutex_);
  return newest_;
}

std::shared_ptr<const LiveFrame> LiveScan::wait_newer(std::uint64_t after, std::chrono::milliseconds timeout) const {
  std::unique_lock lock(mutex_);
  cv_.wait_for(lock, timeout, [&] { return stopping_.load() || (newest_ && newest_->id > after); });
  if (newest_ && newest_->id > after) return newest_;
  return nullptr;
}

void LiveScan::mark_shown(std::uint64_t id) {
  std::lock_guard lock(mutex_);
  // Only the newest frame can still be counted: an older one was counted as dropped when it was replaced.
  if (newest_ && id == newest_->id && id > shown_id_) {
    shown_id_ = id;
    ++counters_.shown;
  }
}

LiveCounters LiveScan::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

std::optional<Error> LiveScan::last_error() const {
  std::lock_guard lock(mutex_);
  return last_error_;
}

}  // namespace lithoscan::acquisition
