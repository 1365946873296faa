// SPDX-License-Identifier: GPL-3.0-or-later
// The one run skeleton: the sequence every run follows, whatever its unit of data (a slice of a z-stack,
// a sector of a laser scan; later a tile or a time point), with the unit behind one small interface,
// RunUnits<Item>. AcquisitionEngine and LaserScanEngine are two RunUnits; run_units() is their run().
//
//   claim the engine -> validate (nothing touched) -> the folder usable? -> disk space -> apply the
//   settings -> create and lock the folder -> open the store -> run.json "running" -> lock the devices,
//   start + descriptor + resource documents (resumed: a resume notice, the first session's go on) -> [writer thread: store, durable, announce] + [this thread: acquire, retried, paused,
//   aborted] -> finishing: drain, close the store, unlock, safe state -> run.json, stop document
//   (interrupted: a suspend notice).
//
// An error before the run starts (before the start document) returns it and leaves nothing behind (a
// folder the skeleton created is removed); after that the run ends done, failed, aborted or
// interrupted and the folder holds what was stored.
//
// Threads: run_units() works on the caller's thread and starts the writer thread; RunUnits::store runs
// on that thread, every other hook on the caller's. Internal to the acquisition module.
#pragma once

#include <string>
#include <string_view>

#include "lithoscan/core/version.hpp"
#include "run_support.hpp"

namespace lithoscan::acquisition::detail {

using Clock = std::chrono::steady_clock;

// The run in progress, as its unit kind sees it.
struct RunContext {
  std::filesystem::path folder;
  bool resume = false;
  RunControl& control;
  RunOutcome& outcome;  // run id, files, warnings and retries the kind adds to
  Clock::time_point started{};
  std::chrono::system_clock::time_point started_wall{};
  DocumentPublisher* publisher = nullptr;  // set once the folder is open
  std::string run_start;   // uid of the run's start document (a resumed run's: the first session's)
  std::string descriptor;  // uid of its descriptor (one stream a run)
  std::string resource;    // uid of its resource document (the file or folder of the external data)

  void publish(DocumentKind kind, nlohmann::json body, std::shared_ptr<const FrameSet> frames = nullptr,
               std::shared_ptr<const PointSector> sector = nullptr) const {
    publisher->publish(kind, std::move(body), std::move(frames), std::move(sector));
  }
  // An event document of the run's descriptor: `data` as its data_keys declare, stamped `at` (when the
  // unit became durable). `external`: {key: {kwarg: value}} for the keys whose data is in the run's
  // resource: a datum_page document goes first, with one datum a key, and the event's data holds its
  // datum id ("<resource uid>/<seq_num>/<key>"), `filled` false. `seq_num` counts the stream's events
  // from 1 (a slice's or sector's position + 1, so a resumed run goes on numbering where it stopped).
  void publish_event(std::uint64_t seq_num, nlohmann::json data, std::chrono::system_clock::time_point at,
                     const nlohmann::json& external, std::shared_ptr<const FrameSet> frames = nullptr,
                     std::shared_ptr<const PointSector> sector = nullptr) const {
    nlohmann::json filled = nlohmann::json::object();
    if (!external.empty()) publish(DocumentKind::datum_page, datum_page(resource, seq_num, external, data, filled));
    const double t = unix_seconds(at);
    nlohmann::json timestamps = nlohmann::json::object();
    for (const auto& [key, value] : data.items()) timestamps[key] = t;
    nlohmann::json body{{"uid", new_uid()},   {"descriptor", descriptor}, {"seq_num", seq_num},
                        {"time", t},          {"data", std::move(data)},  {"timestamps", std::move(timestamps)}};
    if (!filled.empty()) body["filled"] = std::move(filled);
    publish(DocumentKind::event, std::move(body), std::move(frames), std::move(sector));
  }
  [[nodiscard]] double elapsed_s() const { return seconds_since(started); }
};

// How the acquisition loop ended: a device error, a bad unit or storage too slow; or an abort.
struct AcquireEnd {
  std::optional<Error> error;
  bool aborted = false;
};

// The acquisition loop's way to the writer thread: push blocks while the queue is full (back-pressure),
// and a wait longer than the options' queue_timeout fails the run, naming the unit.
template <class Item>
class UnitSink {
 public:
  UnitSink(StorageThread<Item>& storage, const RunEngineOptions& options, std::string_view units)
      : storage_(storage), options_(options), units_(units) {}

