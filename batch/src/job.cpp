// SPDX-License-Identifier: GPL-3.0-or-later
// The job file: reading, checking, resolving paths and globs; OUT/batch.json.
#include <glob.h>

#include <algorithm>
#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/batch/batch.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/process.hpp"

namespace lithoscan::batch {
namespace fs = std::filesystem;

namespace {

Error job_error(const ConfigNode& at, std::string_view message) { return at.error(Errc::invalid_argument, message); }

// A relative path is taken from the job file's folder.
fs::path from_job_dir(const fs::path& dir, const std::string& p) {
  fs::path path(p);
  return fs::absolute(path.is_absolute() ? path : dir / path).lexically_normal();
}

bool has_glob_chars(const std::string& s) { return s.find_first_of("*?[") != std::string::npos; }

Result<std::vector<fs::path>> expand_input(const ConfigNode& at, const fs::path& dir, const std::string& pattern) {
  const fs::path full = from_job_dir(dir, pattern);
  if (!has_glob_chars(pattern)) {
    std::error_code ec;
    if (!fs::exists(full, ec)) return std::unexpected(Error{Errc::not_found, fmt::format("{}: input {} does not exist", at.where(), full.string())});
    return std::vector<fs::path>{full};
  }
  glob_t g{};
  const int rc = ::glob(full.c_str(), 0, nullptr, &g);
  std::vector<fs::path> out;
  for (std::size_t k = 0; rc == 0 && k < g.gl_pathc; ++k) out.emplace_back(g.gl_pathv[k]);
  ::globfree(&g);
  if (out.empty()) return std::unexpected(Error{Errc::not_found, fmt::format("{}: '{}' matches no file (in {})", at.where(), pattern, dir.string())});
  std::sort(out.begin(), out.end());
  return out;
}

// An option value that names an existing file or folder next to the job file is made absolute, so a
// task finds it from any working directory.
std::string resolve_value(const fs::path& dir, const std::string& v) {
  if (v.empty() || v[0] == '-') return v;
  std::error_code ec;
  const fs::path p(v);
  if (!p.is_absolute() && fs::exists(dir / p, ec)) return (fs::absolute(dir / p)).lexically_normal().string();
  return v;
}

Result<std::vector<std::string>> read_options(const ConfigNode& node, const fs::path& dir) {
  std::vector<std::string> out;
  if (node.is_sequence()) {
    auto list = node.as_list<std::string>();
    if (!list) return std::unexpected(list.error());
    for (const auto& s : *list) out.push_back(resolve_value(dir, s));
  } else if (node.is_map()) {
    for (const auto& key : node.keys()) {
      auto c = node.child(key);
      if (!c) return std::unexpected(c.error());
      if (!c->is_scalar()) return std::unexpected(job_error(*c, "expected a value (a number, a word, a path or true/false)"));
      auto text = c->as<std::string>();
      if (!text) return std::unexpected(text.error());
      const std::string flag = key.rfind("--", 0) == 0 ? key : "--" + key;
      if (*text == "true") {
        out.push_back(flag);
      } else if (*text != "false") {
        out.push_back(flag);
        out.push_back(resolve_value(dir, *text));
      }
    }
  } else {
    return std::unexpected(job_error(node, "expected a map (tolerance: 0.1) or a list of command-line words"));
  }
  for (const auto& w : out) {
    if (w == "--out" || w.rfind("--out=", 0) == 0) return std::unexpected(job_error(node, "--out is set by the batch (OUT/tasks/NNNN/output): remove it"));
  }
  return out;
}

}  // namespace

const std::vector<std::string>& known_commands() {
  static const std::vector<std::string> commands{"reconstruct", "tunnel", "traces", "sets", "process"};
  return commands;
}

fs::path task_dir(const Job& job, std::size_t index) {
  if (index == kPrepareTask) return job.out / "tasks" / "prepare";
  if (index == kMergeTask) return job.out / "tasks" / "merge";
  return job.out / "tasks" / fmt::format("{:04d}", index);
}

bool writes_into_input(const Job& job) { return job.command == "process"; }

fs::path task_output(const Job& job, std::size_t index) {
  if (job.tiled()) return job.out / "output";  // one tunnel: every stage writes the same folder
  return writes_into_input(job) ? job.inputs.at(index) / "results" : task_dir(job, index) / "output";
}

std::string_view task_state_name(TaskState s) {
  switch (s) {
    case TaskState::pending: return "pending";
    case TaskState::running: return "running";
    case TaskState::done: return "done";
    case TaskState::failed: return "failed";
  }
  return "?";
}

Result<Job> load_job(const fs::path& job_file, const fs::path& program) {
  auto root = load_config_file(job_file);
  if (!root) return std::unexpected(root.error());
  if (!root->is_map()) return std::unexpected(job_error(*root, "a job file is a map (command:, inputs:, out:)"));
  if (auto k = root->check_keys({"name", "command", "inputs", "options", "out", "retries", "task_timeout_s", "tiles"}); !k) return std::unexpected(k.error());
  const fs::path dir = fs::absolute(job_file).parent_path();
  Job job;
  job.program = program;
  auto name = root->get_or<std::string>("name", job_file.stem().string());
  if (!name) return std::unexpected(name.error());
  job.name = *name;
  auto command = root->get<std::string>("command");
  if (!command) return std::unexpected(command.error());
  if (std::find(known_commands().begin(), known_commands().end(), *command) == known_commands().end()) {
    return std::unexpected(job_error(*root->child("command"), fmt::format("unknown command '{}' (known: {})", *command, fmt::join(known_commands(), ", "))));
  }
  job.command = *command;
  auto inputs = root->child("inputs");
  if (!inputs) return std::unexpected(inputs.error());
  auto patterns = inputs->as_list<std::string>();
  if (!patterns) return std::unexpected(patterns.error());
  if (patterns->empty()) return std::unexpected(job_error(*inputs, "no inputs"));
  for (const auto& p : *patterns) {
    auto files = expand_input(*inputs, dir, p);
    if (!files) return std::unexpected(files.error());
    for (auto& f : *files) {
      if (std::find(job.inputs.begin(), job.inputs.end(), f) != job.inputs.end()) {
        return std::unexpected(job_error(*inputs, fmt::format("{} is named twice", f.string())));
      }
      job.inputs.push_back(std::move(f));
    }
  }
  if (job.command == "process") {
    for (const auto& in : job.inputs) {
      std::error_code dir_ec;
      if (!fs::exists(in / "run.json", dir_ec)) {
        return std::unexpected(job_error(*inputs, fmt::format("{}: not a run folder (no run.json): `process` takes run folders", in.string())));
      }
    }
  }
  if (auto o = root->optional_child("options")) {
    auto opts = read_options(*o, dir);
    if (!opts) return std::unexpected(opts.error());
    job.options = std::move(*opts);
  }
  auto out = root->get<std::string>("out");
  if (!out) return std::unexpected(out.error());
  job.out = from_job_dir(dir, *out);
  std::error_code ec;
  if (fs::exists(job.out, ec) && !fs::is_directory(job.out, ec)) {
    return std::unexpected(job_error(*root->child("out"), fmt::format("{} exists and is not a folder", job.out.string())));
  }
  auto retries = root->get_or<int>("retries", 0);
  if (!retries) return std::unexpected(retries.error());
  if (*retries < 0 || *retries > 10) return std::unexpected(job_error(*root->child("retries"), "retries: 0 to 10"));
  job.retries = *retries;
  auto timeout = root->get_or<double>("task_timeout_s", 0.0);
  if (!timeout) return std::unexpected(timeout.error());
  if (*timeout < 0) return std::unexpected(job_error(*root->child("task_timeout_s"), "task_timeout_s: 0 (none) or more"));
  job.task_timeout_s = *timeout;
  if (auto t = root->optional_child("tiles")) {
    if (job.command != "tunnel") return std::unexpected(job_error(*t, "tiles: is for command tunnel (one tunnel by chainage tiles)"));
    if (auto k = t->check_keys({"length_m"}); !k) return std::unexpected(k.error());
    auto length = t->get<double>("length_m");
    if (!length) return std::unexpected(length.error());
    if (!(*length > 0)) return std::unexpected(job_error(*t->child("length_m"), "length_m: the owned chainage length of a tile, more than 0"));
    job.tile_length_m = *length;
    // The array's size, from the design alone (no point is read here): lithoscan tunnel --stage count.
    std::vector<std::string> argv{job.program.string(), "tunnel", "--stage", "count", "--tile-length", fmt::format("{}", job.tile_length_m), "--json",
                                  "--out", (job.out / "output").string()};  // (count writes nothing)
    argv.insert(argv.end(), job.options.begin(), job.options.end());
    CommandOptions run;
    run.timeout = std::chrono::milliseconds(60000);
    auto counted = run_command(argv, run);
    if (!counted) return std::unexpected(counted.error());
    if (!counted->ok()) {
      return std::unexpected(job_error(*t, fmt::format("the tiles of this tunnel cannot be counted: {}", last_lines(counted->err.empty() ? counted->out : counted->err, 3))));
    }
    try {
      job.tile_count = nlohmann::json::parse(counted->out).at("tiles").get<std::size_t>();
    } catch (const std::exception& e) {
      return std::unexpected(job_error(*t, fmt::format("lithoscan tunnel --stage count answered '{}': {}", counted->out, e.what())));
    }
    if (job.tile_count == 0) return std::unexpected(job_error(*t, "the design makes no tile"));
  }
  return job;
}

namespace {
nlohmann::json job_json(const Job& job) {
  nlohmann::json j;
  j["name"] = job.name;
  j["command"] = job.command;
  j["inputs"] = nlohmann::json::array();
  for (const auto& i : job.inputs) j["inputs"].push_back(i.string());
  j["options"] = job.options;
  j["out"] = job.out.string();
  j["retries"] = job.retries;
  j["task_timeout_s"] = job.task_timeout_s;
  j["program"] = job.program.string();
  if (job.tiled()) j["tiles"] = {{"length_m", job.tile_length_m}, {"count", job.tile_count}};
  return j;
}
}  // namespace

Result<void> prepare(const Job& job) {
  std::error_code ec;
  fs::create_directories(job.out / "tasks", ec);
  if (ec) return std::unexpected(Error{Errc::io_error, fmt::format("{}: cannot create: {}", job.out.string(), ec.message())});
  const fs::path file = job.out / "batch.json";
  const std::string text = job_json(job).dump(2) + "\n";
  if (fs::exists(file, ec)) {
    auto old = load_prepared(job.out);
    if (!old) return std::unexpected(old.error());
    // The same job again (a re-run after failures) keeps its folder; another job does not overwrite it.
    if (old->command != job.command || old->inputs != job.inputs || old->options != job.options || old->tile_length_m != job.tile_length_m) {
      return std::unexpected(Error{Errc::invalid_argument,
                                   fmt::format("{} holds another job ('{}', {} inputs): give another out folder or remove it", job.out.string(),
                                               old->name, old->inputs.size())});
    }
  }
  return write_file_atomic(file, text);
}

Result<Job> load_prepared(const fs::path& out) {
  const fs::path file = out / "batch.json";
  auto text = read_file(file);
  if (!text) return std::unexpected(Error{Errc::not_found, fmt::format("{}: no batch.json: not a batch folder", out.string())});
  try {
    const auto j = nlohmann::json::parse(*text);
    Job job;
    job.name = j.at("name").get<std::string>();
    job.command = j.at("command").get<std::string>();
    for (const auto& i : j.at("inputs")) job.inputs.emplace_back(i.get<std::string>());
    job.options = j.at("options").get<std::vector<std::string>>();
    job.out = fs::absolute(out).lexically_normal();  // where it is now (the folder may have been moved)
    job.retries = j.at("retries").get<int>();
    job.task_timeout_s = j.value("task_timeout_s", 0.0);
    job.program = j.at("program").get<std::string>();
    if (j.contains("tiles")) {
      job.tile_length_m = j["tiles"].at("length_m").get<double>();
      job.tile_count = j["tiles"].at("count").get<std::size_t>();
    }
    return job;
  } catch (const std::exception& e) {
    return std::unexpected(Error{Errc::parse_error, fmt::format("{}: {}", file.string(), e.what())});
  }
}

}  // namespace lithoscan::batch
