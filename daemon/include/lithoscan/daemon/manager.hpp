// SPDX-License-Identifier: GPL-3.0-or-later
// RunManager: the daemon's centre. It owns the instrument, the run store, the event hub and the run
// executor: submitted plans are validated and queued in SQLite; one executor thread runs them one at a
// time, in order, each through an AcquisitionEngine (z-stacks) or a LaserScanEngine (laser scans) into
// <storage>/runs/<id>/, with its processing on a ProcessingPipeline. Every document of a run (the engine's, the processing's and the daemon's state
// changes) gets a stream sequence number, is stored, then published to the event streams.
//
// After a crash the store still says "running": at start-up such a run is queued again and resumed
// from its next slice or sector (its processing re-fed from the stored ones), or marked interrupted
// when its plan says `resume: false`. shutdown() (SIGTERM) finishes and stores the slice or sector in
// progress and marks the run interrupted, which start-up resumes the same way.
//
// Threads: the API methods may be called from any thread; the executor thread runs the runs; the
// engine's writer thread and the pipeline's thread call back into it.
#pragma once

#include <atomic>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/acquisition/laser_scan.hpp"
#include "lithoscan/acquisition/live.hpp"
#include "lithoscan/daemon/config.hpp"
#include "lithoscan/daemon/hub.hpp"
#include "lithoscan/daemon/store.hpp"
#include "lithoscan/processing/runner/pipeline.hpp"
#include "lithoscan/processing/runner/steps.hpp"

namespace lithoscan::daemon {

class Alerter;

// The processing runner's parts the daemon wires up (processing/runner).
using processing::PipelineCallbacks;
using processing::ProcessingPipeline;
using processing::register_builtin_steps;
using processing::StepBinding;
using processing::StepContext;
using processing::StepRegistrar;
using processing::StepRegistry;
using processing::StepResult;

// An error with what the API should add to its JSON body (allowed values, limits).
struct ApiError {
  Error error;
  nlohmann::json detail = nlohmann::json::object();
};
template <class T>
using ApiResult = std::expected<T, ApiError>;

class SlurmOffload;

class RunManager {
 public:
  // Opens the store in config.storage, the instrument of `profile`, and recovers interrupted runs.
  // `register_steps` fills the processing steps plans may name (lithoscand: register_processing_steps).
  static Result<std::unique_ptr<RunManager>> create(const DaemonConfig& config, const ConfigNode& profile,
                                                    StepRegistrar register_steps = register_builtin_steps);
  ~RunManager();
  RunManager(const RunManager&) = delete;
  RunManager& operator=(const RunManager&) = delete;

  void start();     // the executor thread
  void shutdown();  // interrupts the run in progress (its current slice is stored) and stops the executor

  // Runs. `body` is a plan as JSON (strict) or YAML.
  ApiResult<nlohmann::json> submit(std::string_view body, bool is_json);
  nlohmann::json list(std::string_view state_filter) const;
  ApiResult<nlohmann::json> get(const std::string& id) const;
  ApiResult<nlohmann::json> abort(const std::string& id);
  ApiResult<nlohmann::json> pause(const std::string& id);
  ApiResult<nlohmann::json> resume(const std::string& id);
  ApiResult<nlohmann::json> journal(const std::string& id) const;
  // Runs processing steps again on a run that has ended (`body`: {steps: [...]} as a plan writes them;
  // absent: the plan's), from its stored slices or sectors, on a thread of its own: 202 at once, then
  // `progress` and `result` documents on the run's stream and the results in its report
  // (`reprocessing`). One at a time; 409 while the run or another reprocessing is going.
  ApiResult<nlohmann::json> process(const std::string& id, const nlohmann::json& body);
  ApiResult<std::filesystem::path> folder(const std::string& id) const;
  nlohmann::json queue() const;
  nlohmann::json release_queue();
  nlohmann::json steps() const;

  // Devices and properties (writes validated by the property model; refused during a run).
  nlohmann::json devices() const;
  ApiResult<nlohmann::json> device(const std::string& name) const;
  ApiResult<nlohmann::json> property(const std::string& device, const std::string& property) const;
  ApiResult<nlohmann::json> set_property(const std::string& device, const std::string& property, const nlohmann::json& value);

