// SPDX-License-Identifier: GPL-3.0-or-later
// Batch processing (issue 26): a job file names inputs and one processing command of `lithoscan`;
// every input is a task, run as a child `lithoscan <command> INPUT --out TASK/output [options]`, retried
// up to `retries` times, its outcome in TASK/task.json. The same tasks run locally (`batch run -j N`)
// or on a Slurm cluster (`batch submit --slurm`: an sbatch array job, one task per index, and a merge
// job that depends on it with afterok). Only the lithoscan binary and the shared output folder are
// needed on the compute nodes. The file layout and the job file's keys: docs/batch.md.
#pragma once

#include <cstddef>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan::batch {

// A job with every path made absolute and every glob expanded: what the tasks read (OUT/batch.json),
// so that all of them, on any node, see the same list.
struct Job {
  std::string name;                         // default: the job file's stem
  std::string command;                      // reconstruct | tunnel | traces | sets | process
  std::vector<std::filesystem::path> inputs;
  std::vector<std::string> options;         // after INPUT and --out on each task's command line
  std::filesystem::path out;                // the shared output folder
  int retries = 0;                          // attempts after the first
  double task_timeout_s = 0;                // 0 = none
  std::filesystem::path program;            // the lithoscan binary the tasks run
  // `tiles: {length_m: X}` (command tunnel): the inputs are one tunnel, processed by chainage tiles of
  // X m; a prepare task, one task per tile, and the tunnel's merge before the summary, all writing
  // OUT/output (lithoscan tunnel --stage prepare | tile --tile K | merge).
  double tile_length_m = 0;
  std::size_t tile_count = 0;  // from the design, when the job is loaded

  [[nodiscard]] bool tiled() const noexcept { return tile_length_m > 0; }
  // The array's tasks: one per input, or one per tile.
  [[nodiscard]] std::size_t task_count() const noexcept { return tiled() ? tile_count : inputs.size(); }
};

// The tasks of a tiled job besides its tiles: OUT/tasks/prepare (before the tiles) and OUT/tasks/merge
// (the tunnel's merge, before the summary).
inline constexpr std::size_t kPrepareTask = static_cast<std::size_t>(-1);
inline constexpr std::size_t kMergeTask = static_cast<std::size_t>(-2);

// The commands a job may run: each takes INPUT --out DIR, but `process`, which takes a run folder and
// writes into RUN/results/<step>/.
const std::vector<std::string>& known_commands();

// Reads and checks a job file: command known, every input present (globs must match something), the
// options' files present, out not an existing file. Errors name the file, line and key (exit 2).
Result<Job> load_job(const std::filesystem::path& job_file, const std::filesystem::path& program);

// Creates OUT (and OUT/tasks) and writes OUT/batch.json; refuses an OUT that holds another job's batch.
Result<void> prepare(const Job& job);
// The job of a prepared folder.
Result<Job> load_prepared(const std::filesystem::path& out);

std::filesystem::path task_dir(const Job& job, std::size_t index);
// Where task `index` writes its outputs: TASK/output, or RUN/results for `process`.
std::filesystem::path task_output(const Job& job, std::size_t index);
bool writes_into_input(const Job& job);

enum class TaskState { pending, running, done, failed };
std::string_view task_state_name(TaskState s);

struct Attempt {
  int exit_code = -1;
  int signal = 0;
  bool timed_out = false;
  double seconds = 0;
  std::string started;  // UTC
};

struct TaskRecord {
  std::size_t index = 0;
  std::filesystem::path input;
  TaskState state = TaskState::pending;
  std::vector<Attempt> attempts;
  std::string log_tail;  // the last lines of the log when it failed
};

// Runs task `index` of a prepared job (retrying), writes TASK/task.json, returns its record. A task
// already done is not run again. `node` names where it ran (hostname) in the log.
Result<TaskRecord> run_task(const Job& job, std::size_t index);
// The record of a task from its task.json (pending when there is none).
TaskRecord read_task(const Job& job, std::size_t index);

// The merge: refuses unless every task is done (names the failed and missing ones, with log tails),
// then writes OUT/summary.json (every task, its attempts and its report.json) and OUT/summary.csv.
Result<void> merge(const Job& job);

// Runs every task not yet done with `parallel` workers, then the merge. `on_task` is called (from the
// workers, serialised) after each task.
Result<void> run_local(const Job& job, int parallel, const std::function<void(const TaskRecord&)>& on_task = {});

// Slurm.
struct SlurmOptions {
  std::string partition, account, time, mem;
  std::string sbatch = "sbatch";  // the program names (or paths) of the Slurm commands
  std::string squeue = "squeue";
  std::string scontrol = "scontrol";
  std::string sinfo = "sinfo";
  // A given sbatch (a path): squeue, scontrol and sinfo are taken from its folder.
  void use_sbatch(const std::string& path);
  // `name` in sbatch's folder, or the bare name when sbatch is searched in PATH.
  [[nodiscard]] std::string beside_sbatch(const std::string& name) const;
};
struct Submission {
  std::string array_job, merge_job;
  std::filesystem::path array_script, merge_script;
  std::string prepare_job;  // a tiled job's (empty otherwise); the array depends on it (afterok)
  std::filesystem::path prepare_script;
};
// Checks that Slurm answers (sinfo), that the partition exists and the array fits MaxArraySize, writes
// OUT/slurm/array.sh and merge.sh, submits both (merge: --dependency=afterok:ARRAY, cancelled when the
// dependency can never be met) and writes OUT/slurm/jobs.json. Nothing is submitted when a check
// fails (Errc::invalid_argument / not_found: exit 2).
Result<Submission> submit_slurm(const Job& job, const SlurmOptions& options);

struct Status {
  Job job;
  std::optional<TaskRecord> prepare;  // a tiled job's prepare task
  std::vector<TaskRecord> tasks;
  std::optional<Submission> slurm;
  std::string merge_state;  // pending, running, done, failed, cancelled (with its reason), or "not run"
  bool merged = false;      // OUT/summary.json exists
};
// Where a batch stands: the folder, or a Slurm job id of its array or merge job (found through
// scontrol's WorkDir). Task states come from the tasks' own files, then squeue for the rest.
Result<Status> status(const std::string& folder_or_job_id, const SlurmOptions& options);

}  // namespace lithoscan::batch
