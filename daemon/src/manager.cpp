// SPDX-License-Identifier: GPL-3.0-or-later
// RunManager: submission, recovery, the executor (the one execute path per kind of run), run control and
// reprocessing. Its API answers are in api_json.cpp, the live view in live_view.cpp, metrics in metrics.cpp.
#include "lithoscan/daemon/manager.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <random>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/acquisition/plan.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/processing/runner/stored_run.hpp"
#include "offload.hpp"
#include "manager_parts.hpp"

namespace lithoscan::daemon {

namespace {

std::string new_run_id() {
  const auto now = std::chrono::system_clock::now();
  const auto t = std::chrono::system_clock::to_time_t(now);
  std::tm tm{};
  gmtime_r(&t, &tm);
  std::random_device rd;
  return fmt::format("{:04}{:02}{:02}-{:02}{:02}{:02}-{:04x}", tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min,
                     tm.tm_sec, rd() & 0xFFFFu);
}

// A processing feed that failed stops the run's engine; a closed pipeline (shutdown) is not a failure.
void keep_failure(Result<void> fed, std::optional<Error>& processing_error, const std::function<void()>& stop_engine) {
  if (fed || fed.error().code == Errc::aborted) return;
  processing_error = fed.error();
  stop_engine();
}

// A step that cannot be bound for a submitted plan is the plan's fault: a missing design file it names
// is bad input (400), not a missing resource of the daemon.
Error as_bad_input(Error e) {
  if (e.code == Errc::not_found) e.code = Errc::invalid_argument;
  return e;
}

bool reopen_after(Errc code) { return code == Errc::disconnected || code == Errc::hardware_fault || code == Errc::timeout; }

}  // namespace

RunManager::RunManager(DaemonConfig config, ConfigNode profile, StepRegistrar register_steps)
    : config_(std::move(config)), profile_(std::move(profile)), live_(std::make_unique<LiveView>()) {
  (register_steps ? register_steps : register_builtin_steps)(steps_);
}

RunManager::~RunManager() {
  shutdown();
  if (executor_.joinable()) executor_.join();
}

Result<std::unique_ptr<RunManager>> RunManager::create(const DaemonConfig& config, const ConfigNode& profile,
                                                       StepRegistrar register_steps) {
  std::unique_ptr<RunManager> m(new RunManager(config, profile, register_steps));
  auto policy = acquisition::parse_run_policy(profile);
  if (!policy) return fail(policy.error());
  m->policy_ = *policy;
  std::error_code ec;
  m->runs_dir_ = config.storage / "runs";
  fs::create_directories(m->runs_dir_, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the storage folder: {}", m->runs_dir_.string(), ec.message());
  auto store = RunStore::open(config.storage / "lithoscand.db");
  if (!store) return fail(store.error());
  m->store_ = std::move(*store);
  m->alerter_ = std::make_unique<Alerter>(config.alerts, config.storage);
  auto lifecycle = m->store_->lifecycles();
  if (!lifecycle) return fail(lifecycle.error());
  m->lifecycle_ = std::move(*lifecycle);
  if (config.retention.active() && config.retention.apply_every_h > 0) {
    const auto every = std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::duration<double, std::ratio<3600>>(config.retention.apply_every_h));
    m->retention_thread_ = std::jthread([raw = m.get(), every](std::stop_token stop) {
      std::mutex mx;
      std::condition_variable_any cv;
      while (!stop.stop_requested()) {
        if (auto r = raw->retention(true); !r) log::get("daemon")->error("retention: {}", r.error().error.describe());
        std::unique_lock lock(mx);
        cv.wait_for(lock, stop, every, [] { return false; });
      }
    });
  }
  {
    std::unique_lock lock(m->instrument_mutex_);
    LITHOSCAN_TRY(m->open_instrument_locked());
  }
  m->recover();
  if (config.offload.enabled) {
    OffloadConfig oc = config.offload;
    if (oc.program.empty()) {
      // The CLI installed beside lithoscand (both in bin/).
      oc.program = fs::read_symlink("/proc/self/exe", ec).parent_path() / "lithoscan";
    }
    auto* raw = m.get();
    m->offload_ = std::make_unique<SlurmOffload>(
        oc, config.storage, [raw](const std::string& id, const json& body) { raw->emit(id, "offload", body); },
        [raw](const std::string& id, const json& body) {
          std::lock_guard lock(raw->mutex_);
          auto it = raw->runs_.find(id);
          if (it == raw->runs_.end()) return;
          it->second.report["processing"]["offload"] = body;
          raw->persist(it->second);
        });
    // Offloads that had not ended when the daemon stopped are followed again.
    std::lock_guard lock(m->mutex_);
    for (const auto& [id, r] : m->runs_) {
      const auto state = r.report.is_object() ? r.report.value("/processing/offload/state"_json_pointer, std::string()) : std::string();
      if (!state.empty() && state != "failed" && !SlurmOffload::final_state(state)) m->offload_->follow(id);
    }
  }
  return m;
}

Result<void> RunManager::open_instrument_locked() {
  instrument_.reset();  // shuts the old devices down first
  auto inst = acquisition::open_instrument(profile_, backends::builtin_registry());
  if (!inst) return fail(inst.error());
  if (!inst->microscope && !acquisition::find_laser_scanner(*inst)) {
    return fail(Errc::invalid_argument, "{}: the instrument is neither a confocal microscope (no scan head) nor a laser scanner", inst->source);
  }
  instrument_ = std::move(*inst);
  needs_reopen_ = false;
  log::get("daemon")->info("instrument '{}' ready ({} devices)", instrument_->name, instrument_->devices->devices().size());
  return {};
}

void RunManager::recover() {
  auto log = log::get("daemon");
  auto runs = store_->load_runs();
  if (!runs) {
    log->error("{}", runs.error().describe());
    return;
  }
  for (auto& r : *runs) {
    const auto last = store_->last_seq(r.id);
    seq_[r.id] = last ? *last : 0;
    bool resume_plan = true;
    if (auto plan = json::parse(r.plan, nullptr, false); !plan.is_discarded()) resume_plan = plan.value("resume", true);
    const bool crashed = r.state == kRunning || r.state == kPaused;
    const bool stopped = r.state == kInterrupted && r.reason_code == errc_name(Errc::interrupted);
    r.plan_doc = json::parse(r.plan, nullptr, false);
    if (r.plan_doc.is_discarded()) r.plan_doc = nullptr;
    runs_[r.id] = r;
    hub_.prime(r.id, seq_[r.id], is_terminal_state(r.state));
    if (!crashed && !stopped) continue;
    const char* pieces = is_laser_scan(r) ? "sectors" : "slices";
    if (resume_plan) {
      log->warn("run {}: {} when the daemon stopped; queued to resume from slice {}", r.id, r.state, r.slices_stored);
      set_state(r.id, kQueued, Error{Errc::interrupted, fmt::format("the daemon stopped during the run ({} of {} {} stored); "
                                                                    "resuming from the next {}",
                                                                    r.slices_stored, r.slices_planned, pieces,
                                                                    is_laser_scan(r) ? "sector" : "slice")});
    } else {
      const Error reason{Errc::interrupted, fmt::format("the daemon stopped during the run ({} of {} {} stored); the plan says resume: false",
                                                        r.slices_stored, r.slices_planned, pieces)};
      if (crashed) {
        log->warn("run {}: the daemon stopped during the run; its plan says resume: false, so it stays interrupted", r.id);
        set_state(r.id, kInterrupted, reason);
      }
      end_document_stream(r, reason);
    }
  }
}

// A run that will not be resumed has ended for good: its document stream gets the stop document that
// its interrupted (or killed) last session could not write, in events.jsonl and in the event stream.
void RunManager::end_document_stream(const RunRecord& r, const Error& reason) {
  const fs::path events = runs_dir_ / r.id / "events.jsonl";
  const auto stored = acquisition::read_stored_stream(events);
  if (stored.run_start.empty() || stored.stopped) return;
  catch_up_documents(r.id, events);
  json stop{{"uid", acquisition::new_uid()},
            {"run_start", stored.run_start},
            {"time", acquisition::unix_seconds(std::chrono::system_clock::now())},
            {"exit_status", "abort"},
            {"reason", reason.message},
            {"reason_code", errc_name(reason.code)},
            {"state", kInterrupted},
            {"num_events", {{is_laser_scan(r) ? "sectors" : "primary", stored.events}}}};
  const std::uint64_t seq = stored.documents + 1;
  {
    std::ofstream out(events, std::ios::app);
    out << json{{"kind", "stop"}, {"seq", seq}, {"run_id", r.id}, {"doc", stop}}.dump() << '\n';
    if (!out) {
      log::get("daemon")->error("run {}: cannot append the stop document to {}", r.id, events.string());
      return;
    }
  }
  emit(r.id, "stop", std::move(stop), false, seq);
}

// A run resumed after a session that had ended it (the daemon stopped during processing): that
// session's stop becomes a `suspend` in the event stream, as the engine does in events.jsonl, so the
// stream keeps one stop.
void RunManager::demote_stops(const std::string& id) {
  std::lock_guard lock(emit_mutex_);
  auto docs = store_->documents(id, 1, std::numeric_limits<std::size_t>::max() / 2);
  if (!docs) return;
  for (auto& d : *docs) {
    if (d.kind != "stop") continue;
    auto env = json::parse(d.body, nullptr, false);
    if (env.is_discarded() || !env.is_object()) continue;
    env["kind"] = "suspend";
    if (env.contains("doc") && env["doc"].is_object()) env["doc"].erase("uid");
    d.kind = "suspend";
    d.body = env.dump();
    if (auto r = store_->replace_document(id, d); !r) log::get("daemon")->error("{}", r.error().describe());
  }
}

void RunManager::start() { executor_ = std::thread([this] { executor_loop(); }); }

void RunManager::shutdown() {
  retention_thread_.request_stop();
  if (retention_thread_.joinable()) retention_thread_.join();
  offload_.reset();  // its thread stops (a submitted job keeps running; it is followed again at the next start)
  {
    std::lock_guard lock(mutex_);
    if (stopping_) return;
    stopping_ = true;
    if (active_) {
      active_->interrupting = true;
      if (active_->control) active_->control->interrupt();  // after the slice or sector in progress is stored
      if (active_->pipeline) active_->pipeline->cancel();
    }
  }
  cv_.notify_all();
  live_cv_.notify_all();
  if (executor_.joinable()) executor_.join();
  std::shared_ptr<acquisition::LiveScan> live;
  {
    std::lock_guard lock(mutex_);
    live = std::move(live_scan_);
  }
  if (live) live->stop();
  std::unique_ptr<Reprocessing> reprocessing;
  {
    std::lock_guard lock(mutex_);
    reprocessing = std::move(reprocessing_);
  }
  if (reprocessing) {
    if (reprocessing->pipeline) reprocessing->pipeline->cancel();
    if (reprocessing->thread.joinable()) reprocessing->thread.join();
  }
  apply_safe_state("shutdown");  // SIGTERM: the run in progress has stopped; the devices are left safe
  hub_.stop();
}

void RunManager::persist(const RunRecord& rec) {
  if (auto r = store_->update_run(rec); !r) log::get("daemon")->error("{}", r.error().describe());
}

namespace {
// The stream's envelope (documents version 2): the run id and the events.jsonl number travel here, not in
// the body (the event model's documents allow no extra fields).
std::string envelope(std::string_view kind, std::uint64_t seq, const std::string& id, std::uint64_t acquisition_seq, json body) {
  json e{{"kind", kind}, {"seq", seq}, {"run_id", id}};
  if (acquisition_seq > 0) e["acquisition_seq"] = acquisition_seq;
  e["doc"] = std::move(body);
  return e.dump();
}

// An `event` document the daemon writes itself for a unit found stored after a crash (its own event was
// lost): as the engine's, with the values that were lost null and `recovered` true.
json recovered_event(const std::string& descriptor, std::uint64_t seq_num, json data, json filled) {
  const auto now = std::chrono::system_clock::now();
  const double t = acquisition::unix_seconds(now);
  data["stored_unix_us"] = std::chrono::duration_cast<std::chrono::microseconds>(now.time_since_epoch()).count();
  data["recovered"] = true;
  json timestamps = json::object();
  for (const auto& [key, value] : data.items()) timestamps[key] = t;
  return {{"uid", acquisition::new_uid()}, {"descriptor", descriptor}, {"seq_num", seq_num}, {"time", t},
          {"data", std::move(data)},       {"timestamps", std::move(timestamps)}, {"filled", std::move(filled)}};
}

// An event's data[key], or `fallback`.
template <class T>
T event_data(const json& body, const char* key, T fallback) {
  const auto data = body.find("data");
  if (data == body.end() || !data->is_object()) return fallback;
  const auto v = data->find(key);
  return v == data->end() || v->is_null() ? fallback : v->get<T>();
}

std::string event_time(const json& body) {
  const double t = body.value("time", 0.0);
  return utc_timestamp(std::chrono::system_clock::time_point(
      std::chrono::duration_cast<std::chrono::system_clock::duration>(std::chrono::duration<double>(t))));
}
}  // namespace

// The engine writes a document into events.jsonl, then hands it to the daemon, which stores it and
// sends it: a kill -9 between the two leaves documents in events.jsonl that the event stream never got.
// A run that ends here (not resumed) gets them now, with their events.jsonl numbers, before its stop, so
// that the stream's events are those the stop counts. (A resumed run journals its stored slices again.)
void RunManager::catch_up_documents(const std::string& id, const fs::path& events) {
  std::uint64_t sent = 0;  // the highest events.jsonl number in the stream
  if (auto docs = store_->documents(id, 1, std::numeric_limits<std::size_t>::max() / 2)) {
    for (const auto& d : *docs) {
      auto env = json::parse(d.body, nullptr, false);
      if (env.is_object()) sent = std::max<std::uint64_t>(sent, env.value("acquisition_seq", std::uint64_t{0}));
    }
  }
  std::ifstream in(events);
  std::size_t caught = 0;
  for (std::string line; std::getline(in, line);) {
    auto doc = json::parse(line, nullptr, false);
    if (!doc.is_object() || !doc.contains("doc")) continue;  // a torn last line
    const auto seq = doc.value("seq", std::uint64_t{0});
    if (seq <= sent) continue;
    const auto kind = doc.value("kind", std::string{});
    json body = std::move(doc["doc"]);
    if (kind == "event" && body.contains("data") && body["data"].contains("slice") && body["data"].contains("z_um")) {
      const std::uint32_t k = event_data(body, "slice", 0u);  // a slice: into the journal with its document
      record_event(id, kind, body, [&](const StoredDocument& sd) {
        return store_->record_slice(id, {k, event_data(body, "z_um", 0.0), event_time(body), false}, sd);
      }, seq);
      std::lock_guard lock(mutex_);
      auto& r = runs_.at(id);
      r.slices_stored = std::max(r.slices_stored, k + 1);
    } else {
      emit(id, kind, std::move(body), false, seq);
    }
    ++caught;
  }
  if (caught > 0) log::get("daemon")->info("run {}: {} documents of events.jsonl that the last session did not send are sent now", id, caught);
}

void RunManager::emit(const std::string& id, std::string_view kind, json body, bool terminal, std::uint64_t acquisition_seq) {
  std::lock_guard lock(emit_mutex_);
  StoredDocument doc;
  doc.seq = ++seq_[id];
  doc.kind = std::string(kind);
  doc.body = envelope(kind, doc.seq, id, acquisition_seq, std::move(body));
  if (auto r = store_->add_document(id, doc); !r) log::get("daemon")->error("{}", r.error().describe());
  hub_.publish(id, std::move(doc), terminal);
}

void RunManager::set_state(const std::string& id, const std::string& state, std::optional<Error> reason) {
  json body;
  {
    std::lock_guard lock(mutex_);
    auto it = runs_.find(id);
    if (it == runs_.end()) return;
    RunRecord& rec = it->second;
    rec.state = state;
    if (state == kRunning && rec.started.empty()) rec.started = now_utc();
    if (is_terminal_state(state)) rec.ended = now_utc();
    if (reason) {
      rec.reason_code = std::string(errc_name(reason->code));
      rec.reason = reason->message;
    } else if (state == kRunning || state == kDone) {
      rec.reason_code.clear();
      rec.reason.clear();
    }
    persist(rec);
    if (state == kFailed && alerter_) {
      json alert{{"run_id", id}, {"run_name", rec.name}, {"reason", {{"code", rec.reason_code}, {"message", rec.reason}}}, {"message", fmt::format("run {} failed: {}", id, rec.reason)}};
      alerter_->raise("run_failed", alert);
      if (reason && (reopen_after(reason->code) || reason->code == Errc::corrupted_data)) alerter_->raise("device_error", alert);
    }
    if (is_laser_scan(rec)) body = {{"state", state}, {"sectors_stored", rec.slices_stored}, {"sectors_planned", rec.slices_planned}};
    else body = {{"state", state}, {"slices_stored", rec.slices_stored}, {"slices_planned", rec.slices_planned}};
    body["time"] = now_utc();
    if (!rec.reason.empty()) body["reason"] = {{"code", rec.reason_code}, {"message", rec.reason}};
  }
  emit(id, "state", std::move(body), is_terminal_state(state));
  cv_.notify_all();
}

ApiResult<json> RunManager::submit(std::string_view body, bool is_json) {
  if (is_json) {
    // Strict JSON first: the YAML reader would accept more than JSON allows.
    json parsed;
    try {
      parsed = json::parse(body.begin(), body.end());
    } catch (const json::parse_error& e) {
      return api_fail(Error{Errc::parse_error, fmt::format("the body is not valid JSON: {}", e.what())}, {{"byte", e.byte}});
    } catch (const json::exception& e) {  // a number out of range (1e999) throws out_of_range, not parse_error
      return api_fail(Error{Errc::parse_error, fmt::format("the body is not valid JSON: {}", e.what())});
    }
    if (!parsed.is_object()) return api_fail(Error{Errc::parse_error, "the body must be a JSON object (a plan)"});
  }
  auto doc = parse_config(body, "plan");
  if (!doc) return api_fail(doc.error());
  if (!doc->is_map()) return api_fail(Error{Errc::parse_error, "a plan must be a map (kind: zstack or laser_scan, ...)"});
  auto kind = doc->get_or<std::string>("kind", "zstack");
  if (!kind) return api_fail(kind.error());
  if (*kind == "laser_scan") return submit_laser_scan(*doc);
  acquisition::PlanLimits limits;
  limits.processing = steps_.names();
  auto plan = acquisition::parse_zstack_plan(*doc, limits);
  if (!plan) return api_fail(plan.error());
  {
    std::shared_lock lock(instrument_mutex_);
    if (!instrument_) return api_fail(Error{Errc::not_initialized, "the instrument is not available"});
    if (!instrument_->microscope) {
      return api_fail(Error{Errc::invalid_argument, fmt::format("the instrument '{}' has no confocal microscope: it runs laser-scan plans "
                                                                "(kind: laser_scan), not z-stacks", instrument_->name)});
    }
    acquisition::AcquisitionEngine check(*instrument_->microscope);
    auto v = check.validate(*plan);
    if (!v) return api_fail(v.error());
    StepContext ctx{v->settings.settings.channels, {v->settings.pixel_size_um, v->settings.pixel_size_y_um, plan->step_um}, plan->slices, {}, "zstack",
                    profile_dir(), plan->multi_stack() ? plan->tile_count() : 0u, plan->time_points(), v->tile_positions};
    if (auto b = steps_.bind_all(plan->processing, ctx); !b) return api_fail(as_bad_input(b.error()));
  }
  steps_.absolute_files(plan->processing, profile_dir());
  RunRecord rec;
  rec.name = plan->name;
  rec.plan_doc = acquisition::to_json(*plan);
  rec.slices_planned = plan->slices * plan->stacks();  // (a tile scan or time series: every stack's slices)
  return enqueue(std::move(rec), step_names(plan->processing));
}

ApiResult<json> RunManager::enqueue(RunRecord rec, const std::vector<std::string>& processing) {
  rec.id = new_run_id();
  rec.plan = rec.plan_doc.dump();
  rec.created = now_utc();
  {
    std::lock_guard lock(mutex_);
    while (runs_.count(rec.id) > 0) rec.id = new_run_id();
    if (auto r = store_->insert_run(rec); !r) return api_fail(r.error());
    runs_[rec.id] = rec;
  }
  {
    std::lock_guard lock(emit_mutex_);
    seq_[rec.id] = 0;
  }
  const bool laser = is_laser_scan(rec);
  emit(rec.id, "state", {{"state", kQueued}, {laser ? "sectors_stored" : "slices_stored", 0},
                         {laser ? "sectors_planned" : "slices_planned", rec.slices_planned}, {"time", rec.created}});
  log::get("daemon")->info("run {} queued: {} {}{}", rec.id, rec.slices_planned, laser ? "sectors" : "slices",
                           processing.empty() ? "" : fmt::format(", processing {}", fmt::join(processing, ", ")));
  cv_.notify_all();
  std::lock_guard lock(mutex_);
  return run_json(runs_.at(rec.id));
}

bool RunManager::has_run(const std::string& id) const {
  std::lock_guard lock(mutex_);
  return runs_.count(id) > 0;
}

ApiResult<json> RunManager::abort(const std::string& id) {
  std::string state;
  {
    std::lock_guard lock(mutex_);
    auto it = runs_.find(id);
    if (it == runs_.end()) return api_fail(Error{Errc::not_found, fmt::format("no run '{}'", id)});
    state = it->second.state;
    if (is_terminal_state(state)) {
      return api_fail(Error{Errc::busy, fmt::format("run {} has already ended ({})", id, state)});
    }
    if (active_ && active_->id == id) {
      if (active_->control) active_->control->abort();  // the executor then cancels the processing
      it->second.reason_code = std::string(errc_name(Errc::aborted));
      it->second.reason = "aborted on request";
    }
  }
  if (state == kQueued) set_state(id, kAborted, Error{Errc::aborted, "aborted on request before it started"});
  return get(id);
}

ApiResult<json> RunManager::pause(const std::string& id) { return hold(id, true); }

ApiResult<json> RunManager::resume(const std::string& id) { return hold(id, false); }

ApiResult<json> RunManager::hold(const std::string& id, bool pause) {
  const char* from = pause ? kRunning : kPaused;
  const char* to = pause ? kPaused : kRunning;
  {
    std::lock_guard lock(mutex_);
    auto it = runs_.find(id);
    if (it == runs_.end()) return api_fail(Error{Errc::not_found, fmt::format("no run '{}'", id)});
    if (it->second.state == to) return run_json(it->second);
    if (it->second.state != from || !active_ || active_->id != id || !active_->control) {
      return api_fail(Error{Errc::busy, fmt::format("run {} is {}: only a {} run can {}", id, it->second.state, from,
                                                    pause ? "pause" : "resume")});
    }
    // A laser scan stops its sweep after the sector in progress and sweeps the station again on resume.
    if (pause) active_->control->pause();
    else active_->control->resume();
  }
  set_state(id, to);
  return get(id);
}

ApiResult<json> RunManager::process(const std::string& id, const json& body) {
  std::string state;
  {
    std::lock_guard lock(mutex_);
    auto it = runs_.find(id);
    if (it == runs_.end()) return api_fail(Error{Errc::not_found, fmt::format("no run '{}'", id)});
    state = it->second.state;
    if (!is_terminal_state(state)) {
      return api_fail(Error{Errc::busy, fmt::format("run {} is {}: processing it again waits until it has ended", id, state)});
    }
    if (reprocessing_ && !reprocessing_->done) {
      return api_fail(Error{Errc::busy, fmt::format("run {} is being processed again: one at a time", reprocessing_->id)});
    }
  }
  const fs::path folder = runs_dir_ / id;
  auto run = processing::open_stored_run(folder);
  if (!run) return api_fail(run.error());
  if (run->stored == 0) return api_fail(Error{Errc::invalid_argument, fmt::format("run {} stored nothing to process", id)});
  std::vector<StepSpec> steps = run->steps;
  if (body.contains("steps")) {
    auto doc = parse_config(json{{"processing", body["steps"]}}.dump(), "body");
    if (!doc) return api_fail(doc.error());
    acquisition::PlanLimits limits;
    limits.processing = steps_.names();
    auto parsed = acquisition::parse_processing(*doc, limits);
    if (!parsed) return api_fail(parsed.error());
    steps = std::move(*parsed);
  }
  if (steps.empty()) return api_fail(Error{Errc::invalid_argument, fmt::format("run {}: its plan has no processing steps: name them in `steps`", id)});
  run->context.base_dir = profile_dir();
  run->context.notify = [this, id](const std::string& kind, const json& b) { emit(id, kind, b); };
  auto bindings = steps_.bind_all(steps, run->context);
  if (!bindings) return api_fail(as_bad_input(bindings.error()));
  auto lock = try_lock_file(folder / "run.lock");
  if (!lock) return api_fail(Error{Errc::busy, fmt::format("run {} is still being written", id)});

  auto job = std::make_unique<Reprocessing>();
  job->id = id;
  job->pipeline = make_pipeline(id, std::move(*bindings), folder, job->results);
  Reprocessing* raw = job.get();
  {
    std::lock_guard guard(mutex_);
    if (reprocessing_ && reprocessing_->thread.joinable()) reprocessing_->thread.join();  // the previous one has ended
    reprocessing_ = std::move(job);
  }
  const auto names = step_names(steps);
  const std::uint32_t stored = run->stored;
  emit(id, "state", {{"state", state}, {"reprocessing", names}, {"time", now_utc()}});
  raw->thread = std::thread([this, raw, run = std::move(*run), names, held = std::move(*lock)]() mutable {
    const auto t0 = Clock::now();
    auto fed = processing::feed_stored_run(*raw->pipeline, run);
    if (fed) raw->pipeline->finish();
    else raw->pipeline->cancel();
    raw->pipeline->wait();
    const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    json outcome{{"steps", names}, {"seconds", seconds}, {"time", now_utc()}};
    {
      std::lock_guard results_lock(raw->results.mutex);
      outcome["results"] = raw->results.results;
    }
    if (!fed) outcome["error"] = {{"code", errc_name(fed.error().code)}, {"message", fed.error().message}};
    {
      std::lock_guard state_lock(mutex_);
      auto& r = runs_.at(raw->id);
      r.report["reprocessing"] = outcome;
      persist(r);
      raw->done = true;
    }
    log::get("daemon")->info("run {}: processed again ({}) in {:.1f} s", raw->id, fmt::join(names, ", "), seconds);
    (void)held;  // run.lock is released when this thread ends
  });
  return json{{"run_id", id}, {"steps", names}, {"state", "processing"}, {"stored", stored}};
}

json RunManager::release_queue() {
  {
    std::lock_guard lock(mutex_);
    held_ = false;
    held_reason_.clear();
  }
  cv_.notify_all();
  return queue();
}

void RunManager::executor_loop() {
  auto log = log::get("daemon");
  while (true) {
    std::string next;
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [&] {
        if (stopping_) return true;
        if (held_ || live_scan_) return false;  // live mode holds the devices until it is turned off
        return std::any_of(runs_.begin(), runs_.end(), [](const auto& kv) { return kv.second.state == kQueued; });
      });
      if (stopping_) break;
      const RunRecord* best = nullptr;
      for (const auto& [id, r] : runs_) {
        if (r.state == kQueued && (!best || r.order < best->order)) best = &r;
      }
      next = best->id;
      active_ = std::make_unique<Active>();
      active_->id = next;
    }
    execute(next);
    bool offload = false;
    {
      std::lock_guard lock(mutex_);
      active_.reset();
      offload = offload_pending_.erase(next) > 0 && runs_.at(next).state == kDone && offload_;
    }
    cv_.notify_all();  // the devices are free: a live-mode request waiting for them goes on
    if (offload) offload_->submit(next, runs_dir_ / next);
  }
}