  // The newest slice of `channel` (empty: the first) as PNG, or not_found before the first slice.
  // During a laser scan: the newest sector seen from above (`channel` empty or "plan"), or the tunnel
  // step's live deviation map ("deviation").
  // The bytes are shared with the cache (ten consoles fetching one slice: one encoding, no copies).
  using SharedBytes = std::shared_ptr<const std::string>;
  ApiResult<SharedBytes> live_png(const std::string& channel);

  // Live mode (live_mode.cpp): body {on, channel | channels}. Refused (busy, 409) while a run holds the
  // devices; a run submitted while live is on stays queued until live mode is turned off.
  ApiResult<nlohmann::json> set_live(const nlohmann::json& body);
  nlohmann::json live_state() const;
  // The next live-stream message after (generation, frame id): a frame, or a change of the live state;
  // nullopt at the timeout (the stream then sends a keep-alive). `generation`: the scan the stream
  // follows (LiveScans are numbered from 1), 0 when it knows live is off, kLiveUnknown at first.
  static constexpr std::uint64_t kLiveUnknown = ~std::uint64_t{0};
  struct LiveMessage {
    std::string event;  // "frame", "live" (the state changed) or "end" (the daemon is stopping)
    nlohmann::json data;
    std::uint64_t generation = 0;
    std::uint64_t frame_id = 0;
  };
  std::optional<LiveMessage> wait_live(std::uint64_t generation, std::uint64_t frame_id, std::chrono::milliseconds timeout);
  // The newest live frame of `channel` (empty: the first) as PNG, with its id; marks it shown.
  ApiResult<std::pair<std::uint64_t, SharedBytes>> live_frame_png(const std::string& channel);
  // The newest live frame's pixels as they came from the detector (for the Python client's snap()):
  // the bytes (little-endian, row-major) and {id, channel, width, height, dtype, bits, z_um, acquired_unix_us}.
  struct RawFrame {
    SharedBytes bytes;
    nlohmann::json meta;
  };
  ApiResult<RawFrame> live_frame_raw(const std::string& channel);
  // The newest live frame of `channel` as 8-bit grey (the stretch of frame.png, its percentiles from one
  // pixel of each block),
  // reduced by an integer bin so that its larger side is at least `max_side` (0: full resolution); meta
  // {id, channel, width, height, frame_width, frame_height, bin, z_um, acquired_unix_us}. Marks it shown.
  ApiResult<RawFrame> live_frame_grey(const std::string& channel, std::uint32_t max_side);
  // Stop-all: live mode off, the active run aborted, the queue held, and every device in its safe state
  // before the answer (docs/safety.md); the answer lists what each device did.
  nlohmann::json stop_all();
  // Every device of the instrument takes its safe state now (the run lock does not apply); the report
  // per device. `trigger` is logged ("stop-all", "shutdown").
  nlohmann::json apply_safe_state(std::string_view trigger);

  // The audit log (SQLite, docs/api.md#audit-log): one change made through the API. Never blocks for long;
  // a failure to record is logged.
  void audit(const std::string& actor, const std::string& action, const std::string& target, const std::string& old_value,
             const std::string& new_value, int status);
  ApiResult<nlohmann::json> audit_log(std::int64_t after_id, std::size_t limit) const;

  // Data lifecycle (retention.cpp, docs/safety.md#data-lifecycle). The finished runs the policy would
  // delete, with the reason and the size, and those it keeps that it would otherwise delete (unfetched);
  // `apply` deletes them (their records stay, marked deleted).
  ApiResult<nlohmann::json> retention(bool apply);
  // Moves a finished run's folder to retention.archive_to and records where; files are then served
  // from there while it is mounted.
  ApiResult<nlohmann::json> archive(const std::string& id);
  // A file of the run was downloaded (retention keeps unfetched runs unless told otherwise).
  void note_fetched(const std::string& id);

  // Queues an alert (alerts.hpp); never blocks.
  void raise_alert(const std::string& event, nlohmann::json body);

  nlohmann::json health() const;
  // Prometheus text for the run, queue and device metrics.
  std::string metrics() const;

  [[nodiscard]] EventHub& hub() noexcept { return hub_; }
  [[nodiscard]] const RunStore& store() const noexcept { return *store_; }
  [[nodiscard]] bool has_run(const std::string& id) const;

 private:
  RunManager(DaemonConfig config, ConfigNode profile, StepRegistrar register_steps);
  struct Active;
  struct LiveView;
  struct RunResults {
    std::mutex mutex;
    nlohmann::json results = nlohmann::json::array();
  };

