// SPDX-License-Identifier: GPL-3.0-or-later
// One task (a child lithoscan process, retried), the merge, and the local runner.
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <mutex>
#include <thread>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/batch/batch.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/process.hpp"

namespace lithoscan::batch {
namespace fs = std::filesystem;

namespace {

std::string host_name() {
  char buf[256] = {};
  if (::gethostname(buf, sizeof buf - 1) != 0) return "?";
  return buf;
}

nlohmann::json record_json(const TaskRecord& r, const std::string& host) {
  nlohmann::json j;
  j["index"] = r.index;
  j["input"] = r.input.string();
  j["state"] = std::string(task_state_name(r.state));
  j["host"] = host;
  j["attempts"] = nlohmann::json::array();
  for (const auto& a : r.attempts) {
    j["attempts"].push_back({{"exit_code", a.exit_code}, {"signal", a.signal}, {"timed_out", a.timed_out}, {"seconds", a.seconds}, {"started", a.started}});
  }
  if (!r.log_tail.empty()) j["log_tail"] = r.log_tail;
  return j;
}

Result<void> write_record(const Job& job, const TaskRecord& r) {
  return write_file_atomic(task_dir(job, r.index) / "task.json", record_json(r, host_name()).dump(2) + "\n");
}

std::string attempt_outcome(const Attempt& a) {
  if (a.timed_out) return "killed after the task timeout";
  if (a.signal != 0) return fmt::format("killed by signal {}", a.signal);
  return fmt::format("exit {}", a.exit_code);
}

}  // namespace

namespace {
// What a task works on, as its record names it: its input, or a tiled job's stage.
std::filesystem::path task_label(const Job& job, std::size_t index) {
  if (index == kPrepareTask) return "prepare";
  if (index == kMergeTask) return "merge";
  if (job.tiled()) return fmt::format("tile {}", index);
  return index < job.inputs.size() ? job.inputs[index] : std::filesystem::path();
}

// The command line of a task: `lithoscan COMMAND INPUT --out OUT [options]`, or a tiled tunnel's stage.
std::vector<std::string> task_argv(const Job& job, std::size_t index) {
  std::vector<std::string> argv{job.program.string(), job.command};
  if (job.tiled()) {
    if (index == kPrepareTask) {
      for (const auto& in : job.inputs) argv.push_back(in.string());
    }
    argv.insert(argv.end(), {"--out", task_output(job, index).string(), "--tile-length", fmt::format("{}", job.tile_length_m), "--stage"});
    if (index == kPrepareTask) argv.emplace_back("prepare");
    else if (index == kMergeTask) argv.emplace_back("merge");
    else argv.insert(argv.end(), {"tile", "--tile", std::to_string(index)});
  } else {
    argv.push_back(job.inputs[index].string());
    if (!writes_into_input(job)) {
      argv.push_back("--out");
      argv.push_back(task_output(job, index).string());
    }
  }
  argv.insert(argv.end(), job.options.begin(), job.options.end());
  return argv;
}
}  // namespace

TaskRecord read_task(const Job& job, std::size_t index) {
  TaskRecord r;
  r.index = index;
  r.input = task_label(job, index);
  auto text = read_file(task_dir(job, index) / "task.json");
  if (!text) return r;
  try {
    const auto j = nlohmann::json::parse(*text);
    const auto state = j.at("state").get<std::string>();
    r.state = state == "done" ? TaskState::done : state == "failed" ? TaskState::failed : state == "running" ? TaskState::running : TaskState::pending;
    for (const auto& a : j.at("attempts")) {
      r.attempts.push_back(Attempt{a.at("exit_code").get<int>(), a.at("signal").get<int>(), a.at("timed_out").get<bool>(),
                                   a.at("seconds").get<double>(), a.at("started").get<std::string>()});
    }
    r.log_tail = j.value("log_tail", std::string());
  } catch (const std::exception&) {
    r.state = TaskState::pending;  // a torn or foreign file: the task runs again
  }
  return r;
}

Result<TaskRecord> run_task(const Job& job, std::size_t index) {
  const bool stage = index == kPrepareTask || index == kMergeTask;
  if (stage && !job.tiled()) return std::unexpected(Error{Errc::invalid_argument, "prepare and merge tasks belong to a tiled job (tiles:)"});
  if (!stage && index >= job.task_count()) {
    return std::unexpected(Error{Errc::invalid_argument, fmt::format("task {}: the job has {} tasks (0 to {})", index, job.task_count(), job.task_count() - 1)});
  }
  TaskRecord done = read_task(job, index);
  if (done.state == TaskState::done) return done;

  const fs::path dir = task_dir(job, index);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return std::unexpected(Error{Errc::io_error, fmt::format("{}: {}", dir.string(), ec.message())});
  TaskRecord r;
  r.index = index;
  r.input = task_label(job, index);
  r.state = TaskState::running;
  if (auto w = write_record(job, r); !w) return std::unexpected(w.error());

  const std::vector<std::string> argv = task_argv(job, index);
  // What a failed attempt left is removed before the next; a tiled job's stages share OUT/output
  // (the prepare stage starts it afresh, a tile replaces its own piece).
  const bool own_output = !writes_into_input(job) && !job.tiled();
  const fs::path log = dir / "log.txt";
  CommandOptions run;
  run.log_file = log;
  run.timeout = std::chrono::milliseconds(static_cast<std::int64_t>(job.task_timeout_s * 1000));
  for (int attempt = 0; attempt <= job.retries; ++attempt) {
    if (own_output) fs::remove_all(task_output(job, index), ec);
    Attempt a;
    a.started = utc_timestamp(std::chrono::system_clock::now());
    {
      std::ofstream header(log, std::ios::app);
      header << fmt::format("== task {} attempt {} of {} on {} at {}: {}\n", index, attempt + 1, job.retries + 1, host_name(), a.started,
                            fmt::join(argv, " "));
      if (!header) return std::unexpected(Error{Errc::io_error, fmt::format("{}: cannot write the log", log.string())});
    }
    auto result = run_command(argv, run);
    if (!result) return std::unexpected(result.error());
    a.exit_code = result->exit_code;
    a.signal = result->signal;
    a.timed_out = result->timed_out;
    a.seconds = result->seconds;
    r.attempts.push_back(a);
    if (result->ok()) {
      r.state = TaskState::done;
      break;
    }
    // Bad input (exit 2) fails the same way every time: no retry.
    if (result->exit_code == 2) break;
  }
  if (r.state != TaskState::done) {
    r.state = TaskState::failed;
    auto text = read_file(log);
    r.log_tail = text ? last_lines(*text, 12) : std::string();
  }
  if (auto w = write_record(job, r); !w) return std::unexpected(w.error());
  return r;
}

Result<void> merge(const Job& job) {
  std::vector<std::string> problems;
  if (job.tiled() && read_task(job, kPrepareTask).state != TaskState::done) problems.push_back("the prepare task is not done");
  nlohmann::json summary;
  summary["name"] = job.name;
  summary["command"] = job.command;
  summary["tasks"] = nlohmann::json::array();
  std::string csv = "index,input,attempts,seconds,output\n";
  double total = 0;
  for (std::size_t k = 0; k < job.task_count(); ++k) {
    const TaskRecord r = read_task(job, k);
    if (r.state != TaskState::done) {
      std::string line = fmt::format("task {} ({}): {}", k, r.input.filename().string(), task_state_name(r.state));
      if (!r.attempts.empty()) line += fmt::format(" after {} attempt(s), last {}", r.attempts.size(), attempt_outcome(r.attempts.back()));
      if (!r.log_tail.empty()) line += "\n    " + last_lines(r.log_tail, 3);
      problems.push_back(std::move(line));
      continue;
    }
    const double seconds = r.attempts.empty() ? 0.0 : r.attempts.back().seconds;
    total += seconds;
    const fs::path output = writes_into_input(job) ? task_output(job, k) : fs::relative(task_output(job, k), job.out);
    nlohmann::json t{{"index", k}, {"input", r.input.string()}, {"attempts", r.attempts.size()}, {"seconds", seconds}, {"output", output.string()}};
    auto parsed_report = [](const fs::path& file) -> nlohmann::json {
      auto rep = read_file(file);
      if (!rep) return nullptr;
      try {
        return nlohmann::json::parse(*rep);
      } catch (const std::exception&) {
        return nullptr;
      }
    };
    if (writes_into_input(job)) {
      // `process`: one report per step folder.
      t["report"] = nlohmann::json::object();
      std::error_code list_ec;
      for (const auto& step : fs::directory_iterator(task_output(job, k), list_ec)) {
        if (step.is_directory()) t["report"][step.path().filename().string()] = parsed_report(step.path() / "report.json");
      }
    } else if (!job.tiled()) {
      t["report"] = parsed_report(task_output(job, k) / "report.json");
    }
    summary["tasks"].push_back(std::move(t));
    csv += fmt::format("{},{},{},{:.3f},{}\n", k, r.input.string(), r.attempts.size(), seconds, output.string());
  }
  if (!problems.empty()) {
    return std::unexpected(Error{Errc::aborted, fmt::format("the merge does not run on partial results: {} of {} tasks not done:\n  {}", problems.size(),
                                                            job.task_count(), fmt::join(problems, "\n  "))});
  }
  if (job.tiled()) {
    // The tunnel's own merge (mesh, sections, map, report) before the batch's summary.
    auto m = run_task(job, kMergeTask);
    if (!m) return std::unexpected(m.error());
    if (m->state != TaskState::done) {
      return std::unexpected(Error{Errc::aborted, fmt::format("the tunnel's merge failed:\n    {}", last_lines(m->log_tail, 4))});
    }
    auto rep = read_file(task_output(job, kMergeTask) / "report.json");
    summary["report"] = rep ? nlohmann::json::parse(*rep, nullptr, false) : nlohmann::json(nullptr);
    summary["tiles"] = {{"length_m", job.tile_length_m}, {"count", job.tile_count}};
    const TaskRecord p = read_task(job, kPrepareTask), mr = read_task(job, kMergeTask);
    if (!p.attempts.empty()) total += p.attempts.back().seconds;
    if (!mr.attempts.empty()) total += mr.attempts.back().seconds;
  }
  summary["task_seconds_total"] = total;
  if (auto w = write_file_atomic(job.out / "summary.csv", csv); !w) return w;
  return write_file_atomic(job.out / "summary.json", summary.dump(2) + "\n");
}

Result<void> run_local(const Job& job, int parallel, const std::function<void(const TaskRecord&)>& on_task) {
  if (auto p = prepare(job); !p) return p;
  if (job.tiled()) {
    auto r = run_task(job, kPrepareTask);
    if (!r) return std::unexpected(r.error());
    if (on_task) on_task(*r);
    if (r->state != TaskState::done) {
      return std::unexpected(Error{Errc::aborted, fmt::format("the prepare task failed, no tile was run:\n    {}", last_lines(r->log_tail, 4))});
    }
  }
  std::atomic<std::size_t> next{0};
  std::mutex mutex;
  std::optional<Error> failure;
  auto worker = [&] {
    for (std::size_t k = next++; k < job.task_count(); k = next++) {
      auto r = run_task(job, k);
      std::lock_guard lock(mutex);
      if (!r) {
        if (!failure) failure = r.error();
        continue;
      }
      if (on_task) on_task(*r);
    }
  };
  {
    std::vector<std::jthread> workers;
    for (int w = 0; w < std::max(1, parallel); ++w) workers.emplace_back(worker);
  }
  if (failure) return std::unexpected(*failure);
  return merge(job);
}

}  // namespace lithoscan::batch
