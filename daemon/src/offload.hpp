// SPDX-License-Identifier: GPL-3.0-or-later
// Processing handed to Slurm (issue 26, `processing: {offload: slurm}` in the daemon config): a run
// whose plan has processing steps is acquired without them; when it has completed, its folder becomes
// a one-task batch (`lithoscan process RUN`) submitted as a Slurm array job and a merge job, and a
// follower thread reports the job's state on the run's event stream (`offload` documents) and in its
// report (`processing.offload`) until it ends. The batch folder is storage/offload/<run id>; the
// daemon's storage must be on the cluster's shared file system. docs/batch.md.
#pragma once

#include <condition_variable>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "lithoscan/daemon/config.hpp"

namespace lithoscan::daemon {

class SlurmOffload {
 public:
  // `emit` sends one `offload` document of a run; `record` stores the run's report.processing.offload.
  using Emit = std::function<void(const std::string& run_id, const nlohmann::json& body)>;
  SlurmOffload(OffloadConfig config, std::filesystem::path storage, Emit emit, Emit record);
  ~SlurmOffload();
  SlurmOffload(const SlurmOffload&) = delete;
  SlurmOffload& operator=(const SlurmOffload&) = delete;

  // Submits the processing of a completed run; returns the offload record ({state: submitted, jobs}
  // or {state: failed, error}), also emitted and recorded.
  nlohmann::json submit(const std::string& run_id, const std::filesystem::path& run_folder);
  // Follows a submitted batch (after a restart: the runs whose offload had not ended).
  void follow(const std::string& run_id);
  // States that end the following.
  static bool final_state(const std::string& state);

 private:
  void loop(std::stop_token stop);
  std::filesystem::path batch_folder(const std::string& run_id) const;

  OffloadConfig config_;
  std::filesystem::path storage_;
  Emit emit_, record_;
  std::mutex mutex_;
  std::condition_variable_any wake_;
  std::map<std::string, std::string> following_;  // run id -> the last state reported
  std::jthread thread_;
};

}  // namespace lithoscan::daemon