template <class Summary, class Extra>
void RunManager::settle(const std::string& id, const Result<Summary>& summary, std::uint32_t stored, const std::string& final_state,
                        const std::optional<Error>& reason, const std::vector<std::string>& steps, RunResults& results,
                        ProcessingPipeline& pipeline, Extra&& extra) {
  {
    std::lock_guard lock(mutex_);
    auto& r = runs_.at(id);
    if (summary) {
      r.slices_stored = stored;
      r.report["counters"] = summary->report.value("counters", json::object());
      extra(r, *summary);
      r.report["timings"] = summary->report.value("timings", json::object());
      r.report["timings"]["wall_s"] = summary->wall_s;
      retries_total_ += summary->retries;
      last_acquisition_queue_ = summary->queue;
      last_acquisition_queue_.depth = 0;
    }
    record_outcome_locked(r, final_state, reason, steps, results, pipeline);
  }
  end_run(id, final_state, reason);
}

namespace {
std::uint32_t stored_units(const acquisition::RunSummary& s) { return s.stored; }
std::uint32_t stored_units(const acquisition::ScanSummary& s) { return s.sectors_stored; }
}  // namespace

template <class Engine, class Plan, class Extra>
void RunManager::run_engine(const std::string& id, Engine& engine, const Plan& plan, const fs::path& folder,
                            const acquisition::DocumentCallback& on_document, bool resuming, const std::optional<Error>& processing_error,
                            ProcessingPipeline& pipeline, RunResults& results, Extra&& extra) {
  auto summary = engine.run(plan, folder, on_document, acquisition::RunOptions{resuming});
  const auto [final_state, reason] = conclude(engine_end(summary), processing_error, pipeline);
  settle(id, summary, summary ? stored_units(*summary) : 0, final_state, reason, step_names(plan.processing), results, pipeline,
         std::forward<Extra>(extra));
}