  Result<void> open_instrument_locked();
  void recover();
  ApiResult<nlohmann::json> hold(const std::string& id, bool pause);  // pause or resume
  void executor_loop();
  void execute(const std::string& id);
  void execute_laser_scan(const std::string& id, const ConfigNode& doc);
  void fail_before_start(const std::string& id, const Error& e);
  [[nodiscard]] bool run_told_to_stop() const;
  void catch_up_documents(const std::string& id, const std::filesystem::path& events);
  void end_document_stream(const RunRecord& r, const Error& reason);  // at start-up: a run not resumed
  void demote_stops(const std::string& id);                           // a resumed run's earlier stop
  bool opening_document(const std::string& id, const acquisition::RunDocument& d, const char* first_key, std::uint32_t& first,
                        std::string& descriptor, std::string& resource, const std::function<void()>& recover);
  // A stored slice's or sector's `event` document: journalled by `journal` with it in one transaction,
  // then published (the journal row and the event are durable before any client sees them).
  // `acquisition_seq`: the document's number in the run folder's events.jsonl (0: none, a document the
  // daemon wrote itself).
  void record_event(const std::string& id, const std::string& kind, nlohmann::json body,
                    const std::function<Result<void>(const StoredDocument&)>& journal, std::uint64_t acquisition_seq = 0);
  void show_live(std::shared_ptr<const FrameSet> frames, std::shared_ptr<const PointSector> sector);  // newest wins
  // Reopens the instrument when a device failure asked for it, then holds it shared for a run.
  Result<std::shared_lock<std::shared_mutex>> lock_instrument_for(const std::string& id);
  std::filesystem::path profile_dir() const;  // where a relative file in a step's parameters is
  // Clears active_'s engine and pipeline pointers when a run's execution leaves scope.
  struct DetachActive {
    RunManager& m;
    ~DetachActive();
  };
  ApiResult<nlohmann::json> enqueue(RunRecord rec, const std::vector<std::string>& processing);
  ApiResult<nlohmann::json> submit_laser_scan(const ConfigNode& doc);
  hal::LaserScanner* scanner_locked() const;  // instrument_mutex_ held
  StepContext laser_context(const std::filesystem::path& folder) const;
  std::unique_ptr<ProcessingPipeline> make_pipeline(const std::string& id, std::vector<StepBinding> bindings,
                                                    const std::filesystem::path& folder, RunResults& results);
  // What both executors set in their engine's options (queues, retries, names); defined in manager.cpp.
  template <class Options>
  Options engine_options(const std::string& id) const;
  // Shows the run's engine, its controls and the pipeline to the API (`attach` sets active_'s engine and
  // the live view, under both locks), counts a resume, then marks the run running.
  void start_running(const std::string& id, bool resuming, ProcessingPipeline& pipeline, acquisition::RunControl& control,
                     const std::function<void(Active&, LiveView&)>& attach);
  // How an engine's run() ended: it ran (to a final state, maybe with an error) or it failed to run.
  struct EngineEnd {
    bool ran = false;
    acquisition::RunState state = acquisition::RunState::failed;
    std::optional<Error> error;
  };
  template <class Summary>
  static EngineEnd engine_end(const Result<Summary>& s) {
    if (!s) return {false, acquisition::RunState::failed, s.error()};
    return {true, s->state, s->error};
  }
  // The final state of a run from its engine's end and its processing (finishing or cancelling it).
  std::pair<std::string, std::optional<Error>> conclude(const EngineEnd& end, const std::optional<Error>& processing_error,
                                                        ProcessingPipeline& pipeline);
  void end_run(const std::string& id, const std::string& final_state, const std::optional<Error>& reason);
  void record_outcome_locked(RunRecord& r, const std::string& final_state, const std::optional<Error>& reason,
                             const std::vector<std::string>& steps, RunResults& results, ProcessingPipeline& pipeline);
  // The end of an engine's run (z-stack or laser scan): its summary's counters and timings into the
  // record, with `stored` slices or sectors and `extra(record, summary)` for what only that kind has; the
  // outcome; end_run. Defined in manager.cpp, where both executors use it.
  template <class Summary, class Extra>
  void settle(const std::string& id, const Result<Summary>& summary, std::uint32_t stored, const std::string& final_state,
              const std::optional<Error>& reason, const std::vector<std::string>& steps, RunResults& results,
              ProcessingPipeline& pipeline, Extra&& extra);
  // Either kind of run, once its engine and pipeline are set up: the engine's run(), then conclude()
  // and settle(). Defined in manager.cpp, where both executors use it.
  template <class Engine, class Plan, class Extra>
  void run_engine(const std::string& id, Engine& engine, const Plan& plan, const std::filesystem::path& folder,
                  const acquisition::DocumentCallback& on_document, bool resuming, const std::optional<Error>& processing_error,
                  ProcessingPipeline& pipeline, RunResults& results, Extra&& extra);
  static bool is_laser_scan(const RunRecord& rec);
  void set_state(const std::string& id, const std::string& state, std::optional<Error> reason = {});
  // One document of the run's event stream: {kind, seq, run_id, [acquisition_seq], doc: body}.
  void emit(const std::string& id, std::string_view kind, nlohmann::json body, bool terminal = false, std::uint64_t acquisition_seq = 0);
  void persist(const RunRecord& rec);
  void offload_steps(const std::string& id, std::vector<StepBinding>& bindings);
  nlohmann::json run_json(const RunRecord& rec) const;  // mutex_ held

