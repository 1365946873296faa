// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan acquire: runs a z-stack plan (from --plan, from flags, or a plan with flags on top) on an
// instrument and stores it in --out, with the plan's processing steps on the slices as they are stored
// (OUT/results/<step>/, as in lithoscand). Ctrl-C stops after the current slice; what was stored stays,
// and `--resume` continues the run folder from its next slice (the plan from its run.json).
#include <atomic>
#include <csignal>
#include <sstream>
#include <thread>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "common.hpp"
#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/core/files.hpp"
#include "run_processing.hpp"

namespace lithoscan::cli {
namespace {

struct AcquireOptions {
  InstrumentOptions instrument;
  std::string plan_file;
  std::string out;
  std::string objective = "20x";
  std::int64_t laser_nm = 488;
  std::string format = "512";
  std::int64_t scan_hz = 400;
  double z_step = 1.0;
  double z_start = 0.0;
  std::int64_t slices = 40;
  double z_end = 0.0;
  std::string channels = "fluorescence,reflection,transmission";
  double zoom = 1.0;
  bool bidirectional = false;
  std::int64_t bit_depth = 8;
  double power = 20.0;
  double time_scale = 1.0;
  bool quiet = false;
  bool json = false;
  bool resume = false;
  CLI::App* cmd = nullptr;