void RunManager::execute(const std::string& id) {
  auto log = log::get("daemon");
  RunRecord rec;
  {
    std::lock_guard lock(mutex_);
    rec = runs_.at(id);
  }
  auto fail_run = [&](const Error& e) { fail_before_start(id, e); };
  auto doc = parse_config(rec.plan, fmt::format("plan of run {}", id));
  if (!doc) return fail_run(doc.error());
  if (is_laser_scan(rec)) return execute_laser_scan(id, *doc);
  acquisition::PlanLimits limits;
  limits.processing = steps_.names();
  auto plan = acquisition::parse_zstack_plan(*doc, limits);
  if (!plan) return fail_run(plan.error());

  const fs::path folder = runs_dir_ / id;
  std::error_code ec;
  const bool resuming = fs::exists(folder / "stack.ome.tif", ec) || fs::exists(folder / "tiles", ec);  // (tile scans: tiles/)
  if (!resuming && fs::exists(folder, ec)) fs::remove_all(folder, ec);  // nothing was stored: start afresh

  auto instrument_lock = lock_instrument_for(id);
  if (!instrument_lock) return fail_run(instrument_lock.error());
  if (!instrument_->microscope) return fail_run(Error{Errc::invalid_argument, "the instrument has no confocal microscope for a z-stack"});
  auto eo = engine_options<acquisition::EngineOptions>(id);
  eo.fsync = config_.fsync;
  acquisition::AcquisitionEngine engine(*instrument_->microscope, eo);
  auto valid = engine.validate(*plan);
  if (!valid) return fail_run(valid.error());
  const auto& vs = valid->settings;
  StepContext ctx{vs.settings.channels, {vs.pixel_size_um, vs.pixel_size_y_um, plan->step_um}, plan->slices, folder, "zstack", profile_dir(),
                  plan->multi_stack() ? plan->tile_count() : 0u, plan->time_points(), valid->tile_positions};
  ctx.notify = [this, id](const std::string& kind, const json& b) { emit(id, kind, b); };  // reconstruct's `preview`
  auto bindings = steps_.bind_all(plan->processing, ctx);
  if (!bindings) return fail_run(bindings.error());
  offload_steps(id, *bindings);
  RunResults results;
  auto pipeline_ptr = make_pipeline(id, std::move(*bindings), folder, results);
  ProcessingPipeline& pipeline = *pipeline_ptr;
  // The API reaches the engine and the pipeline through active_ until they go out of scope here.
  const DetachActive detach{*this};
  start_running(id, resuming, pipeline, engine.control(), [&](Active& active, LiveView& live) {
    active.engine = &engine;
    live.channels = vs.settings.channels;
    live.laser = false;
    live.sector.reset();
  });

  std::optional<Error> processing_error;
  std::uint32_t first_slice = 0;
  std::string descriptor, resource;  // the uids of the run's descriptor and resource
  // Resumed: journal what the stack holds (a crash can fall between the stack's fsync and the journal
  // row), then feed processing the stored slices again from 0.
  auto recover_slices = [&] {
    auto rows = store_->journal(id);
    std::vector<bool> journalled(first_slice, false);
    if (rows) {
      for (const auto& r : *rows) {
        if (r.slice < first_slice) journalled[r.slice] = true;
      }
    }
    const auto& channels = vs.settings.channels;
    for (std::uint32_t k = 0; k < first_slice; ++k) {
      if (journalled[k]) continue;
      // (a tile scan or time series: slice k is slice k % slices of stack k / slices, in tiles/)
      const std::uint32_t zk = k % plan->slices, stack = k / plan->slices, tiles = plan->tile_count();
      const std::string file = plan->multi_stack() ? fmt::format("tiles/t{:03}_tile{:03}.ome.tif", stack / tiles, stack % tiles)
                                                   : std::string("stack.ome.tif");
      json data{{"slice", k}, {"z_um", plan->z_at(zk)}, {"slices_stored", k + 1}, {"slices_planned", plan->slices * plan->stacks()},
                {"delta_t_s", nullptr}, {"write_s", nullptr}, {"file", file}};
      json external = json::object(), filled = json::object();
      for (std::size_t c = 0; c < channels.size(); ++c) {
        external[channels[c]] = {{"page", c + channels.size() * zk}, {"channel", channels[c]}, {"slice", zk}};
        if (plan->multi_stack()) external[channels[c]]["file"] = file;
      }
      emit(id, "datum_page", acquisition::datum_page(resource, k + 1, external, data, filled));
      record_event(id, "event", recovered_event(descriptor, k + 1, std::move(data), std::move(filled)),
                   [&](const StoredDocument& sd) { return store_->record_slice(id, {k, plan->z_at(zk), now_utc(), true}, sd); });
    }
    if (!pipeline.empty()) {
      auto fed = processing::feed_stored_slices(pipeline, folder, vs.settings.channels.size(), first_slice,
                                                [&](std::uint32_t k) { return plan->z_at(k); }, [this] { return run_told_to_stop(); });
      if (!fed) {
        processing_error = fed.error();
        engine.abort();
        return;
      }
      if (run_told_to_stop()) return;  // (the re-feed gave up: the run ends as its stop says)
      log->info("run {}: processing re-fed with the {} stored slices", id, first_slice);
    }
  };
  auto on_document = [&](const acquisition::RunDocument& d) {
    if (opening_document(id, d, "first_slice", first_slice, descriptor, resource, recover_slices)) return;
    const std::string kind(acquisition::document_kind_name(d.kind));
    const json& body = d.body;
    if (d.kind == acquisition::DocumentKind::event) {
      const std::uint32_t k = event_data(body, "slice", 0u);
      record_event(id, kind, body, [&](const StoredDocument& sd) {
        return store_->record_slice(id, {k, event_data(body, "z_um", 0.0), event_time(body), false}, sd);
      }, d.seq);
      {
        std::lock_guard lock(mutex_);
        auto& r = runs_.at(id);
        r.slices_stored = std::max(r.slices_stored, k + 1);
        ++slices_stored_total_;
      }
      show_live(d.frames, nullptr);
      if (!processing_error && d.frames) keep_failure(pipeline.feed(k, d.frames), processing_error, [&] { engine.abort(); });
      return;
    }
    emit(id, kind, body, false, d.seq);
  };

  run_engine(id, engine, *plan, folder, on_document, resuming, processing_error, pipeline, results,
             [](RunRecord&, const acquisition::RunSummary&) {});
}

