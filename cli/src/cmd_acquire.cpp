// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan acquire: runs a z-stack plan (from --plan, from flags, or a plan with flags on top) on an
// instrument and stores it in --out. Ctrl-C stops after the current slice; what was stored stays.
#include <atomic>
#include <csignal>
#include <sstream>
#include <thread>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "common.hpp"
#include "lithoscan/acquisition/engine.hpp"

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
  if (!o.plan_file.empty()) {
    auto p = acquisition::load_zstack_plan(o.plan_file);
    if (!p) return fail(p.error());
    plan = *p;
  } else {
    plan.settings.channels = split(o.channels);
  }
  const bool fresh = o.plan_file.empty();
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
  acquisition::AcquisitionEngine engine(*inst->microscope, eo);
  // Validate before printing anything about the run: a bad setting exits 2 with one message.
  auto valid = engine.validate(*plan);
  if (!valid) return report(valid.error());

  ProgressBar bar("acquire", plan->slices, !o.quiet && !o.json);
  std::optional<InterruptWatcher> interrupt(std::in_place, [&engine] { engine.abort(); });
  auto summary = engine.run(*plan, o.out, [&](const acquisition::RunDocument& d) {
    if (d.kind == acquisition::DocumentKind::event) {
      bar.update(d.body.value("slices_stored", 0u), fmt::format("z = {:.2f} um", d.body.value("z_um", 0.0)));
    }
  });
  interrupt.reset();
  if (!summary) return report(summary.error());
  bar.finish();
  if (o.json) {
    fmt::print("{}\n", summary->report.dump(2));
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
  if (summary->error) {
    fmt::print(stderr, "lithoscan: run {}: {}\n", acquisition::run_state_name(summary->state), summary->error->message);
    if (summary->stored > 0) {
      fmt::print(stderr, "lithoscan: the {} slices stored before that are intact in {}\n", summary->stored,
                 (summary->folder / "stack.ome.tif").string());
    }
    return summary->state == acquisition::RunState::aborted ? 130 : kExitFailure;
  }
  return kExitOk;
}

const RegisterCommand registered([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<AcquireOptions>();
  auto* cmd = app.add_subcommand("acquire", "Acquire a z-stack into an OME-TIFF run folder");
  o->cmd = cmd;
  o->instrument.add_to(*cmd);
  cmd->add_option("--plan", o->plan_file, "Plan file (YAML); flags given as well override its values");
  cmd->add_option("--out", o->out, "Run folder to create (must not exist or be empty)")->required();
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
  cmd->callback([o, &exit_code] {
    if (!o->instrument.sim && o->instrument.profile.empty()) {
      throw CLI::RequiredError("--profile or --sim");
    }
    exit_code = run_acquire(*o);
  });
});

}  // namespace
}  // namespace lithoscan::cli
