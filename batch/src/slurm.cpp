// SPDX-License-Identifier: GPL-3.0-or-later
// Slurm: the array and merge scripts, sbatch, and the state from squeue / scontrol and the tasks' own
// files (no slurmdbd or sacct needed).
#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <map>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/batch/batch.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/process.hpp"

namespace lithoscan::batch {
namespace fs = std::filesystem;

namespace {

constexpr std::chrono::milliseconds kSlurmCommandTimeout{30000};

Error slurm_refused(std::string message) { return Error{Errc::invalid_argument, std::move(message)}; }

// One Slurm command with its output; a missing program or a failure is an error that says which.
Result<std::string> slurm_query(const std::vector<std::string>& argv) {
  CommandOptions o;
  o.timeout = kSlurmCommandTimeout;
  auto r = run_command(argv, o);
  if (!r) {
    return std::unexpected(Error{Errc::not_found, fmt::format("{}: Slurm's command is not installed here (or not in PATH): {}", argv[0], r.error().message)});
  }
  if (r->timed_out) return std::unexpected(slurm_refused(fmt::format("{} did not answer within {} s: is slurmctld reachable?", argv[0], kSlurmCommandTimeout.count() / 1000)));
  if (!r->ok()) {
    const std::string why = last_lines(r->err.empty() ? r->out : r->err, 3);
    return std::unexpected(slurm_refused(fmt::format("{} failed (exit {}): {}", fmt::join(argv, " "), r->exit_code, why)));
  }
  return r->out;
}

// The non-empty lines of a command's output.
std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> out;
  for (std::size_t pos = 0; pos < text.size();) {
    const std::size_t end = text.find('\n', pos);
    std::string line = text.substr(pos, end == std::string::npos ? std::string::npos : end - pos);
    if (!line.empty()) out.push_back(std::move(line));
    if (end == std::string::npos) break;
    pos = end + 1;
  }
  return out;
}

std::string shell_quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

// `Key=Value` of scontrol's one-line output (values end at the next space).
std::optional<std::string> scontrol_field(const std::string& line, const std::string& key) {
  std::size_t pos = 0;
  const std::string k = key + "=";
  while ((pos = line.find(k, pos)) != std::string::npos) {
    if (pos == 0 || line[pos - 1] == ' ' || line[pos - 1] == '\n') {
      const std::size_t start = pos + k.size();
      const std::size_t end = line.find_first_of(" \n", start);
      return line.substr(start, end == std::string::npos ? std::string::npos : end - start);
    }
    pos += k.size();
  }
  return std::nullopt;
}

std::string job_id_of(const std::string& parsable) {
  std::string id = parsable.substr(0, parsable.find(';'));
  while (!id.empty() && std::isspace(static_cast<unsigned char>(id.back()))) id.pop_back();
  return id;
}

Result<void> write_script(const fs::path& file, const std::string& text) {
  if (auto w = write_file_atomic(file, text); !w) return w;
  if (::chmod(file.c_str(), 0755) != 0) return std::unexpected(Error{Errc::io_error, fmt::format("{}: chmod failed", file.string())});
  return {};
}

std::string sbatch_header(const Job& job, const SlurmOptions& o, const std::string& what, const std::string& output) {
  std::string s = fmt::format("#!/bin/sh\n# lithoscan batch '{}': {} (written by lithoscan batch submit; docs/batch.md)\n", job.name, what);
  s += fmt::format("#SBATCH --job-name=lithoscan-{}\n#SBATCH --chdir={}\n#SBATCH --output={}\n", job.name, job.out.string(), output);
  if (!o.partition.empty()) s += fmt::format("#SBATCH --partition={}\n", o.partition);
  if (!o.account.empty()) s += fmt::format("#SBATCH --account={}\n", o.account);
  if (!o.time.empty()) s += fmt::format("#SBATCH --time={}\n", o.time);
  if (!o.mem.empty()) s += fmt::format("#SBATCH --mem={}\n", o.mem);
  return s;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

bool is_job_id(const std::string& s) { return !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); }); }

}  // namespace