// The documents that open a run's stream, the same for every kind of run: a start's or resume's first
// unit (`first_key`), the descriptor's and resource's uids kept, and the stored units re-fed (`recover`)
// once a resumed run's stream holds them. True when `d` was handled in full.
bool RunManager::opening_document(const std::string& id, const acquisition::RunDocument& d, const char* first_key, std::uint32_t& first,
                                  std::string& descriptor, std::string& resource, const std::function<void()>& recover) {
  const std::string kind(acquisition::document_kind_name(d.kind));
  const json& body = d.body;
  if (d.kind == acquisition::DocumentKind::start || d.kind == acquisition::DocumentKind::resume) {
    first = body.value(first_key, 0u);
    descriptor = body.value("descriptor", std::string());
    resource = body.value("resource", std::string());
    {
      std::lock_guard lock(mutex_);
      active_->first_slice = first;
    }
    if (d.kind == acquisition::DocumentKind::resume) demote_stops(id);
    emit(id, kind, body, false, d.seq);
    if (d.kind == acquisition::DocumentKind::resume && first > 0) recover();
    return true;
  }
  if (d.kind == acquisition::DocumentKind::descriptor) descriptor = body.value("uid", std::string());
  if (d.kind == acquisition::DocumentKind::resource) {
    resource = body.value("uid", std::string());
    emit(id, kind, body, false, d.seq);
    if (first > 0) recover();  // (a resumed folder whose first session left no start)
    return true;
  }
  return false;
}

