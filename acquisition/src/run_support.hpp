// SPDX-License-Identifier: GPL-3.0-or-later
// Pieces both engines (z-stack and laser scan) use for run folders: run ids, timing statistics, the
// device snapshot of run.json, the document stream and the end of a run. Internal to the acquisition
// module.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <random>
#include <thread>
#include <span>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/documents.hpp"
#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/run_control.hpp"
#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/hal/device.hpp"

namespace lithoscan::acquisition::detail {

inline std::string new_run_id() {
  std::random_device rd;
  const std::uint64_t a = (static_cast<std::uint64_t>(rd()) << 32) ^ rd();
  return fmt::format("{:012x}", a & 0xFFFFFFFFFFFFULL);
}

// count, median, p99, max and mean of durations in seconds.
inline nlohmann::json timing_stats(std::vector<double> v) {
  if (v.empty()) return nlohmann::json{{"count", 0}};
  std::sort(v.begin(), v.end());
  auto q = [&](double p) { return v[static_cast<std::size_t>(std::lround(p * static_cast<double>(v.size() - 1)))]; };
  double sum = 0;
  for (double x : v) sum += x;
  return nlohmann::json{{"count", v.size()}, {"median_s", q(0.5)}, {"p99_s", q(0.99)}, {"max_s", v.back()},
                        {"mean_s", sum / static_cast<double>(v.size())}};
}

// {name, role, backend, properties: {name: value}}
inline nlohmann::json device_json(const hal::Device& d) {
  nlohmann::json props = nlohmann::json::object();
  for (const auto& p : d.properties()) {
    std::visit([&](const auto& v) { props[p.spec.name] = v; }, p.value);
  }
  return {{"name", d.name()}, {"role", hal::role_name(d.role())}, {"backend", d.backend()}, {"properties", props}};
}

// run.json's exit_status for a final state.
inline const char* exit_status(RunState s) {
  return s == RunState::done                                      ? "success"
         : s == RunState::aborted || s == RunState::interrupted ? "abort"
                                                                : "fail";
}

// The run's document stream: numbers each document, appends it to events.jsonl (flushed) and hands it
// to the callback, one at a time (any thread may publish). Numbering continues after `seq_start`
// documents (a resumed run).
class DocumentPublisher {
 public:
  DocumentPublisher(const std::filesystem::path& events_file, std::string run_id, const DocumentCallback& callback,
                    std::uint64_t seq_start = 0)
      : events_(events_file, std::ios::app), run_id_(std::move(run_id)), callback_(callback), seq_(seq_start) {}

  void publish(DocumentKind kind, nlohmann::json body, std::shared_ptr<const FrameSet> frames = nullptr,
               std::shared_ptr<const PointSector> sector = nullptr) {
    std::lock_guard lock(mutex_);
    RunDocument d;
    d.kind = kind;
    d.seq = ++seq_;
    d.run_id = run_id_;
    d.body = std::move(body);
    d.frames = std::move(frames);
    d.sector = std::move(sector);
    events_ << d.to_json().dump() << '\n';
    events_.flush();
    if (callback_) callback_(d);
  }
  void close() {
    std::lock_guard lock(mutex_);
    events_.close();
  }