std::string SlurmOptions::beside_sbatch(const std::string& name) const {
  const fs::path p(sbatch);
  return p.has_parent_path() ? (p.parent_path() / name).string() : name;
}

void SlurmOptions::use_sbatch(const std::string& path) {
  sbatch = path;
  squeue = beside_sbatch("squeue");
  scontrol = beside_sbatch("scontrol");
  sinfo = beside_sbatch("sinfo");
}

Result<Submission> submit_slurm(const Job& job, const SlurmOptions& o) {
  // Checks first: nothing is submitted unless Slurm answers and takes this job.
  if (!find_program(o.sbatch)) {
    return std::unexpected(Error{Errc::not_found, fmt::format("{}: not found: Slurm's client commands are not installed here (Debian: slurm-client)", o.sbatch)});
  }
  auto partitions = slurm_query({o.sinfo, "-h", "-o", "%P"});
  if (!partitions) return std::unexpected(partitions.error());
  std::vector<std::string> names;
  for (std::string p : lines(*partitions)) {
    if (p.back() == '*') p.pop_back();  // the default partition
    if (!p.empty()) names.push_back(std::move(p));
  }
  if (names.empty()) return std::unexpected(slurm_refused("Slurm has no partition (sinfo lists none)"));
  if (!o.partition.empty() && std::find(names.begin(), names.end(), o.partition) == names.end()) {
    return std::unexpected(slurm_refused(fmt::format("--partition {}: Slurm has no such partition (it has: {})", o.partition, fmt::join(names, ", "))));
  }
  auto config = slurm_query({o.scontrol, "show", "config"});
  if (!config) return std::unexpected(config.error());
  std::size_t max_array = 1001;  // Slurm's default
  if (auto pos = config->find("MaxArraySize"); pos != std::string::npos) {
    const std::size_t eq = config->find('=', pos);
    if (eq != std::string::npos) max_array = std::strtoul(config->c_str() + eq + 1, nullptr, 10);
  }
  if (job.task_count() > max_array) {
    return std::unexpected(slurm_refused(fmt::format("{} tasks: more than this cluster's MaxArraySize ({}): {}", job.task_count(), max_array,
                                                     job.tiled() ? "give a longer tiles: length_m" : "split the job file")));
  }
  if (auto p = prepare(job); !p) return std::unexpected(p.error());

  const fs::path dir = job.out / "slurm";
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return std::unexpected(Error{Errc::io_error, fmt::format("{}: {}", dir.string(), ec.message())});
  Submission s;
  s.array_script = dir / "array.sh";
  s.merge_script = dir / "merge.sh";
  const std::string program = shell_quote(job.program.string()), out = shell_quote(job.out.string());
  std::string array = sbatch_header(job, o, fmt::format("{} tasks, one per {}", job.task_count(), job.tiled() ? "tile" : "input"), (dir / "task-%a.out").string());
  array += fmt::format("#SBATCH --array=0-{}\nexec {} batch task {} --index \"$SLURM_ARRAY_TASK_ID\"\n", job.task_count() - 1, program, out);
  std::string merge = sbatch_header(job, o, "the merge, after every task succeeded", (dir / "merge.out").string());
  merge += fmt::format("exec {} batch merge {}\n", program, out);
  if (auto w = write_script(s.array_script, array); !w) return std::unexpected(w.error());
  if (auto w = write_script(s.merge_script, merge); !w) return std::unexpected(w.error());

  // A tiled tunnel: its prepare job first; the array waits for it.
  std::vector<std::string> array_argv{o.sbatch, "--parsable"};
  if (job.tiled()) {
    s.prepare_script = dir / "prepare.sh";
    std::string prep = sbatch_header(job, o, "the tunnel's prepare stage (both passes over the clouds), before the tiles", (dir / "prepare.out").string());
    prep += fmt::format("exec {} batch task {} --index prepare\n", program, out);
    if (auto w = write_script(s.prepare_script, prep); !w) return std::unexpected(w.error());
    auto p = slurm_query({o.sbatch, "--parsable", s.prepare_script.string()});
    if (!p) return std::unexpected(Error{p.error().code, "sbatch refused the prepare job: " + p.error().message});
    s.prepare_job = job_id_of(*p);
    array_argv.insert(array_argv.end(), {"--dependency=afterok:" + s.prepare_job, "--kill-on-invalid-dep=yes"});
  }
  array_argv.push_back(s.array_script.string());
  auto a = slurm_query(array_argv);
  if (!a) {
    if (!s.prepare_job.empty()) (void)slurm_query({o.beside_sbatch("scancel"), s.prepare_job});
    return std::unexpected(Error{a.error().code, "sbatch refused the array job: " + a.error().message});
  }
  s.array_job = job_id_of(*a);
  auto m = slurm_query({o.sbatch, "--parsable", "--dependency=afterok:" + s.array_job, "--kill-on-invalid-dep=yes", s.merge_script.string()});
  if (!m) {
    // Do not leave an array whose results nobody merges.
    (void)slurm_query({o.beside_sbatch("scancel"), s.array_job});
    if (!s.prepare_job.empty()) (void)slurm_query({o.beside_sbatch("scancel"), s.prepare_job});
    return std::unexpected(Error{m.error().code, fmt::format("sbatch refused the merge job (array job {} cancelled): {}", s.array_job, m.error().message)});
  }
  s.merge_job = job_id_of(*m);
  nlohmann::json j{{"prepare_job", s.prepare_job.empty() ? nlohmann::json(nullptr) : nlohmann::json(s.prepare_job)},
                   {"array_job", s.array_job},
                   {"merge_job", s.merge_job},
                   {"submitted", utc_timestamp(std::chrono::system_clock::now())},
                   {"partition", o.partition},
                   {"account", o.account},
                   {"time", o.time},
                   {"mem", o.mem}};
  if (auto w = write_file_atomic(dir / "jobs.json", j.dump(2) + "\n"); !w) return std::unexpected(w.error());
  return s;
}

