// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan scan: runs a laser-scan plan (the profile's `scan:` map, a --plan file, flags on top) on the
// profile's laser scanner and stores it in --out: every sector durable as it arrives, then scan.ply and,
// from a simulator, truth.ply and the scene's design.yaml. The plan's processing steps (or --tunnel)
// run on the sectors as they are stored, into OUT/results/<step>/ as in lithoscand. Ctrl-C stops after
// the current sector; `--resume` continues the run folder (its plan from run.json).
#include <atomic>
#include <csignal>
#include <sstream>
#include <thread>

#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/acquisition/laser_scan.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/runner/stored_run.hpp"
#include "run_processing.hpp"

namespace lithoscan::cli {
namespace {

struct ScanOptions {
  std::string profile;
  std::string plan_file;
  std::string out;
  std::string device;
  std::vector<std::string> stations;
  double h_step = 0, v_step = 0, noise = 0, time_scale = 0;
  std::string tunnel_design;
  bool quiet = false, json = false, resume = false;
  CLI::App* cmd = nullptr;
  [[nodiscard]] bool given(const char* flag) const { return cmd->count(flag) > 0; }
};

Result<acquisition::ScanStation> parse_station(const std::string& text) {
  std::vector<double> v;
  std::stringstream s(text);
  std::string item;
  while (std::getline(s, item, ',')) {
    char* end = nullptr;
    const double x = std::strtod(item.c_str(), &end);
    if (end == item.c_str() || *end != '\0' || !std::isfinite(x)) {
      return fail(Errc::invalid_argument, "--station {}: '{}' is not a number (expected x,y,z or x,y,z,heading_deg)", text, item);
    }
    v.push_back(x);
  }
  if (v.size() != 3 && v.size() != 4) return fail(Errc::invalid_argument, "--station {}: expected x,y,z or x,y,z,heading_deg", text);
  acquisition::ScanStation st;
  st.position = Eigen::Vector3d(v[0], v[1], v[2]);
  st.heading_deg = v.size() == 4 ? v[3] : 0.0;
  st.location = "--station " + text;
  return st;
}

void set_setting(acquisition::LaserScanPlan& plan, const std::string& key, double value, const std::string& flag) {
  std::erase_if(plan.settings, [&](const auto& kv) { return kv.first == key; });
  plan.settings.emplace_back(key, fmt::format("{}", value));
  plan.locations[key] = flag;
}

int run_scan(const ScanOptions& o) {
  auto profile = load_config_file(o.profile);
  if (!profile) return report(profile.error());
  acquisition::LaserScanPlan plan;
  // The plan may name the processing this command runs live (`processing: [{tunnel: {design: FILE}}]`,
  // a relative file being relative to the profile's folder, as in lithoscand); --tunnel adds or
  // overrides the tunnel step's design.
  acquisition::PlanLimits limits;
  limits.processing = step_registry().names();
  const std::filesystem::path plan_base = std::filesystem::absolute(o.profile).parent_path();
  if (!o.plan_file.empty()) {
    auto p = acquisition::load_laser_scan_plan(o.plan_file, limits);
    if (!p) return report(p.error());
    plan = *p;
  } else if (o.resume) {
    auto node = resumed_plan(o.out);
    if (!node) return report(node.error());
    auto p = acquisition::parse_laser_scan_plan(*node, limits);
    if (!p) return report(p.error());
    plan = *p;
  } else if (auto node = profile->optional_child("scan")) {
    auto p = acquisition::parse_laser_scan_plan(*node, limits);
    if (!p) return report(p.error());
    plan = *p;
  } else if (o.stations.empty()) {
    return report(Error{Errc::invalid_argument, fmt::format("{}: no scan plan: the profile has no 'scan:' map; give --plan FILE or --station x,y,z", o.profile)});
  }
  if (!o.stations.empty()) {
    plan.stations.clear();
    for (const auto& s : o.stations) {
      auto st = parse_station(s);
      if (!st) return report(st.error());
      plan.stations.push_back(*st);
    }
  }
  if (o.given("--h-step")) set_setting(plan, "h_step_deg", o.h_step, "--h-step");
  if (o.given("--v-step")) set_setting(plan, "v_step_deg", o.v_step, "--v-step");
  if (o.given("--noise")) set_setting(plan, "range_noise_m", o.noise, "--noise");
  if (o.given("--time-scale")) {
    plan.time_scale = o.time_scale;
    plan.locations["time_scale"] = "--time-scale";
  }
  if (plan.source.empty()) plan.source = o.profile;

  auto inst = acquisition::open_instrument(*profile, backends::builtin_registry());
  if (!inst) return report(inst.error());
  auto found = acquisition::find_laser_scanner(*inst, o.device);
  if (!found) return report(found.error());
  hal::LaserScanner* scanner = *found;
  acquisition::ScanEngineOptions eo;
  eo.profile_name = inst->name;
  if (o.resume) eo.run_id = resumed_run_id(o.out);
  acquisition::LaserScanEngine engine(*scanner, eo);
  if (auto v = engine.validate(plan); !v) return report(v.error());
  if (!o.tunnel_design.empty()) {
    auto step = std::find_if(plan.processing.begin(), plan.processing.end(), [](const StepSpec& s) { return s.name == "tunnel"; });
    if (step == plan.processing.end()) step = plan.processing.insert(plan.processing.end(), StepSpec{"tunnel", {}, "--tunnel"});
    step->set("design", std::filesystem::absolute(o.tunnel_design).string());
  }
  if (!o.quiet && !o.json) {
    for (const auto& w : plan.warnings) fmt::print(stderr, "lithoscan: warning: {}\n", w);
  }

  // Live processing: every stored sector goes to the plan's steps on the pipeline's thread.
  processing::StepContext context;
  context.kind = "laser_scan";
  context.run_dir = std::filesystem::absolute(o.out);
  context.base_dir = plan_base;
  auto processing = RunProcessing::bind(plan.processing, context, !o.json);
  if (!processing) return report(processing.error());
  step_registry().absolute_files(plan.processing, plan_base);  // run.json's plan then finds them from anywhere

  std::optional<InterruptWatcher> interrupt(std::in_place, [&engine] { engine.interrupt(); });
  const auto stations = plan.stations.size();
  bool sized = false;
  ProgressBar sized_bar("scan", 1, false);
  auto summary = engine.run(plan, o.out, [&](const acquisition::RunDocument& d) {
    if (d.kind == acquisition::DocumentKind::start || d.kind == acquisition::DocumentKind::resume) {
      const auto first = d.body.value("first_sector", 0u);
      if (first > 0 && !(*processing)->refeed(first, 0.0, 0.0)) engine.abort();
      return;
    }
    if (d.kind != acquisition::DocumentKind::event) return;
    if (!sized) {
      sized_bar = ProgressBar("scan", stations * d.data("sectors_total", 1u), !o.quiet && !o.json);
      sized = true;
    }
    sized_bar.update(d.data("sectors_stored", 0u), fmt::format("{} points", d.data("points_stored", 0ull)));
    const std::uint32_t stored = d.data("sectors_stored", 1u);
    if (d.sector && !(*processing)->feed_sector(stored == 0 ? 0 : stored - 1, d.sector)) engine.abort();
  }, acquisition::RunOptions{o.resume});
  interrupt.reset();
  if (!summary) {
    (void)(*processing)->conclude(false);
    return report(summary.error());
  }
  if (sized) sized_bar.finish();
  auto results = (*processing)->conclude(summary->state == acquisition::RunState::done);
  if (o.json) {
    nlohmann::json j = summary->report;
    if (results) j["processing"] = {{"steps", step_names(plan.processing)}, {"results", *results}};
    fmt::print("{}\n", j.dump(2));
  } else {
    for (const auto& w : summary->warnings) fmt::print(stderr, "lithoscan: warning: {}\n", w);
    fmt::print("Scan {} {}: {} stations, {} sectors, {} points ({} returns dropped) in {:.1f} s\n", summary->run_id,
               acquisition::run_state_name(summary->state), summary->stations_done, summary->sectors_stored, summary->points_stored,
               summary->dropped_returns, summary->wall_s);
    print_files(summary->files);
    fmt::print("  {}/sectors/ ({} files)\n", o.out, summary->sectors_stored);
  }
  if (int rc = report_processing(results, summary->folder, !o.json, summary->error.has_value()); rc != kExitOk) return rc;
  if (summary->error) {
    fmt::print(stderr, "lithoscan: scan {}: {}\n", acquisition::run_state_name(summary->state), summary->error->message);
    if (summary->sectors_stored > 0) {
      fmt::print(stderr, "lithoscan: the {} sectors stored before that are intact in {}\n", summary->sectors_stored,
                 (summary->folder / "sectors").string());
    }
    if (summary->state == acquisition::RunState::interrupted) {
      fmt::print(stderr, "lithoscan: continue it with: lithoscan scan --profile {} --out {} --resume\n", o.profile, o.out);
    }
    return summary->state == acquisition::RunState::aborted || summary->state == acquisition::RunState::interrupted ? 130 : kExitFailure;
  }
  return kExitOk;
}

const RegisterCommand registered_scan([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<ScanOptions>();
  auto* cmd = app.add_subcommand("scan", "Run a laser scan (stations x sectors) into a run folder of PLY files");
  o->cmd = cmd;
  cmd->add_option("--profile", o->profile, "Instrument profile with a laser scanner, e.g. config/sim-tunnel.yaml")->required();
  cmd->add_option("--plan", o->plan_file, "Laser-scan plan (YAML); default: the profile's scan: map");
  cmd->add_option("--out", o->out, "Run folder to create (must not exist or be empty)")->required();
  cmd->add_option("--device", o->device, "Scanner to use when the profile has several");
  cmd->add_option("--station", o->stations, "Station x,y,z[,heading_deg] in the project frame (repeat for several; replaces the plan's)");
  cmd->add_option("--h-step", o->h_step, "Horizontal angular step (deg)");
  cmd->add_option("--v-step", o->v_step, "Vertical angular step (deg)");
  cmd->add_option("--noise", o->noise, "Range noise, 1 sigma (m)");
  cmd->add_option("--time-scale", o->time_scale, "Simulators: 1 = real timing, 0 = as fast as possible");
  cmd->add_option("--tunnel", o->tunnel_design, "Process the sectors live against this tunnel design (the tunnel step); outputs in OUT/results/tunnel");
  cmd->add_flag("--resume", o->resume, "Continue the stopped scan in --out (its plan from run.json unless --plan)");
  cmd->add_flag("--quiet", o->quiet, "No progress bar");
  cmd->add_flag("--json", o->json, "Print run.json to stdout at the end");
  cmd->callback([o, &exit_code] { exit_code = run_scan(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
