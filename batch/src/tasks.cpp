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

TaskRecord read_task(const Job& job, std::size_t index) {
  TaskRecord r;
  r.index = index;
  if (index < job.inputs.size()) r.input = job.inputs[index];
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
  if (index >= job.inputs.size()) {
    return std::unexpected(Error{Errc::invalid_argument, fmt::format("task {}: the job has {} tasks (0 to {})", index, job.inputs.size(), job.inputs.size() - 1)});
  }
  TaskRecord done = read_task(job, index);
  if (done.state == TaskState::done) return done;

  const fs::path dir = task_dir(job, index);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return std::unexpected(Error{Errc::io_error, fmt::format("{}: {}", dir.string(), ec.message())});
  TaskRecord r;
  r.index = index;
  r.input = job.inputs[index];
  r.state = TaskState::running;
  if (auto w = write_record(job, r); !w) return std::unexpected(w.error());

  std::vector<std::string> argv{job.program.string(), job.command, job.inputs[index].string()};
  if (!writes_into_input(job)) {
    argv.push_back("--out");
    argv.push_back(task_output(job, index).string());
  }
  argv.insert(argv.end(), job.options.begin(), job.options.end());
  const fs::path log = dir / "log.txt";
  CommandOptions run;
  run.log_file = log;
  run.timeout = std::chrono::milliseconds(static_cast<std::int64_t>(job.task_timeout_s * 1000));
  for (int attempt = 0; attempt <= job.retries; ++attempt) {
    if (!writes_into_input(job)) fs::remove_all(task_output(job, index), ec);  // what a failed attempt left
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
  nlohmann::json summary;
  summary["name"] = job.name;
  summary["command"] = job.command;
  summary["tasks"] = nlohmann::json::array();
  std::string csv = "index,input,attempts,seconds,output\n";
  double total = 0;
  for (std::size_t k = 0; k < job.inputs.size(); ++k) {
    const TaskRecord r = read_task(job, k);
    if (r.state != TaskState::done) {
      std::string line = fmt::format("task {} ({}): {}", k, job.inputs[k].filename().string(), task_state_name(r.state));
      if (!r.attempts.empty()) line += fmt::format(" after {} attempt(s), last {}", r.attempts.size(), attempt_outcome(r.attempts.back()));
      if (!r.log_tail.empty()) line += "\n    " + last_lines(r.log_tail, 3);
      problems.push_back(std::move(line));
      continue;
    }
    const double seconds = r.attempts.empty() ? 0.0 : r.attempts.back().seconds;
    total += seconds;
    const fs::path output = writes_into_input(job) ? task_output(job, k) : fs::relative(task_output(job, k), job.out);
    nlohmann::json t{{"index", k}, {"input", job.inputs[k].string()}, {"attempts", r.attempts.size()}, {"seconds", seconds}, {"output", output.string()}};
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
    } else {
      t["report"] = parsed_report(task_output(job, k) / "report.json");
    }
    summary["tasks"].push_back(std::move(t));
    csv += fmt::format("{},{},{},{:.3f},{}\n", k, job.inputs[k].string(), r.attempts.size(), seconds, output.string());
  }
  if (!problems.empty()) {
    return std::unexpected(Error{Errc::aborted, fmt::format("the merge does not run on partial results: {} of {} tasks not done:\n  {}", problems.size(),
                                                            job.inputs.size(), fmt::join(problems, "\n  "))});
  }
  summary["task_seconds_total"] = total;
  if (auto w = write_file_atomic(job.out / "summary.csv", csv); !w) return w;
  return write_file_atomic(job.out / "summary.json", summary.dump(2) + "\n");
}

Result<void> run_local(const Job& job, int parallel, const std::function<void(const TaskRecord&)>& on_task) {
  if (auto p = prepare(job); !p) return p;
  std::atomic<std::size_t> next{0};
  std::mutex mutex;
  std::optional<Error> failure;
  auto worker = [&] {
    for (std::size_t k = next++; k < job.inputs.size(); k = next++) {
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
