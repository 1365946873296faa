// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan batch run|submit|status|fetch (issue 26): one processing command over many inputs, as local
// tasks (-j N) or a Slurm array job and a merge job; `batch task` and `batch merge` are what the Slurm
// scripts run. docs/batch.md.
#include <chrono>
#include <thread>

#include <charconv>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "common.hpp"
#include "lithoscan/batch/batch.hpp"

namespace lithoscan::cli {
namespace {

namespace fs = std::filesystem;
namespace bt = lithoscan::batch;

struct BatchCliOptions {
  std::string job_file, id, to;
  int parallel = 1;
  bool slurm = false, quiet = false, json = false, wait = false;
  double timeout_s = 3600;
  std::string index;  // a task's index, or `prepare` / `merge` (a tiled job's stages)
  bt::SlurmOptions slurm_options;
};

fs::path self_program() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  return ec ? fs::path("lithoscan") : p;
}

std::string attempts_text(const bt::TaskRecord& t) {
  if (t.attempts.empty()) return "";
  const auto& a = t.attempts.back();
  std::string last = a.timed_out ? "timed out" : a.signal ? fmt::format("signal {}", a.signal) : fmt::format("exit {}", a.exit_code);
  return fmt::format("{} attempt{}, {:.1f} s, {}", t.attempts.size(), t.attempts.size() == 1 ? "" : "s", a.seconds, last);
}

std::string task_name(std::size_t index) {
  return index == bt::kPrepareTask ? std::string("prep") : index == bt::kMergeTask ? std::string("mrg") : std::to_string(index);
}

void print_task(const bt::TaskRecord& t) {
  // The input by its last two path parts: stacks/s1/stack.ome.tif shows as s1/stack.ome.tif.
  const fs::path shown = t.input.parent_path().filename() / t.input.filename();
  fmt::print("  task {:<4} {:<8} {}  {}\n", task_name(t.index), bt::task_state_name(t.state), shown.string(), attempts_text(t));
  if (t.state == bt::TaskState::failed && !t.log_tail.empty()) {
    std::string tail = t.log_tail;
    for (std::size_t pos = 0; (pos = tail.find('\n', pos)) != std::string::npos; pos += 7) tail.replace(pos, 1, "\n      ");
    fmt::print("      {}\n", tail);
  }
}

int run_batch_local(const BatchCliOptions& o) {
  auto job = bt::load_job(o.job_file, self_program());
  if (!job) return report(job.error());
  if (!o.quiet) {
    fmt::print("batch '{}': {} {} tasks{}, {} at a time, in {}\n", job->name, job->task_count(), job->command,
               job->tiled() ? fmt::format(" (one per {} m tile of {} clouds, after a prepare task)", job->tile_length_m, job->inputs.size()) : std::string(),
               o.parallel, job->out.string());
  }
  auto r = bt::run_local(*job, o.parallel, [&](const bt::TaskRecord& t) {
    if (!o.quiet) print_task(t);
  });
  if (!r) return report(r.error());
  if (!o.quiet) fmt::print("merged: {}\n", (job->out / "summary.json").string());
  return kExitOk;
}

int run_batch_submit(const BatchCliOptions& o) {
  if (!o.slurm) return report(Error{Errc::invalid_argument, "batch submit: give --slurm (the only scheduler so far); `batch run` runs the job here"});
  auto job = bt::load_job(o.job_file, self_program());
  if (!job) return report(job.error());
  auto s = bt::submit_slurm(*job, o.slurm_options);
  if (!s) return report(s.error());
  if (o.json) {
    fmt::print("{}\n", nlohmann::json{{"folder", job->out.string()}, {"array_job", s->array_job}, {"merge_job", s->merge_job}}.dump());
  } else if (!o.quiet) {
    fmt::print("batch '{}': {} tasks as Slurm array job {}, merge job {} (afterok)\n  follow: lithoscan batch status {}\n", job->name, job->inputs.size(),
               s->array_job, s->merge_job, job->out.string());
  } else {
    fmt::print("{}\n", s->array_job);
  }
  return kExitOk;
}

bool finished(const bt::Status& st) {
  if (st.merged) return true;
  if (st.slurm) return st.merge_state.rfind("pending", 0) != 0 && st.merge_state != "running" && st.merge_state != "not run";
  return std::all_of(st.tasks.begin(), st.tasks.end(), [](const bt::TaskRecord& t) { return t.state == bt::TaskState::done || t.state == bt::TaskState::failed; });
}

Result<bt::Status> wait_for(const BatchCliOptions& o) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(o.timeout_s);
  for (;;) {
    auto st = bt::status(o.id, o.slurm_options);
    if (!st || !o.wait || finished(*st)) return st;
    if (std::chrono::steady_clock::now() > deadline) {
      return std::unexpected(Error{Errc::timeout, fmt::format("batch {}: not finished after {} s (merge: {})", o.id, o.timeout_s, st->merge_state)});
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
  }
}

int run_batch_status(const BatchCliOptions& o) {
  auto st = wait_for(o);
  if (!st) return report(st.error());
  if (o.json) {
    nlohmann::json j{{"name", st->job.name}, {"command", st->job.command}, {"folder", st->job.out.string()}, {"merge", st->merge_state}, {"merged", st->merged}};
    if (st->slurm) j["slurm"] = {{"array_job", st->slurm->array_job}, {"merge_job", st->slurm->merge_job}};
    if (st->slurm && !st->slurm->prepare_job.empty()) j["slurm"]["prepare_job"] = st->slurm->prepare_job;
    if (st->prepare) j["prepare"] = {{"state", std::string(bt::task_state_name(st->prepare->state))}, {"attempts", st->prepare->attempts.size()},
                                     {"log_tail", st->prepare->log_tail}};
    j["tasks"] = nlohmann::json::array();
    for (const auto& t : st->tasks) {
      nlohmann::json tj{{"index", t.index}, {"input", t.input.string()}, {"state", std::string(bt::task_state_name(t.state))}, {"attempts", t.attempts.size()}};
      if (!t.log_tail.empty()) tj["log_tail"] = t.log_tail;
      j["tasks"].push_back(std::move(tj));
    }
    fmt::print("{}\n", j.dump(2));
  } else {
    fmt::print("batch '{}' ({}, {} tasks) in {}{}\n", st->job.name, st->job.command, st->tasks.size(), st->job.out.string(),
               st->slurm ? fmt::format(": Slurm array job {}, merge job {}", st->slurm->array_job, st->slurm->merge_job) : std::string(": local"));
    if (st->prepare) print_task(*st->prepare);
    for (const auto& t : st->tasks) print_task(t);
    fmt::print("merge: {}\n", st->merge_state);
  }
  if (o.wait) return st->merged ? kExitOk : kExitFailure;
  return kExitOk;
}

int run_batch_fetch(const BatchCliOptions& o) {
  auto st = wait_for(o);
  if (!st) return report(st.error());
  if (!st->merged) {
    std::vector<std::string> failed;
    for (const auto& t : st->tasks) {
      if (t.state == bt::TaskState::failed) failed.push_back(std::to_string(t.index));
    }
    if (!failed.empty()) {
      return report(Error{Errc::aborted, fmt::format("batch {}: task(s) {} failed, nothing merged (lithoscan batch status {} shows why)", o.id, fmt::join(failed, ", "), o.id)});
    }
    return report(Error{Errc::busy, fmt::format("batch {}: not finished yet (merge: {}); give --wait", o.id, st->merge_state)});
  }
  const fs::path to(o.to);
  std::error_code ec;
  fs::create_directories(to, ec);
  if (ec) return report(Error{Errc::io_error, fmt::format("{}: {}", to.string(), ec.message())});
  const auto copy = fs::copy_options::recursive | fs::copy_options::overwrite_existing;
  for (const char* f : {"summary.json", "summary.csv"}) {
    fs::copy(st->job.out / f, to / f, copy, ec);
    if (ec) return report(Error{Errc::io_error, fmt::format("{}: {}", (st->job.out / f).string(), ec.message())});
  }
  if (st->job.tiled()) {  // one tunnel: its output folder
    fs::copy(bt::task_output(st->job, 0), to / "output", copy, ec);
    if (ec) return report(Error{Errc::io_error, fmt::format("{}: {}", bt::task_output(st->job, 0).string(), ec.message())});
    if (!o.quiet) fmt::print("fetched the tunnel's outputs and the summary into {}\n", to.string());
    return kExitOk;
  }
  for (const auto& t : st->tasks) {
    std::string stem = t.input.filename().string();
    stem = stem.substr(0, stem.find('.'));
    const fs::path dest = to / fmt::format("{:04d}_{}", t.index, stem);
    fs::copy(bt::task_output(st->job, t.index), dest, copy, ec);
    if (ec) return report(Error{Errc::io_error, fmt::format("task {}: {}", t.index, ec.message())});
  }
  if (!o.quiet) fmt::print("fetched {} task outputs and the summary into {}\n", st->tasks.size(), to.string());
  return kExitOk;
}

int run_batch_task(const BatchCliOptions& o) {
  auto job = bt::load_prepared(o.id);
  if (!job) return report(job.error());
  std::size_t index = 0;
  if (o.index == "prepare" || o.index == "merge") {
    index = o.index == "prepare" ? bt::kPrepareTask : bt::kMergeTask;
  } else {
    const char* end = o.index.c_str() + o.index.size();
    if (o.index.empty() || std::from_chars(o.index.c_str(), end, index).ptr != end) {
      return report(Error{Errc::invalid_argument, fmt::format("--index {}: a task's index, or prepare or merge (a tiled job's stages)", o.index)});
    }
  }
  auto r = bt::run_task(*job, index);
  if (!r) return report(r.error());
  print_task(*r);
  return r->state == bt::TaskState::done ? kExitOk : kExitFailure;
}

int run_batch_merge(const BatchCliOptions& o) {
  auto job = bt::load_prepared(o.id);
  if (!job) return report(job.error());
  if (auto m = bt::merge(*job); !m) return report(m.error());
  return kExitOk;
}

void add_slurm_programs(CLI::App* cmd, BatchCliOptions& o) {
  cmd->add_option("--sbatch", o.slurm_options.sbatch, "sbatch to run (default: sbatch in PATH); squeue, scontrol and sinfo are taken beside it")
      ->each([&o](const std::string& s) { o.slurm_options.use_sbatch(s); });
}

const RegisterCommand registered_batch([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<BatchCliOptions>();
  auto* batch = app.add_subcommand("batch", "Run one processing command over many inputs: here (-j N) or as a Slurm array job and a merge job");
  batch->require_subcommand(1);

  auto* run = batch->add_subcommand("run", "Run a job file here, N tasks at a time, then the merge (tasks already done are kept)");
  run->add_option("job", o->job_file, "Job file (YAML): command, inputs, options, out, retries")->required();
  run->add_option("-j,--jobs", o->parallel, "Tasks at a time (default 1)")->check(CLI::Range(1, 256));
  run->add_flag("--quiet", o->quiet, "Print nothing on success");
  run->callback([o, &exit_code] { exit_code = run_batch_local(*o); });

  auto* submit = batch->add_subcommand("submit", "Submit a job file to Slurm: an array job (one task per input) and a merge job after it");
  submit->add_option("job", o->job_file, "Job file (YAML)")->required();
  submit->add_flag("--slurm", o->slurm, "Submit to Slurm with sbatch")->required();
  submit->add_option("--partition", o->slurm_options.partition, "Slurm partition (default: the cluster's default)");
  submit->add_option("--account", o->slurm_options.account, "Slurm account");
  submit->add_option("--time", o->slurm_options.time, "Time limit of each task and of the merge (Slurm's format, e.g. 1:00:00)");
  submit->add_option("--mem", o->slurm_options.mem, "Memory of each task (Slurm's format, e.g. 4G)");
  add_slurm_programs(submit, *o);
  submit->add_flag("--json", o->json, "Print the folder and the job ids as JSON");
  submit->add_flag("--quiet", o->quiet, "Print only the array job id");
  submit->callback([o, &exit_code] { exit_code = run_batch_submit(*o); });

  auto* status = batch->add_subcommand("status", "Where a batch stands: every task (failed ones with their log tails) and the merge");
  status->add_option("id", o->id, "The batch's out folder, or the Slurm job id of its array or merge job")->required();
  status->add_flag("--wait", o->wait, "Wait until it is merged or has failed (exit 0 only when merged)");
  status->add_option("--timeout", o->timeout_s, "Longest wait, seconds (default 3600)")->check(CLI::PositiveNumber);
  status->add_flag("--json", o->json, "As JSON");
  add_slurm_programs(status, *o);
  status->callback([o, &exit_code] { exit_code = run_batch_status(*o); });

  auto* fetch = batch->add_subcommand("fetch", "Copy a merged batch's outputs (the summary and every task's output folder) to a folder");
  fetch->add_option("id", o->id, "The batch's out folder, or a Slurm job id of it")->required();
  fetch->add_option("--to", o->to, "Destination folder")->required();
  fetch->add_flag("--wait", o->wait, "Wait until it is merged");
  fetch->add_option("--timeout", o->timeout_s, "Longest wait, seconds (default 3600)")->check(CLI::PositiveNumber);
  fetch->add_flag("--quiet", o->quiet, "Print nothing on success");
  add_slurm_programs(fetch, *o);
  fetch->callback([o, &exit_code] { exit_code = run_batch_fetch(*o); });

  auto* task = batch->add_subcommand("task", "Run one task of a prepared batch (what a Slurm array task runs)");
  task->add_option("folder", o->id, "The batch's out folder")->required();
  task->add_option("--index", o->index, "Task index, or prepare / merge (a tiled tunnel's stages)")->required();
  task->callback([o, &exit_code] { exit_code = run_batch_task(*o); });

  auto* merge = batch->add_subcommand("merge", "Merge a batch whose tasks are all done (what the Slurm merge job runs)");
  merge->add_option("folder", o->id, "The batch's out folder")->required();
  merge->callback([o, &exit_code] { exit_code = run_batch_merge(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