  // `what` names the unit in the error ("slice 12", "station 3").
  Result<void> push(Item&& item, const std::string& what) {
    const auto t0 = Clock::now();
    const auto status = storage_.push(std::move(item), options_.queue_timeout);
    wait_times.push_back(seconds_since(t0));
    if (status == QueueStatus::timeout) {
      return fail(Errc::resource_exhausted, "{}: storage did not keep up: the queue of {} {} stayed full for {} ms", what,
                  options_.queue_capacity, units_, options_.queue_timeout.count());
    }
    // (closed cannot happen here: the skeleton closes the queue only after the acquisition loop returned)
    if (status == QueueStatus::closed) return fail(Errc::internal, "{}: the storage queue is closed", what);
    return {};
  }
  [[nodiscard]] bool storage_failed() const { return storage_.failed(); }

  std::vector<double> wait_times;  // seconds each push waited

 private:
  StorageThread<Item>& storage_;
  const RunEngineOptions& options_;
  std::string_view units_;
};

// One kind of run. Item is the unit between acquisition and storage; it has `acquired_at`
// (Clock::time_point, when it was acquired) for the acquired-to-stored timing.
template <class Item>
class RunUnits {
 public:
  virtual ~RunUnits() = default;

  // "engine", "scan engine": the busy message names it. "run", "scan": log lines. "slices", "sectors".
  [[nodiscard]] virtual std::string_view engine_name() const = 0;
  [[nodiscard]] virtual std::string_view run_word() const = 0;
  [[nodiscard]] virtual std::string_view unit_plural() const = 0;

