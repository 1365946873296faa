// SPDX-License-Identifier: GPL-3.0-or-later
#include "offload.hpp"

#include <fmt/format.h>

#include "lithoscan/batch/batch.hpp"
#include "lithoscan/core/log.hpp"

namespace lithoscan::daemon {
namespace fs = std::filesystem;
using nlohmann::json;

SlurmOffload::SlurmOffload(OffloadConfig config, fs::path storage, Emit emit, Emit record)
    : config_(std::move(config)), storage_(std::move(storage)), emit_(std::move(emit)), record_(std::move(record)) {
  thread_ = std::jthread([this](std::stop_token stop) { loop(stop); });
}

SlurmOffload::~SlurmOffload() {
  thread_.request_stop();
  wake_.notify_all();
}

fs::path SlurmOffload::batch_folder(const std::string& run_id) const { return storage_ / "offload" / run_id; }

bool SlurmOffload::final_state(const std::string& state) { return state == "done" || state == "failed"; }

json SlurmOffload::submit(const std::string& run_id, const fs::path& run_folder) {
  batch::Job job;
  job.name = "run-" + run_id;
  job.command = "process";
  job.inputs = {fs::absolute(run_folder)};
  job.out = fs::absolute(batch_folder(run_id));
  job.retries = config_.retries;
  job.program = config_.program;
  json record{{"to", "slurm"}, {"folder", job.out.string()}};
  auto s = batch::submit_slurm(job, config_.slurm);
  if (!s) {
    record["state"] = "failed";
    record["error"] = {{"code", errc_name(s.error().code)}, {"message", s.error().message}};
    log::get("daemon")->error("run {}: processing not offloaded to Slurm: {}", run_id, s.error().message);
  } else {
    record["state"] = "submitted";
    record["array_job"] = s->array_job;
    record["merge_job"] = s->merge_job;
    log::get("daemon")->info("run {}: processing offloaded to Slurm (array job {}, merge job {})", run_id, s->array_job, s->merge_job);
  }
  emit_(run_id, record);
  record_(run_id, record);
  if (s) follow(run_id);
  return record;
}

void SlurmOffload::follow(const std::string& run_id) {
  {
    std::lock_guard lock(mutex_);
    following_.emplace(run_id, "submitted");
  }
  wake_.notify_all();
}

void SlurmOffload::loop(std::stop_token stop) {
  std::unique_lock lock(mutex_);
  while (!stop.stop_requested()) {
    wake_.wait_for(lock, stop, config_.poll, [] { return false; });
    if (stop.stop_requested()) break;
    const auto ids = [&] {
      std::vector<std::string> v;
      for (const auto& [id, last] : following_) v.push_back(id);
      return v;
    }();
    for (const auto& id : ids) {
      lock.unlock();
      auto st = batch::status(batch_folder(id).string(), config_.slurm);
      json record{{"to", "slurm"}, {"folder", batch_folder(id).string()}};
      std::string state;
      if (!st) {
        state = "unknown";
        record["error"] = {{"code", errc_name(st.error().code)}, {"message", st.error().message}};
      } else {
        const auto& task = st->tasks.empty() ? batch::TaskRecord{} : st->tasks.front();
        state = st->merged ? "done"
                : task.state == batch::TaskState::failed || st->merge_state.rfind("cancelled", 0) == 0 || st->merge_state.rfind("failed", 0) == 0
                    ? "failed"
                : task.state == batch::TaskState::running ? "running"
                : task.state == batch::TaskState::done    ? "merging"
                                                          : "pending";
        if (st->slurm) {
          record["array_job"] = st->slurm->array_job;
          record["merge_job"] = st->slurm->merge_job;
        }
        record["task"] = std::string(batch::task_state_name(task.state));
        record["attempts"] = task.attempts.size();
        record["merge"] = st->merge_state;
        if (!task.log_tail.empty()) record["log_tail"] = task.log_tail;
      }
      record["state"] = state;
      lock.lock();
      auto it = following_.find(id);
      if (it == following_.end() || it->second == state) continue;
      it->second = state;
      if (final_state(state)) following_.erase(it);
      lock.unlock();
      emit_(id, record);
      record_(id, record);
      lock.lock();
    }
  }
}

}  // namespace lithoscan::daemon
