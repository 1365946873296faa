// SPDX-License-Identifier: GPL-3.0-or-later
// RunManager's live view: the newest slice of a channel as PNG, or a laser scan's newest sector seen from
// above and its live deviation map. Newest wins: a preview is the one thing that may be replaced unseen.
#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/formats/png.hpp"
#include "manager_parts.hpp"

namespace lithoscan::daemon {

namespace {

// A sector seen from above (x to the right, y up), each pixel the colour (or intensity) of its highest
// point, at most 512 pixels on the long side: the live view of a laser scan.
Result<std::string> plan_view_png(const PointCloud& pc) {
  if (pc.empty()) return fail(Errc::not_found, "the newest sector has no points");
  Eigen::Vector3d lo = pc.points.front(), hi = lo;
  for (const auto& p : pc.points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const double extent = std::max({hi.x() - lo.x(), hi.y() - lo.y(), 1e-6});
  const double scale = 511.0 / extent;
  const auto w = static_cast<std::uint32_t>((hi.x() - lo.x()) * scale) + 1;
  const auto h = static_cast<std::uint32_t>((hi.y() - lo.y()) * scale) + 1;
  std::vector<std::uint8_t> rgb(static_cast<std::size_t>(w) * h * 3, 0);
  std::vector<double> top(static_cast<std::size_t>(w) * h, -std::numeric_limits<double>::infinity());
  for (std::size_t i = 0; i < pc.size(); ++i) {
    const auto& p = pc.points[i];
    if (!p.allFinite()) continue;
    const auto x = std::min(w - 1, static_cast<std::uint32_t>((p.x() - lo.x()) * scale));
    const auto y = std::min(h - 1, static_cast<std::uint32_t>((hi.y() - p.y()) * scale));
    const std::size_t k = static_cast<std::size_t>(y) * w + x;
    if (p.z() <= top[k]) continue;
    top[k] = p.z();
    std::uint8_t c[3] = {200, 200, 200};
    if (pc.has_colors()) {
      std::copy(pc.colors[i].begin(), pc.colors[i].end(), c);
    } else if (pc.has_intensity()) {
      c[0] = c[1] = c[2] = static_cast<std::uint8_t>(std::clamp(pc.intensity[i], 0.0f, 1.0f) * 255.0f);
    }
    std::copy(c, c + 3, rgb.begin() + static_cast<std::ptrdiff_t>(3 * k));
  }
  return formats::encode_png(rgb, w, h, 3, static_cast<std::size_t>(w) * 3);
}

}  // namespace

ApiResult<RunManager::SharedBytes> RunManager::live_png(const std::string& channel) {
  {
    std::unique_lock lock(live_->mutex);
    if (live_->laser) {
      if (channel == "deviation") {
        const fs::path map = live_->live_map;
        lock.unlock();
        std::error_code ec;
        if (map.empty() || !fs::exists(map, ec)) {
          return api_fail(Error{Errc::not_found, "no live deviation map yet (the run has no tunnel step, or no sector has been processed)"});
        }
        auto png = read_file(map);
        if (!png) return api_fail(png.error());
        return std::make_shared<const std::string>(std::move(*png));
      }
      if (!channel.empty() && channel != "plan") {
        return api_fail(Error{Errc::invalid_argument, fmt::format("view '{}' is not available during a laser scan (views: plan, deviation)", channel)},
                        {{"allowed", {"plan", "deviation"}}});
      }
      auto sector = live_->sector;
      const auto version = live_->version;
      live_->viewed_version = version;
      if (!sector) return api_fail(Error{Errc::not_found, "no sector has been stored yet"});
      if (auto it = live_->png.find("plan"); it != live_->png.end() && it->second.first == version) return it->second.second;
      lock.unlock();
      auto png = plan_view_png(sector->points);
      if (!png) return api_fail(png.error());
      auto shared = std::make_shared<const std::string>(std::move(*png));
      std::lock_guard again(live_->mutex);
      if (live_->version == version) live_->png["plan"] = {version, shared};
      return shared;
    }
  }
  std::shared_ptr<const FrameSet> frames;
  std::vector<std::string> channels;
  std::uint64_t version = 0;
  {
    std::unique_lock lock(live_->mutex);
    frames = live_->frames;
    channels = live_->channels;
    version = live_->version;
    live_->viewed_version = version;
    if (frames) {
      // Another request is encoding this slice: wait for its PNG (bounded; a newer slice ends the wait).
      live_->encoded.wait_for(lock, std::chrono::seconds(5), [&] {
        auto e = live_->encoding.find(channel);
        return e == live_->encoding.end() || e->second != version || live_->version != version;
      });
      auto it = live_->png.find(channel);
      if (it != live_->png.end() && it->second.first == version) return it->second.second;
      live_->encoding[channel] = version;
    }
  }
  // Whatever happens below, the wait of the others ends.
  struct EncodingDone {
    LiveView& live;
    const std::string& channel;
    std::uint64_t version;
    ~EncodingDone() {
      {
        std::lock_guard lock(live.mutex);
        if (auto e = live.encoding.find(channel); e != live.encoding.end() && e->second == version) live.encoding.erase(e);
      }
      live.encoded.notify_all();
    }
  } done{*live_, channel, frames ? version : 0};
  if (!frames || frames->empty()) return api_fail(Error{Errc::not_found, "no slice has been stored yet"});
  std::size_t index = 0;
  if (!channel.empty()) {
    auto it = std::find(channels.begin(), channels.end(), channel);
    if (it == channels.end()) {
      return api_fail(Error{Errc::invalid_argument, fmt::format("channel '{}' is not in the current run (channels: {})", channel,
                                                                fmt::join(channels, ", "))},
                      {{"allowed", channels}});
    }
    index = static_cast<std::size_t>(it - channels.begin());
  }
  if (index >= frames->size()) return api_fail(Error{Errc::not_found, "the slice lacks that channel"});
  auto png = formats::frame_to_png((*frames)[index], formats::kPngFast);  // (per request, mostly on loopback)
  if (!png) return api_fail(png.error());
  auto shared = std::make_shared<const std::string>(std::move(*png));
  std::lock_guard lock(live_->mutex);
  if (live_->version == version) live_->png[channel] = {version, shared};
  return shared;
}

void RunManager::show_live(std::shared_ptr<const FrameSet> frames, std::shared_ptr<const PointSector> sector) {
  std::lock_guard lock(live_->mutex);
  const bool had = live_->frames || live_->sector;
  if (had && live_->viewed_version != live_->version) ++live_->replaced_unviewed;
  live_->frames = std::move(frames);
  live_->sector = std::move(sector);
  ++live_->version;
}

}  // namespace lithoscan::daemon
