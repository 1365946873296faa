// SPDX-License-Identifier: GPL-3.0-or-later
// RunManager's live mode and stop-all: one acquisition::LiveScan at a time on the instrument's
// microscope, never together with a run (the executor waits while live_scan_ is set; live mode is
// refused while a run is active), its frames announced to the live streams and served as PNG.
#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/formats/png.hpp"
#include "manager_parts.hpp"

namespace lithoscan::daemon {

namespace {

std::int64_t unix_us(std::chrono::system_clock::time_point t) {
  return std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count();
}

json counters_json(const acquisition::LiveCounters& c) {
  return {{"acquired", c.acquired}, {"shown", c.shown}, {"dropped", c.dropped}, {"errors", c.errors}};
}

json frame_json(const acquisition::LiveFrame& f, std::uint64_t generation) {
  json channels = json::array();
  for (std::size_t i = 0; i < f.frames.size(); ++i) {
    const auto& fr = f.frames[i];
    const auto& s = f.stats[i];
    channels.push_back({{"name", fr.channel}, {"width", fr.width()}, {"height", fr.height()}, {"bits", fr.significant_bits},
                        {"min", s.min}, {"max", s.max}, {"mean", s.mean}, {"full_scale", s.full_scale}, {"saturated", s.saturated},
                        {"saturated_fraction", s.saturated_fraction}, {"histogram", s.histogram}});
  }
  return {{"generation", generation}, {"id", f.id}, {"acquired_unix_us", unix_us(f.acquired)}, {"z_um", f.z_um}, {"channels", channels}};
}

}  // namespace

ApiResult<json> RunManager::set_live(const json& body) {
  if (!body.contains("on") || !body["on"].is_boolean()) {
    return api_fail(Error{Errc::invalid_argument, "field 'on' (true or false) is required"});
  }
  const bool on = body["on"].get<bool>();
  std::vector<std::string> channels;
  if (body.contains("channel")) {
    if (!body["channel"].is_string()) return api_fail(Error{Errc::invalid_argument, "'channel' must be a string (a detector channel)"});
    channels.push_back(body["channel"].get<std::string>());
  }
  if (body.contains("channels")) {
    if (!body["channels"].is_array()) return api_fail(Error{Errc::invalid_argument, "'channels' must be an array of channel names"});
    for (const auto& c : body["channels"]) {
      if (!c.is_string()) return api_fail(Error{Errc::invalid_argument, "'channels' must be an array of channel names"});
      channels.push_back(c.get<std::string>());
    }
  }
  std::lock_guard control(live_control_mutex_);
  std::shared_ptr<acquisition::LiveScan> old;
  {
    std::lock_guard lock(mutex_);
    old = live_scan_;
  }
  if (!on || old) {
    // On with other channels restarts; on with the same ones keeps the scan going.
    if (on && old && (channels.empty() || channels == old->options().channels)) return live_state();
    if (old) {
      old->stop();  // outside mutex_: the scan in progress finishes first
      std::lock_guard lock(mutex_);
      if (live_scan_ == old) live_scan_.reset();
    }
    cv_.notify_all();  // a queued run may start now
    live_cv_.notify_all();
    if (!on) return live_state();
  }
  std::unique_lock lock(mutex_);  // (mutex_ before instrument_mutex_, as health() takes them)
  // A run whose state is already final still holds the devices for the moment the executor takes to
  // release them (its safe state, its files closed): wait for that rather than refuse.
  cv_.wait_for(lock, std::chrono::seconds(10), [&] { return !active_ || !is_terminal_state(runs_.at(active_->id).state); });
  std::shared_lock ilock(instrument_mutex_);
  if (!instrument_ || !instrument_->microscope) {
    return api_fail(Error{Errc::invalid_argument, "live mode needs a confocal microscope; this instrument has none (a laser scan's "
                                                  "newest sector is at /api/v1/live.png during a run)"});
  }
  auto& microscope = *instrument_->microscope;
  if (channels.empty()) channels.push_back(microscope.detectors().front()->channel());
  if (stopping_) return api_fail(Error{Errc::busy, "the daemon is stopping"});
  if (active_) {
    const auto& state = runs_.at(active_->id).state;
    return api_fail(Error{Errc::busy, fmt::format("run {} is {} and holds the devices: live mode is refused until it ends (abort it, or "
                                                  "wait)", active_->id, state)},
                    {{"run_id", active_->id}});
  }
  acquisition::LiveOptions options;
  options.channels = channels;
  auto live = acquisition::LiveScan::start(microscope, options);
  if (!live) {
    std::vector<std::string> allowed;
    for (const auto* d : microscope.detectors()) allowed.push_back(d->channel());
    return api_fail(live.error(), live.error().code == Errc::invalid_argument ? json{{"allowed", allowed}} : json::object());
  }
  live_scan_ = std::move(*live);
  ++live_generation_;
  live_cv_.notify_all();
  // live_state() takes the locks itself.
  const auto generation = live_generation_;
  const auto chans = live_scan_->options().channels;
  return json{{"on", true}, {"generation", generation}, {"channels", chans}, {"frame_id", 0},
              {"counters", counters_json({})}, {"last_error", nullptr}};
}

json RunManager::live_state() const {
  std::shared_ptr<acquisition::LiveScan> live;
  std::uint64_t generation = 0;
  bool queued_waiting = false;
  {
    std::lock_guard lock(mutex_);
    live = live_scan_;
    generation = live_generation_;
    queued_waiting = live && std::any_of(runs_.begin(), runs_.end(), [](const auto& kv) { return kv.second.state == kQueued; });
  }
  json j{{"on", live != nullptr}, {"generation", generation}};
  {
    std::shared_lock ilock(instrument_mutex_);
    json available = json::array();
    if (instrument_ && instrument_->microscope) {
      for (const auto* d : instrument_->microscope->detectors()) available.push_back(d->channel());
    }
    j["available_channels"] = available;
  }
  if (!live) return j;
  const auto newest = live->newest();
  j["channels"] = live->options().channels;
  j["frame_id"] = newest ? newest->id : 0;
  j["counters"] = counters_json(live->counters());
  const auto e = live->last_error();
  j["last_error"] = e ? json{{"code", errc_name(e->code)}, {"message", e->message}} : json(nullptr);
  j["runs_waiting"] = queued_waiting;
  return j;
}

std::optional<RunManager::LiveMessage> RunManager::wait_live(std::uint64_t generation, std::uint64_t frame_id,
                                                             std::chrono::milliseconds timeout) {
  std::shared_ptr<acquisition::LiveScan> live;
  std::uint64_t current = 0;
  {
    std::unique_lock lock(mutex_);
    // The state a stream knows is the generation of the scan it follows, 0 for "off" (a new stream
    // passes kLiveUnknown and so learns the state first). A change of state goes before frames.
    auto key = [&] { return live_scan_ ? live_generation_ : 0; };
    auto changed = [&] { return stopping_ || key() != generation; };
    if (!changed() && !live_scan_) live_cv_.wait_for(lock, timeout, changed);
    if (stopping_) return LiveMessage{"end", json{{"reason", "the daemon is stopping"}}, 0, 0};
    live = live_scan_;
    current = key();
    if (current != generation) {
      lock.unlock();
      json state = live_state();
      return LiveMessage{"live", std::move(state), current, 0};
    }
    if (!live) return std::nullopt;
  }
  auto frame = live->wait_newer(frame_id, timeout);
  if (!frame) {
    if (!live->running()) {
      std::lock_guard lock(mutex_);
      live_cv_.notify_all();
    }
    return std::nullopt;
  }
  json data = frame_json(*frame, current);
  data["counters"] = counters_json(live->counters());
  return LiveMessage{"frame", std::move(data), current, frame->id};
}

namespace {
// The newest frame of a live scan and the index of `channel` in it (empty: the first); marks it shown.
struct LivePick {
  std::shared_ptr<const acquisition::LiveFrame> frame;
  std::size_t index = 0;
};
ApiResult<LivePick> pick_live_frame(const std::shared_ptr<acquisition::LiveScan>& live, const std::string& channel) {
  if (!live) return api_fail(Error{Errc::not_found, "live mode is off (POST /api/v1/live {\"on\": true})"});
  LivePick pick{live->newest(), 0};
  if (!pick.frame) return api_fail(Error{Errc::not_found, "live mode has not delivered a frame yet"});
  if (!channel.empty()) {
    const auto& chans = live->options().channels;
    auto it = std::find(chans.begin(), chans.end(), hal::canonical_channel(channel));
    if (it == chans.end()) {
      return api_fail(Error{Errc::invalid_argument, fmt::format("channel '{}' is not live (live channels: {})", channel, fmt::join(chans, ", "))},
                      {{"allowed", chans}});
    }
    pick.index = static_cast<std::size_t>(it - chans.begin());
  }
  if (pick.index >= pick.frame->frames.size()) return api_fail(Error{Errc::not_found, "the live frame lacks that channel"});
  live->mark_shown(pick.frame->id);
  return pick;
}
}  // namespace

std::pair<std::shared_ptr<acquisition::LiveScan>, std::uint64_t> RunManager::live_scan_now() const {
  std::lock_guard lock(mutex_);
  return {live_scan_, live_generation_};
}

ApiResult<std::pair<std::uint64_t, RunManager::SharedBytes>> RunManager::live_frame_png(const std::string& channel) {
  const auto [live, generation] = live_scan_now();
  auto pick = pick_live_frame(live, channel);
  if (!pick) return std::unexpected(pick.error());
  const auto& frame = pick->frame;
  const std::size_t index = pick->index;
  const std::string name = frame->frames[index].channel;
  {
    std::lock_guard lock(live_png_mutex_);
    if (live_png_.generation == generation && live_png_.id == frame->id && live_png_.channel == name) {
      return std::pair{frame->id, live_png_.png};
    }
  }
  auto png = formats::frame_to_png(frame->frames[index], formats::kPngFast);
  if (!png) return api_fail(png.error());
  auto shared = std::make_shared<const std::string>(std::move(*png));
  std::lock_guard lock(live_png_mutex_);
  live_png_ = {generation, frame->id, name, shared};
  return std::pair{frame->id, shared};
}

ApiResult<RunManager::RawFrame> RunManager::live_frame_raw(const std::string& channel) {
  auto pick = pick_live_frame(live_scan_now().first, channel);
  if (!pick) return std::unexpected(pick.error());
  const auto& frame = pick->frame;
  const std::size_t index = pick->index;
  const Frame& f = frame->frames[index];
  if (f.bytes() != f.expected_bytes()) return api_fail(Error{Errc::corrupted_data, "the live frame is incomplete"});
  RawFrame raw;
  raw.bytes = std::make_shared<const std::string>(reinterpret_cast<const char*>(f.data().data()), f.bytes());  // (x86 and arm64: little endian)
  raw.meta = {{"id", frame->id},
              {"channel", f.channel},
              {"width", f.width()},
              {"height", f.height()},
              {"dtype", pixel_type_name(f.pixel_type())},
              {"bits", f.significant_bits},
              {"z_um", frame->z_um},
              {"acquired_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(frame->acquired.time_since_epoch()).count()}};
  return raw;
}

ApiResult<RunManager::RawFrame> RunManager::live_frame_grey(const std::string& channel, std::uint32_t max_side) {
  const auto [live, generation] = live_scan_now();
  auto pick = pick_live_frame(live, channel);
  if (!pick) return std::unexpected(pick.error());
  const auto& frame = pick->frame;
  const Frame& f = frame->frames[pick->index];
  const std::uint32_t side = std::max(f.width(), f.height());
  const std::uint32_t bin = max_side == 0 ? 1 : std::max<std::uint32_t>(1, side / max_side);
  {
    std::lock_guard lock(live_grey_mutex_);
    const auto& c = live_grey_;
    if (c.generation == generation && c.id == frame->id && c.channel == f.channel && c.bin == bin) return c.grey;
  }
  auto grey = formats::frame_to_grey(f, bin);
  if (!grey) return api_fail(grey.error());
  RawFrame out;
  out.meta = {{"id", frame->id},
              {"channel", f.channel},
              {"width", grey->width},
              {"height", grey->height},
              {"frame_width", f.width()},
              {"frame_height", f.height()},
              {"bin", grey->bin},
              {"z_um", frame->z_um},
              {"acquired_unix_us", unix_us(frame->acquired)}};
  out.bytes = std::make_shared<const std::string>(std::move(grey->pixels));
  std::lock_guard lock(live_grey_mutex_);
  live_grey_ = {generation, frame->id, bin, f.channel, out};
  return out;
}

json RunManager::apply_safe_state(std::string_view trigger) {
  json out = json::array();
  std::shared_lock ilock(instrument_mutex_);
  if (!instrument_ || !instrument_->devices) return out;
  auto log = log::get("daemon");
  const auto t0 = std::chrono::steady_clock::now();
  for (const auto& r : instrument_->devices->apply_safe_state()) {
    json settings = json::object();
    for (const auto& s : r.settings) settings[s.property] = value_json(s.value);
    json entry{{"device", r.device}, {"action", r.action}, {"settings", std::move(settings)}, {"ok", !r.error}};
    if (r.error) {
      entry["error"] = r.error->describe();
      log->error("safe state ({}): {}", trigger, r.describe());
    }
    out.push_back(std::move(entry));
  }
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  safe_states_.fetch_add(1);
  log->warn("safe state ({}): {} devices in {:.1f} ms", trigger, out.size(), ms);
  return out;
}

json RunManager::stop_all() {
  auto log = log::get("daemon");
  json done = json::array();
  {
    std::lock_guard control(live_control_mutex_);
    std::shared_ptr<acquisition::LiveScan> live;
    {
      std::lock_guard lock(mutex_);
      live = live_scan_;
    }
    if (live) {
      live->stop();
      std::lock_guard lock(mutex_);
      if (live_scan_ == live) live_scan_.reset();
      done.push_back("live mode off");
    }
  }
  live_cv_.notify_all();
  std::string aborted;
  {
    std::lock_guard lock(mutex_);
    held_ = true;  // nothing else starts until POST /api/v1/queue/resume
    held_reason_ = fmt::format("stop-all at {}: release the queue with POST /api/v1/queue/resume", now_utc());
    alerter_->raise("queue_held", {{"message", held_reason_}});
    if (active_) {
      aborted = active_->id;
      if (active_->control) active_->control->abort();
      auto& r = runs_.at(active_->id);
      r.reason_code = std::string(errc_name(Errc::aborted));
      r.reason = "aborted by stop-all";
    }
  }
  cv_.notify_all();
  // The abort is flagged first, so that the frame or sweep the safe state cuts short ends the run.
  json safe = apply_safe_state("stop-all");
  if (!aborted.empty()) done.push_back("run " + aborted + " aborted");
  done.push_back("queue held");
  done.push_back("safe state applied");
  log->warn("stop-all: {}", fmt::join(done, "; "));
  return json{{"stopped", done},
              {"aborted_run", aborted.empty() ? json(nullptr) : json(aborted)},
              {"safe_state", std::move(safe)},
              {"queue", queue()}};
}

}  // namespace lithoscan::daemon