void RunManager::record_event(const std::string& id, const std::string& kind, json body,
                              const std::function<Result<void>(const StoredDocument&)>& journal, std::uint64_t acquisition_seq) {
  std::lock_guard lock(emit_mutex_);
  StoredDocument sd;
  sd.seq = ++seq_[id];
  sd.kind = kind;
  sd.body = envelope(kind, sd.seq, id, acquisition_seq, std::move(body));
  if (auto r = journal(sd); !r) log::get("daemon")->error("{}", r.error().describe());
  hub_.publish(id, std::move(sd));
}

// The active run was told to end (the daemon stops, or it was aborted): a long re-feed of its stored
// slices after a resume gives up at once rather than outlast systemd's stop timeout.
bool RunManager::run_told_to_stop() const {
  std::lock_guard lock(mutex_);
  if (stopping_) return true;
  return active_ && (active_->interrupting || (active_->control && active_->control->aborted()));
}

void RunManager::fail_before_start(const std::string& id, const Error& e) {
  log::get("daemon")->error("run {}: {}", id, e.describe());
  set_state(id, kFailed, e);
}

Result<std::shared_lock<std::shared_mutex>> RunManager::lock_instrument_for(const std::string& id) {
  {
    std::unique_lock reopen(instrument_mutex_);
    if (needs_reopen_ || !instrument_) {
      log::get("daemon")->info("reopening the instrument before run {}", id);
      if (auto r = open_instrument_locked(); !r) return fail(r.error().with_context("reopening the instrument"));
    }
  }
  return std::shared_lock(instrument_mutex_);
}