  [[nodiscard]] bool given(const char* flag) const { return cmd->count(flag) > 0; }
};

std::vector<std::string> split(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream s(text);
  std::string item;
  while (std::getline(s, item, ',')) {
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

Result<acquisition::ZStackPlan> build_plan(const AcquireOptions& o) {
  acquisition::ZStackPlan plan;
  acquisition::PlanLimits limits;
  limits.processing = step_registry().names();
  if (!o.plan_file.empty()) {
    auto p = acquisition::load_zstack_plan(o.plan_file, limits);
    if (!p) return fail(p.error());
    plan = *p;
  } else if (o.resume) {
    // The plan of the run being resumed, as its run.json keeps it (flags given as well override it).
    auto node = resumed_plan(o.out);
    if (!node) return fail(node.error());
    auto p = acquisition::parse_zstack_plan(*node, limits);
    if (!p) return fail(p.error());
    plan = *p;
  } else {
    plan.settings.channels = split(o.channels);
  }
  const bool fresh = o.plan_file.empty() && !o.resume;
  auto& s = plan.settings;
  if (fresh || o.given("--objective")) s.objective = o.objective;
  if (fresh || o.given("--laser")) s.laser_nm = o.laser_nm;
  if (fresh || o.given("--format")) {
    auto f = acquisition::parse_format(o.format);
    if (!f) return fail(Errc::invalid_argument, "--format {}: {} (expected 512, 1024, 2048 or WxH)", o.format, f.error().message);
    s.format_x = f->first;
    s.format_y = f->second;
  }
  if (fresh || o.given("--scan-hz")) s.scan_hz = o.scan_hz;
  if (fresh || o.given("--zoom")) s.zoom = o.zoom;
  if (fresh || o.given("--bidirectional")) s.bidirectional = o.bidirectional;
  if (fresh || o.given("--bit-depth")) s.bit_depth = o.bit_depth;
  if (fresh || o.given("--power")) s.laser_power_pct = o.power;
  if (o.given("--channels")) s.channels = split(o.channels);
  if (fresh || o.given("--z-start")) plan.start_um = o.z_start;
  if (fresh || o.given("--z-step")) {
    if (!(o.z_step > 0.0) || o.z_step > 1000.0) {
      return fail(Errc::invalid_argument, "--z-step {:g} um is out of range (limits: more than 0 up to 1000 um)", o.z_step);
    }
    plan.step_um = o.z_step;
  }
  if (o.given("--z-end")) {
    if (o.z_end < plan.start_um) return fail(Errc::invalid_argument, "--z-end {:g} is below the start {:g}", o.z_end, plan.start_um);
    plan.slices = static_cast<std::uint32_t>(std::floor((o.z_end - plan.start_um) / plan.step_um + 1e-9) + 1);
  } else if (fresh || o.given("--slices")) {
    if (o.slices < 1 || o.slices > 100000) return fail(Errc::invalid_argument, "--slices {} is out of range (limits: 1 to 100000)", o.slices);
    plan.slices = static_cast<std::uint32_t>(o.slices);
  }
  if (o.given("--time-scale")) plan.time_scale = o.time_scale;
  if (s.channels.empty()) return fail(Errc::invalid_argument, "--channels: at least one channel is needed");
  return plan;
}

int run_acquire(const AcquireOptions& o) {
  auto plan = build_plan(o);
  if (!plan) return report(plan.error());
  auto inst = open_instrument(o.instrument);
  if (!inst) return report(inst.error());
  if (!inst->microscope) {
    return report(Error{Errc::invalid_argument, fmt::format("{}: the instrument is not a confocal microscope (no scan head)", inst->source)});
  }
  acquisition::EngineOptions eo;
  eo.profile_name = inst->name;
  if (o.resume) eo.run_id = resumed_run_id(o.out);  // its documents continue in events.jsonl
  acquisition::AcquisitionEngine engine(*inst->microscope, eo);
  // Validate before printing anything about the run: a bad setting or step exits 2 with one message.
  auto valid = engine.validate(*plan);
  if (!valid) return report(valid.error());
  const auto& vs = valid->settings;
  const processing::StepContext context{vs.settings.channels, {vs.pixel_size_um, vs.pixel_size_y_um, plan->step_um}, plan->slices,
                                        std::filesystem::absolute(o.out), "zstack",
                                        o.instrument.profile.empty() ? std::filesystem::current_path()
                                                                     : std::filesystem::absolute(o.instrument.profile).parent_path(),
                                        plan->multi_stack() ? plan->tile_count() : 0u, plan->time_points(), valid->tile_positions};
  auto processing = RunProcessing::bind(plan->processing, context, !o.json);
  if (!processing) return report(processing.error());

  ProgressBar bar("acquire", plan->slices * plan->stacks(), !o.quiet && !o.json);
  std::optional<InterruptWatcher> interrupt(std::in_place, [&engine] { engine.interrupt(); });
  auto summary = engine.run(*plan, o.out, [&](const acquisition::RunDocument& d) {
    if (d.kind == acquisition::DocumentKind::start || d.kind == acquisition::DocumentKind::resume) {
      const auto first = d.body.value("first_slice", 0u);
      if (first > 0 && !(*processing)->refeed(first, plan->start_um, plan->step_um)) engine.abort();
    } else if (d.kind == acquisition::DocumentKind::event) {
      bar.update(d.data("slices_stored", 0u),
                 plan->multi_stack() ? fmt::format("t {} tile {} z = {:.2f} um", d.data("time_point", 0u), d.data("tile", 0u), d.data("z_um", 0.0))
                                     : fmt::format("z = {:.2f} um", d.data("z_um", 0.0)));
      if (d.frames && !(*processing)->feed_slice(d.data("slice", 0u), d.frames)) engine.abort();
    }
  }, acquisition::RunOptions{o.resume});
  interrupt.reset();
  if (!summary) {
    (void)(*processing)->conclude(false);
    return report(summary.error());
  }
  bar.finish();
  auto results = (*processing)->conclude(summary->state == acquisition::RunState::done);
  if (o.json) {
    nlohmann::json j = summary->report;
    if (results) j["processing"] = {{"steps", step_names(plan->processing)}, {"results", *results}};
    fmt::print("{}\n", j.dump(2));
  } else {
    for (const auto& w : summary->warnings) fmt::print(stderr, "lithoscan: warning: {}\n", w);
    const auto& d = summary->report["derived"];
    fmt::print("Run {} {}: {} of {} slices stored in {:.1f} s\n", summary->run_id, acquisition::run_state_name(summary->state),
               summary->stored, summary->planned, summary->wall_s);
    fmt::print("  voxel size {:.4f} x {:.4f} x {:g} um, {} channels ({}), {}x{} {}\n",
               d["voxel_size_um"][0].get<double>(), d["voxel_size_um"][1].get<double>(), d["voxel_size_um"][2].get<double>(),
               plan->settings.channels.size(), fmt::join(summary->report["settings"]["channels"].get<std::vector<std::string>>(), ", "),
               plan->settings.format_x, plan->settings.format_y,
               summary->report["settings"]["bit_depth"].get<int>() > 8 ? "uint16" : "uint8");
    print_files(summary->files);
  }
  if (int rc = report_processing(results, summary->folder, !o.json, summary->error.has_value()); rc != kExitOk) return rc;
  if (summary->error) {
    fmt::print(stderr, "lithoscan: run {}: {}\n", acquisition::run_state_name(summary->state), summary->error->message);
    if (summary->stored > 0) {
      fmt::print(stderr, "lithoscan: the {} slices stored before that are intact in {}\n", summary->stored,
                 (summary->folder / (plan->multi_stack() ? "tiles" : "stack.ome.tif")).string());
    }
    if (summary->state == acquisition::RunState::interrupted) {
      fmt::print(stderr, "lithoscan: continue it with: lithoscan acquire {} --out {} --resume\n",
                 o.instrument.profile.empty() ? std::string("--sim") : "--profile " + o.instrument.profile, o.out);
    }
    return summary->state == acquisition::RunState::aborted || summary->state == acquisition::RunState::interrupted ? 130 : kExitFailure;
  }
  return kExitOk;
}

const RegisterCommand registered_acquire([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<AcquireOptions>();
  auto* cmd = app.add_subcommand("acquire", "Acquire a z-stack into an OME-TIFF run folder");
  o->cmd = cmd;
  o->instrument.add_to(*cmd);
  cmd->add_option("--plan", o->plan_file, "Plan file (YAML); flags given as well override its values");
  cmd->add_option("--out", o->out, "Run folder to create (must not exist or be empty; with --resume: the run to continue)")->required();
  cmd->add_option("--objective", o->objective, "Objective: 10x, 20x or 40x")->capture_default_str();
  cmd->add_option("--laser", o->laser_nm, "Laser line in nm (405, 458, 475, 488, 514, 543, 561, 633)")->capture_default_str();
  cmd->add_option("--format", o->format, "Format: 512, 1024, 2048 or WxH")->capture_default_str();
  cmd->add_option("--scan-hz", o->scan_hz, "Line frequency: 100, 200 or 400 Hz")->capture_default_str();
  cmd->add_option("--zoom", o->zoom, "Scan zoom (1 to 32)")->capture_default_str();
  cmd->add_flag("--bidirectional", o->bidirectional, "Bidirectional scanning");
  cmd->add_option("--bit-depth", o->bit_depth, "8, 12 or 16 bit")->capture_default_str();
  cmd->add_option("--power", o->power, "Laser power in % (0 to 100)")->capture_default_str();
  cmd->add_option("--z-start", o->z_start, "Focus position of the first slice (um)")->capture_default_str();
  cmd->add_option("--z-step", o->z_step, "Distance between slices (um)")->capture_default_str();
  auto* slices = cmd->add_option("--slices", o->slices, "Number of slices")->capture_default_str();
  cmd->add_option("--z-end", o->z_end, "Focus position of the last slice (instead of --slices)")->excludes(slices);
  cmd->add_option("--channels", o->channels, "Detector channels, comma separated")->capture_default_str();
  cmd->add_option("--time-scale", o->time_scale, "Simulators: 1 = real timing, 0 = as fast as possible");
  cmd->add_flag("--quiet", o->quiet, "No progress bar");
  cmd->add_flag("--json", o->json, "Print run.json to stdout at the end");
  cmd->add_flag("--resume", o->resume, "Continue the stopped run in --out from its next slice (its plan from run.json unless --plan)");
  cmd->callback([o, &exit_code] {
    if (!o->instrument.sim && o->instrument.profile.empty()) {
      throw CLI::RequiredError("--profile or --sim");
    }
    exit_code = run_acquire(*o);
  });
});

}  // namespace
}  // namespace lithoscan::cli
