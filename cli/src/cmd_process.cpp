// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan process RUN_DIR [--steps a,b] [--set STEP.KEY=VALUE ...]: runs processing steps again on a stored run folder (a z-stack
// or a laser scan), through the same runner, steps and parameters as the live run: the stored slices or
// sectors are fed in order, exactly as they were stored, so the outputs equal the live ones. By default
// the plan's own steps (with its parameters); --steps picks some of them, or others with their defaults;
// --set changes one parameter of one step (the same keys as a plan's {step: {key: value}}), checked by
// the step as a plan's are.
// A run folder that an engine is still writing is refused (its run.lock is held).
#include <fmt/format.h>
#include <fmt/ranges.h>

#include "common.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/runner/stored_run.hpp"
#include "run_processing.hpp"

namespace lithoscan::cli {
namespace {

struct ProcessOptions {
  std::string run_dir;
  std::vector<std::string> steps;
  std::vector<std::string> sets;  // STEP.KEY=VALUE
  bool quiet = false, json = false;
};

// The steps to run: the plan's, or those named (with the plan's parameters where the plan has the step).
Result<std::vector<StepSpec>> choose_steps(const processing::StoredRun& run, const std::vector<std::string>& names) {
  if (names.empty()) {
    if (run.steps.empty()) {
      return fail(Errc::invalid_argument, "{}: the run's plan has no processing steps: name them with --steps ({})", run.folder.string(),
                  fmt::join(step_registry().names(), ", "));
    }
    return run.steps;
  }
  std::vector<StepSpec> out;
  for (const auto& name : names) {
    auto it = std::find_if(run.steps.begin(), run.steps.end(), [&](const StepSpec& s) { return s.name == name; });
    out.push_back(it != run.steps.end() ? *it : StepSpec{name, {}, "--steps"});
  }
  return out;
}

// Applies each --set STEP.KEY=VALUE to the step it names, which must be among those to run.
Result<void> apply_sets(std::vector<StepSpec>& steps, const std::vector<std::string>& sets) {
  for (const auto& set : sets) {
    const auto dot = set.find('.');
    const auto eq = set.find('=');
    if (dot == std::string::npos || eq == std::string::npos || dot == 0 || eq < dot + 2) {
      return fail(Errc::invalid_argument, "--set {}: write STEP.KEY=VALUE, e.g. --set reconstruct.z_mean_max=5", set);
    }
    const std::string name = set.substr(0, dot);
    auto it = std::find_if(steps.begin(), steps.end(), [&](const StepSpec& s) { return s.name == name; });
    if (it == steps.end()) {
      return fail(Errc::invalid_argument, "--set {}: '{}' is not among the steps to run ({})", set, name, fmt::join(step_names(steps), ", "));
    }
    it->set(set.substr(dot + 1, eq - dot - 1), set.substr(eq + 1));
    if (it->location.empty() || it->location == "--steps") it->location = "--set";
  }
  return {};
}

int run_process(const ProcessOptions& o) {
  auto run = processing::open_stored_run(o.run_dir);
  if (!run) return report(run.error());
  // The engine holds run.lock while it writes (lithoscand or lithoscan acquire|scan): refuse, naming the run.
  auto lock = try_lock_file(run->folder / "run.lock");
  if (!lock) {
    return report(Error{Errc::busy, fmt::format("run {} ({}) is still being written: wait until it ends, or abort it", run->run_id,
                                                run->folder.string())});
  }
  if (run->stored == 0) {
    return report(Error{Errc::invalid_argument, fmt::format("{}: the run stored no {} to process", o.run_dir, run->kind == "laser_scan" ? "sectors" : "slices")});
  }
  auto steps = choose_steps(*run, o.steps);
  if (!steps) return report(steps.error());
  if (auto r = apply_sets(*steps, o.sets); !r) return report(r.error());
  const bool verbose = !o.quiet && !o.json;
  auto processing = RunProcessing::bind(*steps, run->context, !o.json);
  if (!processing) return report(processing.error());
  if (verbose) {
    fmt::print(stderr, "lithoscan: processing run {} ({} {} stored, state {}): {}\n", run->run_id, run->stored,
               run->kind == "laser_scan" ? "sectors" : "slices", run->state.empty() ? "unknown" : run->state, fmt::join(step_names(*steps), ", "));
  }
  const auto t0 = std::chrono::steady_clock::now();
  if (auto fed = processing::feed_stored_run((*processing)->pipeline(), *run); !fed) {
    (void)(*processing)->conclude(false);
    return report(fed.error());
  }
  auto results = (*processing)->conclude(true);
  if (!results) return report(results.error());
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (o.json) {
    fmt::print("{}\n", nlohmann::json{{"run_id", run->run_id}, {"steps", step_names(*steps)}, {"results", *results}, {"wall_s", wall}}.dump(2));
    return kExitOk;
  }
  fmt::print("Processed run {} ({} {}) in {:.1f} s:\n", run->run_id, run->stored, run->kind == "laser_scan" ? "sectors" : "slices", wall);
  print_results(*results, run->folder);
  return kExitOk;
}

const RegisterCommand registered_process([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<ProcessOptions>();
  auto* cmd = app.add_subcommand("process", "Run processing steps again on a stored run folder (outputs in RUN_DIR/results/<step>/)");
  cmd->add_option("run_dir", o->run_dir, "A run folder (lithoscan acquire|scan --out, or lithoscand's storage/runs/<id>)")->required();
  cmd->add_option("--steps", o->steps, "Steps to run (default: the plan's), comma separated")->delimiter(',');
  cmd->add_option("--set", o->sets, "STEP.KEY=VALUE: one parameter of a step to run, as in a plan (repeat for more)");
  cmd->add_flag("--quiet", o->quiet, "No progress output");
  cmd->add_flag("--json", o->json, "Print the results as JSON");
  cmd->callback([o, &exit_code] { exit_code = run_process(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