fs::path RunManager::profile_dir() const { return fs::absolute(config_.profile).parent_path(); }

template <class Options>
Options RunManager::engine_options(const std::string& id) const {
  Options eo;
  eo.queue_capacity = config_.engine_queue;
  eo.queue_timeout = config_.engine_queue_timeout;
  eo.max_group = config_.engine_max_group;
  eo.max_durable_latency = config_.engine_max_durable_latency;
  eo.profile_name = instrument_->name;
  eo.run_id = id;
  eo.retry = policy_.retry;
  return eo;
}

void RunManager::start_running(const std::string& id, bool resuming, ProcessingPipeline& pipeline, acquisition::RunControl& control,
                               const std::function<void(Active&, LiveView&)>& attach) {
  {
    std::lock_guard lock(mutex_);
    active_->pipeline = &pipeline;
    active_->control = &control;
    active_->started = Clock::now();
    if (resuming) ++runs_.at(id).resumes;
    std::lock_guard live_lock(live_->mutex);
    attach(*active_, *live_);
  }
  set_state(id, kRunning);
}

RunManager::DetachActive::~DetachActive() {
  std::lock_guard lock(m.mutex_);
  if (m.active_) {
    m.active_->engine = nullptr;
    m.active_->scan_engine = nullptr;
    m.active_->control = nullptr;
    m.active_->pipeline = nullptr;
  }
}