 private:
  std::ofstream events_;
  std::string run_id_;
  const DocumentCallback& callback_;
  std::mutex mutex_;
  std::uint64_t seq_ = 0;
};

// Claims an engine for a run: from any state but validating, running or finishing (busy, `engine`
// naming it in the message) to validating.
inline Result<void> claim_engine(std::atomic<RunState>& state, std::string_view engine) {
  RunState current = state.load();
  do {
    if (current == RunState::validating || current == RunState::running || current == RunState::finishing) {
      return fail(Errc::busy, "the {} is already running a plan", engine);
    }
  } while (!state.compare_exchange_weak(current, RunState::validating));
  return {};
}

// The end of a run, the same for both engines: `report` (with the summary's warnings) becomes run.json
// and the summary's report, run.json and events.jsonl join its files, and the stop document (`stop`: the
// kind's counts; uid, the link to `run_start`, the exit status, state, time and reason are added here) is
// published -- a `suspend` notice instead when the run was interrupted -- and the stream closed. A run that did not end done is logged with its reason (`what`: "run" or "scan").
template <class Summary>
void conclude_run(Summary& summary, nlohmann::json report, const std::filesystem::path& folder,
                  const std::filesystem::path& events_path, nlohmann::json stop, const std::string& run_start,
                  DocumentPublisher& publisher, std::string_view what) {
  auto log = log::get("acquisition");
  report["warnings"] = summary.warnings;
  summary.report = report;
  if (auto r = write_file_atomic(folder / "run.json", report.dump(2) + "\n"); !r) log->error("{}", r.error().describe());
  summary.files.push_back(folder / "run.json");
  summary.files.push_back(events_path);
  // An interrupted run is not over (it can be resumed): a `suspend` notice, and the one stop document
  // comes when a later session ends it.
  const auto now = std::chrono::system_clock::now();
  if (summary.state == RunState::interrupted) {
    nlohmann::json suspend = stop;
    suspend["state"] = run_state_name(summary.state);
    suspend["time"] = unix_seconds(now);
    if (summary.error) suspend["reason"] = summary.error->message;
    publisher.publish(DocumentKind::suspend, std::move(suspend));
  } else {
    stop["uid"] = new_uid();
    stop["run_start"] = run_start;
    stop["exit_status"] = report["exit_status"];
    stop["state"] = run_state_name(summary.state);
    stop["time"] = unix_seconds(now);
    stop["reason"] = summary.error ? summary.error->message : std::string();
    if (summary.error) stop["reason_code"] = errc_name(summary.error->code);
    publisher.publish(DocumentKind::stop, std::move(stop));
  }
  publisher.close();
  if (summary.error) {
    log->log(summary.state == RunState::aborted ? spdlog::level::warn : spdlog::level::err, "{} {}: {}", what, summary.run_id,
             summary.error->describe());
  }
}


// A run resumed after a session that ended it (a failed run continued with --resume, processing
// interrupted after the acquisition): that session's stop becomes a `suspend` notice in events.jsonl
// (same place and number), so the run keeps one stop, the one its last session writes.
inline Result<void> reopen_stopped_stream(const std::filesystem::path& events_file) {
  std::ifstream in(events_file);
  std::string line, out;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (!j.is_discarded() && j.is_object() && j.value("kind", "") == "stop") {
      j["kind"] = "suspend";
      if (j.contains("doc") && j["doc"].is_object()) j["doc"].erase("uid");
      line = j.dump();
    }
    out += line;
    out += '\n';
  }
  in.close();
  return write_file_atomic(events_file, out);
}

// The run folder of a new run must be absent or empty (runs never overwrite); a resumed run's folder
// must be a folder. Touches nothing.
inline Result<void> check_run_folder(const std::filesystem::path& folder, bool resume) {
  std::error_code ec;
  if (!std::filesystem::exists(folder, ec)) return {};
  if (!std::filesystem::is_directory(folder, ec)) return fail(Errc::invalid_argument, "{}: exists and is not a folder", folder.string());
  if (!resume && !std::filesystem::is_empty(folder, ec)) {
    return fail(Errc::invalid_argument, "{}: folder is not empty (choose a new --out folder; runs never overwrite)", folder.string());
  }
  return {};
}

// The storage side of a run, the same for every unit of data: one writer thread pops the units the
// acquisition loop pushes (back-pressure: push blocks while the queue is full, up to its timeout) and
// hands each to `store`, which makes it durable and then announces it. After the first failure the
// remaining units are drained without being written, and the failure is the run's.
//
// Threads: push() from the acquisition loop; `store` on the writer thread; finish() joins it.
//
// Group commit: with `max_group` > 1 the thread takes, after the unit it waited for, the units that
// arrived meanwhile (up to max_group in all) and hands them to `store` together, so that one group
// costs one round of fdatasyncs: a camera faster than one fdatasync per frame is stored at its rate.
template <class Item>
class StorageThread {
 public:
  using Store = std::function<Result<void>(std::span<Item>)>;
  StorageThread(std::size_t capacity, Store store, std::size_t max_group = 1)
      : queue_(capacity), store_(std::move(store)), max_group_(std::max<std::size_t>(1, max_group)) {
    thread_ = std::jthread([this] { loop(); });
  }
  ~StorageThread() { finish(); }
  StorageThread(const StorageThread&) = delete;
  StorageThread& operator=(const StorageThread&) = delete;