Result<Status> status(const std::string& folder_or_job_id, const SlurmOptions& o) {
  fs::path out(folder_or_job_id);
  std::error_code ec;
  if (!fs::is_directory(out, ec)) {
    if (!is_job_id(folder_or_job_id)) return std::unexpected(Error{Errc::not_found, fmt::format("{}: neither a batch folder nor a Slurm job id", folder_or_job_id)});
    auto line = slurm_query({o.scontrol, "show", "job", "-o", folder_or_job_id});
    if (!line) {
      return std::unexpected(Error{Errc::not_found, fmt::format("Slurm job {}: {} (Slurm forgets finished jobs after MinJobAge: give the batch folder)", folder_or_job_id,
                                                                line.error().message)});
    }
    auto work = scontrol_field(*line, "WorkDir");
    if (!work) return std::unexpected(Error{Errc::not_found, fmt::format("Slurm job {}: no WorkDir in scontrol's answer", folder_or_job_id)});
    out = *work;
  }
  auto job = load_prepared(out);
  if (!job) return std::unexpected(job.error());
  Status st;
  st.job = *job;
  if (job->tiled()) st.prepare = read_task(*job, kPrepareTask);
  for (std::size_t k = 0; k < job->task_count(); ++k) st.tasks.push_back(read_task(*job, k));
  st.merged = fs::exists(job->out / "summary.json", ec);
  st.merge_state = st.merged ? "done" : "not run";

  const fs::path jobs_file = job->out / "slurm" / "jobs.json";
  auto jobs_text = read_file(jobs_file);
  if (!jobs_text) return st;  // a local batch
  Submission sub;
  try {
    const auto j = nlohmann::json::parse(*jobs_text);
    sub.array_job = j.at("array_job").get<std::string>();
    sub.merge_job = j.at("merge_job").get<std::string>();
    if (j.contains("prepare_job") && j["prepare_job"].is_string()) sub.prepare_job = j["prepare_job"].get<std::string>();
  } catch (const std::exception& e) {
    return std::unexpected(Error{Errc::parse_error, fmt::format("{}: {}", jobs_file.string(), e.what())});
  }
  sub.array_script = job->out / "slurm" / "array.sh";
  sub.merge_script = job->out / "slurm" / "merge.sh";
  st.slurm = sub;

  // Tasks without a final file: what the queue says of them.
  std::map<std::size_t, std::string> queued;
  if (auto q = slurm_query({o.squeue, "-h", "-r", "-j", sub.array_job, "-o", "%K|%T|%r"})) {
    for (const auto& line : lines(*q)) {
      const std::size_t bar = line.find('|');
      if (bar != std::string::npos && is_job_id(line.substr(0, bar))) queued[std::stoul(line.substr(0, bar))] = line.substr(bar + 1);
    }
  }
  const bool array_in_queue = !queued.empty();
  // A tiled job's prepare task: the queue's word while it has no final record.
  if (st.prepare && st.prepare->state != TaskState::done && st.prepare->state != TaskState::failed && !sub.prepare_job.empty()) {
    auto q = slurm_query({o.squeue, "-h", "-j", sub.prepare_job, "-o", "%T"});
    if (q && !q->empty()) {
      st.prepare->state = q->rfind("RUNNING", 0) == 0 ? TaskState::running : TaskState::pending;
    } else {
      st.prepare->state = TaskState::failed;
      auto log = read_file(job->out / "slurm" / "prepare.out");
      st.prepare->log_tail = fmt::format("ended without a result{}", log && !log->empty() ? ":\n" + last_lines(*log, 8) : std::string(": no Slurm output"));
    }
  }
  const bool waits_for_prepare = st.prepare && st.prepare->state != TaskState::done && st.prepare->state != TaskState::failed;
  for (auto& t : st.tasks) {
    if (t.state == TaskState::done || t.state == TaskState::failed) continue;
    if (auto it = queued.find(t.index); it != queued.end()) {
      t.state = it->second.rfind("RUNNING", 0) == 0 || it->second.rfind("COMPLETING", 0) == 0 || it->second.rfind("CONFIGURING", 0) == 0
                    ? TaskState::running
                    : TaskState::pending;
      continue;
    }
    if ((array_in_queue || waits_for_prepare) && t.state == TaskState::pending) continue;  // not yet listed (being scheduled)
    // Gone from the queue without a final record: cancelled, timed out or its node died.
    t.state = TaskState::failed;
    auto log = read_file(job->out / "slurm" / fmt::format("task-{}.out", t.index));
    t.log_tail = fmt::format("ended without a result (it could not start, was cancelled, killed at its time limit or lost with its node){}",
                             log && !log->empty() ? ":\n" + last_lines(*log, 8) : std::string(": no Slurm output"));
  }
  if (!st.merged) {
    auto q = slurm_query({o.squeue, "-h", "-j", sub.merge_job, "-o", "%T|%r"});
    if (q && !q->empty()) {
      const std::string s = last_lines(*q, 1);
      st.merge_state = s.rfind("PENDING", 0) == 0 ? "pending (" + s.substr(s.find('|') + 1) + ")" : "running";
    } else if (auto line = slurm_query({o.scontrol, "show", "job", "-o", sub.merge_job})) {
      std::string state = scontrol_field(*line, "JobState").value_or("UNKNOWN");
      const std::string reason = scontrol_field(*line, "Reason").value_or("None");
      // The merge may have ended between the summary.json check above and this query.
      if (state == "COMPLETED") st.merged = fs::exists(job->out / "summary.json", ec);
      st.merge_state = state == "CANCELLED" && reason.find("Dependency") != std::string::npos ? "cancelled: a task failed (its dependency can never be met)"
                       : state == "COMPLETED"                                               ? "done"
                                                                                            : fmt::format("{} ({})", lower(state), reason);
    } else {
      st.merge_state = "unknown (Slurm forgot the merge job; no summary.json)";
    }
  }
  return st;
}

}  // namespace lithoscan::batch