std::unique_ptr<ProcessingPipeline> RunManager::make_pipeline(const std::string& id, std::vector<StepBinding> bindings,
                                                              const fs::path& folder, RunResults& results) {
  auto pipeline = std::make_unique<ProcessingPipeline>(
      std::move(bindings), folder, config_.processing_queue, config_.processing_queue_timeout,
      PipelineCallbacks{[this, id](const std::string& step, const processing::StageProgress& p) {
                          emit(id, "progress", {{"step", step}, {"stage", p.stage}, {"fraction", p.fraction}, {"detail", p.detail}});
                        },
                        [this, id, &results](const StepResult& r) {
                          json body{{"step", r.step}, {"channel", r.channel}, {"files", r.files}, {"seconds", r.seconds},
                                    {"state", r.error ? "failed" : "done"}};
                          if (r.error) body["reason"] = {{"code", errc_name(r.error->code)}, {"message", r.error->message}};
                          {
                            std::lock_guard lock(results.mutex);
                            results.results.push_back(body);
                          }
                          emit(id, "result", body);
                        }});
  pipeline->set_item_delay(config_.processing_delay);
  return pipeline;
}

// processing.offload: slurm: the steps were checked (bound); the run is acquired without them and its
// processing is submitted to Slurm when it has completed (executor_loop).
void RunManager::offload_steps(const std::string& id, std::vector<StepBinding>& bindings) {
  if (!offload_ || bindings.empty()) return;
  bindings.clear();
  std::lock_guard lock(mutex_);
  offload_pending_.insert(id);
}

void RunManager::end_run(const std::string& id, const std::string& final_state, const std::optional<Error>& reason) {
  set_state(id, final_state, reason);
  log::get("daemon")->info("run {} {}{}", id, final_state, reason ? ": " + reason->message : "");
}

std::pair<std::string, std::optional<Error>> RunManager::conclude(const EngineEnd& end, const std::optional<Error>& processing_error,
                                                                  ProcessingPipeline& pipeline) {
  const bool engine_failed = !end.ran;
  const acquisition::RunState st = end.state;
  const std::optional<Error>& engine_error = end.error;
  const bool interrupting = [&] {
    std::lock_guard lock(mutex_);
    return active_->interrupting;
  }();
  if (engine_failed) {
    pipeline.cancel();
    return {kFailed, engine_error};
  }
  if (st == acquisition::RunState::done && !processing_error && !interrupting) {
    pipeline.finish();
    auto res = pipeline.wait();
    bool interrupted_processing = false;
    {
      std::lock_guard lock(mutex_);
      interrupted_processing = active_->interrupting;
    }
    const auto bad = std::find_if(res.begin(), res.end(), [](const StepResult& r) { return r.error.has_value(); });
    if (interrupted_processing && res.empty()) return {kInterrupted, Error{Errc::interrupted, "the daemon stopped during processing (resumable)"}};
    if (bad != res.end()) return {kFailed, *bad->error};
    return {kDone, std::nullopt};
  }
  pipeline.cancel();
  pipeline.wait();
  if (processing_error) return {kFailed, processing_error};
  if (st == acquisition::RunState::interrupted || interrupting) {
    // (The laser-scan engine has no interrupt of its own: the daemon stopped it with abort().)
    if (engine_error && engine_error->code == Errc::interrupted) return {kInterrupted, engine_error};
    return {kInterrupted, Error{Errc::interrupted, engine_error ? "the daemon was stopped; what was acquired is stored (resumable)"
                                                                : "the daemon stopped during processing (resumable)"}};
  }
  if (st == acquisition::RunState::aborted) return {kAborted, engine_error};
  return {kFailed, engine_error};
}

void RunManager::record_outcome_locked(RunRecord& r, const std::string& final_state, const std::optional<Error>& reason,
                                       const std::vector<std::string>& steps, RunResults& results, ProcessingPipeline& pipeline) {
  last_processing_queue_ = pipeline.counters();
  r.report["counters"]["processing_queue"] = queue_json(pipeline.counters());
  json list;
  {
    std::lock_guard lock(results.mutex);
    list = results.results;
  }
  r.report["processing"] = {{"steps", steps}, {"results", list}, {"slices_consumed", pipeline.consumed()}};
  if (is_laser_scan(r)) r.report["processing"]["sectors_consumed"] = pipeline.consumed();
  if (final_state == kFailed && reason) {
    if (reopen_after(reason->code)) needs_reopen_ = true;
    if (policy_.stop_on_failure) {
      held_ = true;
      held_reason_ = fmt::format("run {} failed and the profile says stop_on_failure: {}", r.id, reason->message);
      alerter_->raise("queue_held", {{"message", held_reason_}, {"run_id", r.id}});
    }
  }
}

// ---------------------------------------------------------------------------------------------------
// Laser scans

bool RunManager::is_laser_scan(const RunRecord& rec) {
  return rec.plan_doc.is_object() && rec.plan_doc.value("kind", "") == "laser_scan";
}

hal::LaserScanner* RunManager::scanner_locked() const {
  if (!instrument_) return nullptr;
  auto s = acquisition::find_laser_scanner(*instrument_);
  return s ? *s : nullptr;
}

StepContext RunManager::laser_context(const fs::path& folder) const {
  StepContext ctx;
  ctx.kind = "laser_scan";
  ctx.run_dir = folder;
  // A relative file in a step's parameters (the tunnel design) is relative to the instrument profile's
  // folder (config/ for the simulated tunnel, whose own design_file is relative to it too).
  ctx.base_dir = profile_dir();
  return ctx;
}

namespace {

// Sectors a station's sweep delivers, from the scanner's properties with the plan's settings on top
// (0 when the back end does not say; the first stored sector then tells).
std::uint32_t sectors_per_station(const hal::LaserScanner& scanner, const acquisition::LaserScanPlan& plan) {
  auto value = [&](const std::string& key) -> double {
    for (const auto& [k, v] : plan.settings) {
      if (k == key) return std::strtod(v.c_str(), nullptr);
    }
    auto v = scanner.get(key);
    return v ? hal::as_real(*v) : 0.0;
  };
  const double fov = value("h_fov_deg"), sector = value("sector_deg"), step = value("h_step_deg");
  if (!(fov > 0) || !(sector > 0) || !(step > 0)) return 0;
  const double columns = std::round(fov / step);
  const double per_sector = std::max(1.0, std::round(sector / step));
  return static_cast<std::uint32_t>(std::ceil(columns / per_sector));
}

}  // namespace