  // 1. The plan against the instrument and the folder's resume state; touches nothing.
  virtual Result<void> validate(const std::filesystem::path& folder, bool resume) = 0;
  // Bytes the run will write (checked against the free space before anything moves).
  [[nodiscard]] virtual double planned_bytes() const = 0;
  // 2. The instrument set up with the plan's settings.
  virtual Result<void> apply() = 0;
  // 3. The folder exists and is locked: open the store (or reopen it when resuming), export the
  // simulator's truth, read back what a resumed run keeps. An error here leaves nothing behind.
  virtual Result<void> open(RunContext& run) = 0;
  // The devices of the run: run.json's instrument snapshot and their counters at the end.
  [[nodiscard]] virtual std::vector<hal::Device*> devices() const = 0;
  // run.json's fields of this kind (kind, plan, settings); the start document's fields of this kind
  // (also those of a resumed run's `resume` notice: where it continues), and the descriptor's (name,
  // data_keys, ...; the skeleton adds uid, run_start and time).
  virtual void describe(nlohmann::json& report) const = 0;
  [[nodiscard]] virtual nlohmann::json start_document() const = 0;
  [[nodiscard]] virtual nlohmann::json descriptor_document() const = 0;
  // The resource document's spec, resource_path (relative to the run folder) and resource_kwargs (the
  // skeleton adds uid, root, path_semantics and run_start).
  [[nodiscard]] virtual nlohmann::json resource_document() const = 0;
  virtual void lock_devices(bool locked) = 0;
  // The writer thread: make one unit durable, then announce it (run.publish).
  virtual Result<void> store(Item& item, RunContext& run) = 0;
  // Group commit (RunEngineOptions::max_group > 1): make the units durable together, then announce
  // each. A kind whose units are files of their own (the laser scan's sectors) does not group: the
  // writer hands it one unit at a time, as before.
  [[nodiscard]] virtual bool groups_units() const { return false; }
  virtual Result<void> store_group(std::span<Item> items, RunContext& run) {
    for (auto& item : items) {
      if (auto r = store(item, run); !r) return r;
    }
    return {};
  }
  // The acquisition loop, on the caller's thread: every unit pushed through `sink`.
  virtual AcquireEnd acquire(RunContext& run, UnitSink<Item>& sink) = 0;
  // After the writer drained: close the store (and merge), given whether storage succeeded.
  virtual Result<void> close(RunContext& run, bool storage_ok) = 0;
  // The devices' state after a run (the laser shutter closed ...), once they are unlocked.
  virtual void safe_state() = 0;
  // "after 12 of 40 slices", for the messages.
  [[nodiscard]] virtual std::string counted() const = 0;
  // The end: run.json's counters and files, the stop document's counts and num_events.
  virtual void conclude(nlohmann::json& report, nlohmann::json& stop, const RunContext& run) = 0;
  // Timings the kind measured itself (e.g. "acquire_slice"), merged into report["timings"].
  [[nodiscard]] virtual nlohmann::json timings() const { return nlohmann::json::object(); }
};

// The run: see the top of this file. `engine` is the engine's state and controls (EngineControls::core).
template <class Item>
Result<void> run_units(EngineControls::Core engine, RunUnits<Item>& units, const RunEngineOptions& options,
                       const std::filesystem::path& folder, const DocumentCallback& on_document, RunOptions run_options,
                       RunOutcome& outcome) {
  namespace fs = std::filesystem;
  auto log = log::get("acquisition");
  auto& state = engine.state;
  auto& control = engine.control;
  auto set_queue = [&](std::function<QueueCounters()> counters) {
    std::lock_guard lock(engine.queue_mutex);
    engine.queue_counters = std::move(counters);
  };
  if (auto claimed = claim_engine(state, units.engine_name()); !claimed) return fail(claimed.error());
  control.reset();
  auto back_to_idle = [&](Error e) {
    state = RunState::idle;
    return fail(std::move(e));
  };

  // 1. Validate everything before anything moves or is written.
  if (auto v = units.validate(folder, run_options.resume); !v) return back_to_idle(v.error());
  if (auto r = check_run_folder(folder, run_options.resume); !r) return back_to_idle(r.error());
  if (auto free = free_disk_bytes(folder); free && static_cast<double>(*free) < units.planned_bytes()) {
    return back_to_idle(Error{Errc::resource_exhausted, fmt::format("{}: the run needs {:.1f} MB but only {:.1f} MB are free",
                                                                    folder.string(), units.planned_bytes() / 1e6,
                                                                    static_cast<double>(*free) / 1e6)});
  }
  // 2. Set the instrument up.
  if (auto r = units.apply(); !r) return back_to_idle(r.error());
  // 3. The folder: created, locked (`lithoscan process` and a second engine on it are refused), opened.
  std::error_code ec;
  const bool created_folder = !fs::exists(folder, ec);
  if (created_folder) {
    fs::create_directories(folder, ec);
    if (ec) return back_to_idle(Error{Errc::io_error, fmt::format("{}: cannot create the folder: {}", folder.string(), ec.message())});
  }
  auto folder_lock = try_lock_file(folder / "run.lock");
  if (!folder_lock) return back_to_idle(folder_lock.error().with_context("the run folder is in use"));

  outcome.run_id = options.run_id.empty() ? new_run_id() : options.run_id;
  outcome.folder = folder;
  RunContext run{folder, run_options.resume, control, outcome, Clock::now(), std::chrono::system_clock::now(), nullptr, {}, {}, {}};
  if (auto r = units.open(run); !r) {
    folder_lock = {};
    if (created_folder) fs::remove_all(folder, ec);
    return back_to_idle(r.error());
  }

  // Documents: sequence numbers continue across a resume (events.jsonl keeps every document), and so
  // do the start and descriptor of the first session.
  const fs::path events_path = folder / "events.jsonl";
  const StoredStream stored = run_options.resume ? read_stored_stream(events_path) : StoredStream{};
  if (stored.stopped) {
    if (auto r = reopen_stopped_stream(events_path); !r) log->warn("{}", r.error().describe());
  }
  DocumentPublisher publisher(events_path, outcome.run_id, on_document, stored.documents);
  run.publisher = &publisher;

  nlohmann::json report;
  report["format"] = "lithoscan-run";
  report["version"] = 1;
  report["run_id"] = outcome.run_id;
  report["software"] = {{"name", kProjectName}, {"version", kVersion}};
  report["profile"] = options.profile_name;
  units.describe(report);
  report["instrument"] = nlohmann::json::array();
  for (const auto* d : units.devices()) report["instrument"].push_back(device_json(*d));
  report["warnings"] = outcome.warnings;
  report["started"] = utc_timestamp(run.started_wall);
  report["state"] = "running";
  if (auto r = write_file_atomic(folder / "run.json", report.dump(2) + "\n"); !r) log->warn("{}", r.error().describe());

  units.lock_devices(true);
  nlohmann::json start = units.start_document();
  start["folder"] = folder.string();
  start["warnings"] = outcome.warnings;
  const double started_s = unix_seconds(run.started_wall);
  if (!stored.run_start.empty() && !stored.descriptor.empty() && !stored.resource.empty()) {
    // A resumed run keeps its one start, descriptor and resource; this notice says where it continues.
    run.run_start = stored.run_start;
    run.descriptor = stored.descriptor;
    run.resource = stored.resource;
    start["run_start"] = run.run_start;
    start["descriptor"] = run.descriptor;
    start["resource"] = run.resource;
    start["time"] = started_s;
    run.publish(DocumentKind::resume, std::move(start));
  } else {
    run.run_start = new_uid();
    start["uid"] = run.run_start;
    start["time"] = started_s;
    start["resumed"] = run_options.resume;  // (a resumed folder whose first session left no start)
    start["profile"] = options.profile_name;
    start["versions"] = {{"lithoscan", kVersion}, {"documents", kDocumentsVersion}};
    run.publish(DocumentKind::start, std::move(start));
    nlohmann::json descriptor = units.descriptor_document();
    run.descriptor = new_uid();
    descriptor["uid"] = run.descriptor;
    descriptor["run_start"] = run.run_start;
    descriptor["time"] = started_s;
    run.publish(DocumentKind::descriptor, std::move(descriptor));
    nlohmann::json resource = units.resource_document();
    run.resource = new_uid();
    resource["uid"] = run.resource;
    resource["root"] = folder.string();
    resource["path_semantics"] = "posix";
    resource["run_start"] = run.run_start;
    run.publish(DocumentKind::resource, std::move(resource));
  }
  for (const auto& w : outcome.warnings) log->warn("{}", w);
  state = RunState::running;

  // 4. The writer thread (store, make durable, then announce) and the acquisition loop on this one.
  std::vector<double> write_times, latency_times;
  StorageThread<Item> storage(
      options.queue_capacity,
      [&](std::span<Item> items) -> Result<void> {
        const auto t0 = Clock::now();
        if (auto r = items.size() == 1 ? units.store(items.front(), run) : units.store_group(items, run); !r) return r;
        const double per_unit = seconds_since(t0) / static_cast<double>(items.size());
        for (const auto& item : items) {
          write_times.push_back(per_unit);
          const double latency = seconds_since(item.acquired_at);
          latency_times.push_back(latency);
          // The bound on durability: a unit announced later than this after it was acquired fails
          // the run (the storage cannot keep the promise), naming the figure.
          if (options.max_durable_latency.count() > 0 && latency * 1000.0 > static_cast<double>(options.max_durable_latency.count())) {
            return fail(Errc::resource_exhausted, "storage too slow: a {} was durable {:.0f} ms after it was acquired (limit {} ms, engine.max_durable_latency_ms)",
                        units.unit_plural().substr(0, units.unit_plural().size() - 1), latency * 1000.0, options.max_durable_latency.count());
          }
        }
        return {};
      },
      units.groups_units() ? options.max_group : 1);
  UnitSink<Item> sink(storage, options, units.unit_plural());
  set_queue([&storage] { return storage.counters(); });
  AcquireEnd acquired = units.acquire(run, sink);
  // A device that the safe state stopped under an abort (stop-all) reports Errc::aborted: that is the
  // abort, not a device failure.
  if (acquired.error && acquired.error->code == Errc::aborted && control.aborted()) acquired = AcquireEnd{std::nullopt, true};

  // 5. Finishing: drain and store what was acquired, close, release the instrument.
  state = RunState::finishing;
  storage.finish();
  set_queue(nullptr);
  std::optional<Error> storage_error = storage.error();
  if (auto r = units.close(run, !storage_error); !r && !storage_error) storage_error = r.error();
  units.lock_devices(false);
  units.safe_state();

  outcome.queue = storage.counters();
  outcome.wall_s = run.elapsed_s();
  auto end = end_of_run(storage_error, acquired.error, acquired.aborted, control.interrupted(), units.counted());
  outcome.state = end.state;
  outcome.error = std::move(end.error);
  report["state"] = run_state_name(outcome.state);
  report["exit_status"] = exit_status(outcome.state);
  if (outcome.error) report["reason"] = {{"code", errc_name(outcome.error->code)}, {"message", outcome.error->message}};
  report["ended"] = utc_timestamp(std::chrono::system_clock::now());
  report["wall_s"] = outcome.wall_s;
  nlohmann::json stop = {{"wall_s", outcome.wall_s}};
  units.conclude(report, stop, run);
  report["counters"]["retries"] = outcome.retries;
  report["counters"]["queue_capacity"] = outcome.queue.capacity;
  report["counters"]["queue_high_water"] = outcome.queue.high_water;
  report["counters"]["queue_push_timeouts"] = outcome.queue.push_timeouts;
  nlohmann::json device_counters = nlohmann::json::object();  // frames, packets, retries ... at the end
  for (const auto* d : units.devices()) {
    nlohmann::json c = nlohmann::json::object();
    for (const auto& counter : d->counters()) c[counter.name] = counter.value;
    device_counters[d->name()] = std::move(c);
  }
  report["device_counters"] = std::move(device_counters);
  nlohmann::json timings = units.timings();
  const std::string unit(units.unit_plural().substr(0, units.unit_plural().size() - 1));
  timings["queue_wait"] = timing_stats(sink.wait_times);
  timings["write_" + unit] = timing_stats(write_times);
  timings["acquired_to_stored"] = timing_stats(latency_times);  // the durability latency
  {
    std::vector<double> groups(storage.group_sizes().begin(), storage.group_sizes().end());
    auto g = timing_stats(std::move(groups));  // (sizes, not seconds: the keys say _s)
    timings["group_commit"] = {{"max_group", units.groups_units() ? options.max_group : std::size_t{1}}, {"groups", g["count"]}, {"median_units", g.value("median_s", 0.0)},
                               {"max_units", g.value("max_s", 0.0)}};
  }
  report["timings"] = std::move(timings);
  report["run_start"] = run.run_start;  // the uid of the run's start document
  conclude_run(outcome, std::move(report), folder, events_path, std::move(stop), run.run_start, publisher, units.run_word());
  state = outcome.state;
  return {};
}

}  // namespace lithoscan::acquisition::detail