  DaemonConfig config_;
  ConfigNode profile_;
  acquisition::RunPolicy policy_;
  StepRegistry steps_;
  std::unique_ptr<RunStore> store_;
  std::unique_ptr<Alerter> alerter_;  // created with the manager; raise() never blocks
  // processing.offload: slurm (offload.hpp); destroyed first, its thread calls emit() and persist().
  std::unique_ptr<SlurmOffload> offload_;
  std::set<std::string> offload_pending_;  // runs acquired without their steps, guarded by mutex_
  mutable std::mutex lifecycle_mutex_;
  std::map<std::string, RunLifecycle> lifecycle_;  // guarded by lifecycle_mutex_; mirrored in the store
  std::jthread retention_thread_;                  // retention.apply_every_h > 0
  EventHub hub_;
  std::filesystem::path runs_dir_;

  mutable std::shared_mutex instrument_mutex_;  // unique: (re)opening; shared: using
  std::optional<acquisition::Instrument> instrument_;
  bool needs_reopen_ = false;

  mutable std::mutex mutex_;  // guards runs_, active_, held_, stopping_, counters
  std::condition_variable cv_;
  std::map<std::string, RunRecord, std::less<>> runs_;
  std::unique_ptr<Active> active_;
  bool held_ = false;
  std::string held_reason_;
  bool stopping_ = false;
  std::uint64_t slices_stored_total_ = 0;
  std::uint64_t retries_total_ = 0;
  QueueCounters last_acquisition_queue_{}, last_processing_queue_{};

  std::mutex emit_mutex_;  // orders sequence numbers, store writes and publication
  std::map<std::string, std::uint64_t, std::less<>> seq_;

  std::unique_ptr<LiveView> live_;

  // Live mode: live_scan_ under mutex_ (the executor starts no run while it is set); set_live calls are
  // serialised by live_control_mutex_; live_cv_ wakes the live streams on a change of state.
  std::mutex live_control_mutex_;
  std::shared_ptr<acquisition::LiveScan> live_scan_;
  std::uint64_t live_generation_ = 0;
  std::condition_variable live_cv_;
  struct LivePng {
    std::uint64_t generation = 0, id = 0;
    std::string channel;
    SharedBytes png;
  };
  std::mutex live_png_mutex_;
  LivePng live_png_;
  struct LiveGrey {
    std::uint64_t generation = 0, id = 0;
    std::uint32_t bin = 0;
    std::string channel;
    RawFrame grey;
  };
  std::mutex live_grey_mutex_;
  LiveGrey live_grey_;  // the newest grey frame served, for the next client asking the same
  // The live scan now (null when live mode is off) and its generation, taken under mutex_.
  std::pair<std::shared_ptr<acquisition::LiveScan>, std::uint64_t> live_scan_now() const;
  std::atomic<std::uint64_t> safe_states_{0};  // times the safe state was applied (/metrics)
  std::thread executor_;

  struct Reprocessing;  // POST /runs/{id}/process in progress (guarded by mutex_)
  std::unique_ptr<Reprocessing> reprocessing_;
};

}  // namespace lithoscan::daemon