ApiResult<json> RunManager::submit_laser_scan(const ConfigNode& doc) {
  acquisition::PlanLimits limits;
  limits.processing = steps_.names();
  auto plan = acquisition::parse_laser_scan_plan(doc, limits);
  if (!plan) return api_fail(plan.error());
  std::uint32_t planned = 0;
  {
    std::shared_lock lock(instrument_mutex_);
    if (!instrument_) return api_fail(Error{Errc::not_initialized, "the instrument is not available"});
    hal::LaserScanner* scanner = scanner_locked();
    if (!scanner) {
      return api_fail(Error{Errc::invalid_argument, fmt::format("the instrument '{}' has no laser scanner: start lithoscand with a laser-scanner "
                                                                "profile (config/sim-tunnel.yaml, config/tunnel-vlp16.yaml)", instrument_->name)});
    }
    acquisition::LaserScanEngine check(*scanner);
    if (auto v = check.validate(*plan); !v) return api_fail(v.error());
    planned = static_cast<std::uint32_t>(plan->stations.size()) * sectors_per_station(*scanner, *plan);
  }
  if (auto b = steps_.bind_all(plan->processing, laser_context({})); !b) return api_fail(as_bad_input(b.error()));
  steps_.absolute_files(plan->processing, profile_dir());
  for (const auto& w : plan->warnings) log::get("daemon")->warn("{}", w);
  RunRecord rec;
  rec.name = plan->name;
  rec.plan_doc = acquisition::to_json(*plan);
  rec.slices_planned = planned;
  return enqueue(std::move(rec), step_names(plan->processing));
}

void RunManager::execute_laser_scan(const std::string& id, const ConfigNode& doc) {
  auto log = log::get("daemon");
  auto fail_run = [&](const Error& e) { fail_before_start(id, e); };
  acquisition::PlanLimits limits;
  limits.processing = steps_.names();
  auto plan = acquisition::parse_laser_scan_plan(doc, limits);
  if (!plan) return fail_run(plan.error());
  const fs::path folder = runs_dir_ / id;
  std::error_code ec;
  const bool resuming = !acquisition::stored_sectors(folder).empty();
  if (!resuming && fs::exists(folder, ec)) fs::remove_all(folder, ec);  // nothing was stored: start afresh

  auto instrument_lock = lock_instrument_for(id);
  if (!instrument_lock) return fail_run(instrument_lock.error());
  hal::LaserScanner* scanner = scanner_locked();
  if (!scanner) return fail_run(Error{Errc::invalid_argument, "the instrument has no laser scanner for a laser scan"});
  acquisition::LaserScanEngine engine(*scanner, engine_options<acquisition::ScanEngineOptions>(id));
  if (auto v = engine.validate(*plan); !v) return fail_run(v.error());
  auto bindings = steps_.bind_all(plan->processing, laser_context(folder));
  if (!bindings) return fail_run(bindings.error());
  offload_steps(id, *bindings);
  RunResults results;
  auto pipeline_ptr = make_pipeline(id, std::move(*bindings), folder, results);
  ProcessingPipeline& pipeline = *pipeline_ptr;
  const DetachActive detach{*this};
  start_running(id, resuming, pipeline, engine.control(), [&](Active& active, LiveView& live) {
    active.scan_engine = &engine;
    live.laser = true;
    live.sector.reset();
    live.frames.reset();
    live.live_map = folder / "results" / "tunnel" / "deviation-map-live.png";
  });

  const auto stations = static_cast<std::uint32_t>(plan->stations.size());
  std::optional<Error> processing_error;
  std::uint32_t first = 0;
  std::string descriptor, resource;  // the uids of the run's descriptor and resource
  // Resumed: journal what the folder holds (a crash can fall between a sector's file and its journal
  // row), then feed processing the stored sectors again, in order.
  auto recover_sectors = [&] {
    const auto stored = acquisition::stored_sectors(folder);
    auto rows = store_->sector_journal(id);
    std::vector<bool> journalled(stored.size(), false);
    if (rows) {
      for (const auto& r : *rows) {
        if (r.index < journalled.size()) journalled[r.index] = true;
      }
    }
    for (std::uint32_t k = 0; k < stored.size(); ++k) {
      if (journalled[k]) continue;
      auto sector = acquisition::read_stored_sector(stored[k]);
      if (!sector) {
        processing_error = sector.error().with_context("re-reading the stored sectors");
        engine.abort();
        return;
      }
      const std::string file = fs::relative(stored[k].file, folder).generic_string();
      const SectorRow row{k, stored[k].station, stored[k].index, sector->points.size(), file, now_utc(), true};
      json data{{"station", row.station},        {"sector", row.sector},          {"sectors_total", nullptr},
                {"sectors_stored", k + 1},       {"points", row.points},          {"points_stored", nullptr},
                {"dropped_returns", nullptr},    {"azimuth_deg", nullptr},        {"file", file}};
      json filled = json::object();
      emit(id, "datum_page", acquisition::datum_page(resource, k + 1, {{"cloud", {{"file", fs::path(file).filename().string()}}}}, data, filled));
      record_event(id, "event", recovered_event(descriptor, k + 1, std::move(data), std::move(filled)),
                   [&](const StoredDocument& sd) { return store_->record_sector(id, row, sd); });
    }
    if (auto fed = processing::feed_stored_sectors(pipeline, folder, static_cast<std::uint32_t>(stored.size()), [this] { return run_told_to_stop(); });
        !fed) {
      processing_error = fed.error();
      engine.abort();
      return;
    }
    if (!pipeline.empty()) log->info("run {}: processing re-fed with the {} stored sectors", id, stored.size());
  };
  auto on_document = [&](const acquisition::RunDocument& d) {
    if (opening_document(id, d, "first_sector", first, descriptor, resource, recover_sectors)) return;
    const std::string kind(acquisition::document_kind_name(d.kind));
    const json& body = d.body;
    if (d.kind == acquisition::DocumentKind::event) {
      const std::uint32_t stored_count = event_data(body, "sectors_stored", 1u);
      const std::uint32_t k = stored_count == 0 ? 0 : stored_count - 1;
      const SectorRow row{k, event_data(body, "station", 0u), event_data(body, "sector", 0u), event_data(body, "points", std::uint64_t{0}),
                          event_data(body, "file", std::string()), event_time(body), false};
      record_event(id, kind, body, [&](const StoredDocument& sd) { return store_->record_sector(id, row, sd); }, d.seq);
      {
        std::lock_guard lock(mutex_);
        auto& r = runs_.at(id);
        r.slices_stored = std::max(r.slices_stored, stored_count);
        const std::uint32_t total = event_data(body, "sectors_total", 0u);
        if (total > 0 && r.slices_planned != total * stations) {
          r.slices_planned = total * stations;  // what the scanner delivers, once it says
          persist(r);
        }
        ++slices_stored_total_;
      }
      show_live(nullptr, d.sector);
      if (!processing_error && d.sector) keep_failure(pipeline.feed_sector(k, d.sector), processing_error, [&] { engine.abort(); });
      return;
    }
    emit(id, kind, body, false, d.seq);
  };

  run_engine(id, engine, *plan, folder, on_document, resuming, processing_error, pipeline, results,
             [](RunRecord& r, const acquisition::ScanSummary& s) {
           r.report["counters"]["frames_dropped"] = s.queue.dropped;
           r.report["counters"]["acquisition_queue"] = queue_json(s.queue);
         });
}

}  // namespace lithoscan::daemon