  QueueStatus push(Item&& item, std::chrono::milliseconds timeout) { return queue_.push(std::move(item), timeout); }
  // Stop sequence: close the queue, let the thread store what is queued, join it.
  void finish() {
    queue_.close();
    if (thread_.joinable()) thread_.join();
  }
  [[nodiscard]] bool failed() const noexcept { return failed_.load(); }
  // After finish(): the first storage error, if any.
  [[nodiscard]] const std::optional<Error>& error() const noexcept { return error_; }
  [[nodiscard]] QueueCounters counters() const { return queue_.counters(); }

 private:
  void loop() {
    std::vector<Item> group;
    Item item;
    while (true) {
      const auto status = queue_.pop(item, std::chrono::milliseconds(200));
      if (status == QueueStatus::timeout) continue;
      if (status == QueueStatus::closed) break;
      if (failed_) continue;  // drain without writing after a failure
      group.clear();
      group.push_back(std::move(item));
      while (group.size() < max_group_) {
        auto more = queue_.try_pop();
        if (!more) break;
        group.push_back(std::move(*more));
      }
      group_sizes_.push_back(group.size());
      if (auto r = store_(std::span<Item>(group)); !r) {
        error_ = r.error();
        failed_ = true;
      }
    }
  }

 public:
  // After finish(): the size of every group stored.
  [[nodiscard]] const std::vector<std::size_t>& group_sizes() const noexcept { return group_sizes_; }

 private:
  BoundedQueue<Item> queue_;
  Store store_;
  std::size_t max_group_;
  std::vector<std::size_t> group_sizes_;
  std::optional<Error> error_;
  std::atomic<bool> failed_{false};
  std::jthread thread_;
};

// One unit acquired with the run's retry policy: `attempt` is tried again after a device error of a
// kind the policy retries, with the policy's back-off, until it succeeds, the attempts run out or the
// run is aborted (the back-off ends at once then). `on_retry(error, attempt, backoff)` is told before
// each wait; `attempts` is how many were made.
template <class Attempt, class OnRetry>
auto acquire_with_retry(RunControl& control, const RetryPolicy& policy, Attempt&& attempt, OnRetry&& on_retry, std::uint32_t& attempts) {
  auto result = attempt();
  auto backoff = policy.backoff;
  attempts = 1;
  while (!result && attempts < policy.attempts && !control.aborted() && policy.retries(result.error().code)) {
    on_retry(result.error(), attempts, backoff);
    if (!control.wait_for(backoff)) break;
    backoff = policy.next(backoff);
    ++attempts;
    result = attempt();
  }
  return result;
}

// How a run ended, from what went wrong (storage first: it is what loses data), the requests it got
// and `counted` ("after 12 of 40 slices") for the messages.
struct RunEnd {
  RunState state = RunState::done;
  std::optional<Error> error;
};
inline RunEnd end_of_run(const std::optional<Error>& storage_error, const std::optional<Error>& acquire_error, bool aborted,
                         bool interrupted, const std::string& counted) {
  if (storage_error) return {RunState::failed, storage_error};
  if (acquire_error) return {RunState::failed, acquire_error};
  if (aborted && interrupted) return {RunState::interrupted, Error{Errc::interrupted, fmt::format("interrupted {} (resumable)", counted)}};
  if (aborted) return {RunState::aborted, Error{Errc::aborted, fmt::format("aborted on request {}", counted)}};
  return {RunState::done, std::nullopt};
}

}  // namespace lithoscan::acquisition::detail
