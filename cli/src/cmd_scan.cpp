// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan scan: runs a laser-scan plan (the profile's `scan:` map, a --plan file, flags on top) on the
// profile's laser scanner and stores it in --out: every sector durable as it arrives, then scan.ply and,
// from a simulator, truth.ply and the scene's design.yaml. Ctrl-C stops after the current sector.
#include <atomic>
#include <csignal>
#include <sstream>
#include <thread>

#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/acquisition/laser_scan.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "scan_processing.hpp"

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
  bool quiet = false, json = false;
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
  // The plan may name the processing this command runs live (`processing: [tunnel]` with
  // `tunnel: {design: FILE}`, relative to the profile's folder as in lithoscand); --tunnel overrides it.
  const acquisition::PlanLimits limits{{"tunnel"}};
  const std::filesystem::path plan_base = std::filesystem::path(o.profile).parent_path();
  if (!o.plan_file.empty()) {
    auto p = acquisition::load_laser_scan_plan(o.plan_file, limits);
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
  acquisition::LaserScanEngine engine(*scanner, eo);
  if (auto v = engine.validate(plan); !v) return report(v.error());

  // Live processing: every stored sector goes to the tunnel consumer on its own thread.
  std::string design = o.tunnel_design;
  if (design.empty() && !plan.tunnel_design.empty()) {
    const std::filesystem::path d(plan.tunnel_design);
    design = (d.is_absolute() ? d : plan_base / d).string();
  }
  std::unique_ptr<LiveTunnel> live;
  if (!design.empty()) {
    auto l = LiveTunnel::open(design, std::filesystem::path(o.out) / "tunnel", !o.quiet && !o.json);
    if (!l) return report(l.error());
    live = std::move(*l);
  }

  std::optional<InterruptWatcher> interrupt(std::in_place, [&engine] { engine.abort(); });
  const auto stations = plan.stations.size();
  bool sized = false;
  ProgressBar sized_bar("scan", 1, false);
  auto summary = engine.run(plan, o.out, [&](const acquisition::RunDocument& d) {
    if (d.kind != acquisition::DocumentKind::event) return;
    if (!sized) {
      sized_bar = ProgressBar("scan", stations * d.body.value("sectors_total", 1u), !o.quiet && !o.json);
      sized = true;
    }
    sized_bar.update(d.body.value("sectors_stored", 0u), fmt::format("{} points", d.body.value("points_stored", 0ull)));
    if (live && d.sector) live->push(d.sector);
  });
  interrupt.reset();
  if (!summary) return report(summary.error());
  if (sized) sized_bar.finish();
  std::optional<Error> live_error;
  nlohmann::json live_report;
  if (live) {
    auto r = live->finish();
    if (!r) live_error = r.error();
    else live_report = *r;
  }
  if (o.json) {
    nlohmann::json j = summary->report;
    if (live && !live_error) j["tunnel"] = live_report;
    fmt::print("{}\n", j.dump(2));
  } else {
    for (const auto& w : summary->warnings) fmt::print(stderr, "lithoscan: warning: {}\n", w);
    fmt::print("Scan {} {}: {} stations, {} sectors, {} points ({} returns dropped) in {:.1f} s\n", summary->run_id,
               acquisition::run_state_name(summary->state), summary->stations_done, summary->sectors_stored, summary->points_stored,
               summary->dropped_returns, summary->wall_s);
    print_files(summary->files);
    fmt::print("  {}/sectors/ ({} files)\n", o.out, summary->sectors_stored);
    if (live && !live_error) fmt::print("  {}/tunnel/ (deviation map, mesh, sections, report)\n", o.out);
  }
  if (live_error) return report(live_error->with_context("tunnel processing"));
  if (summary->error) {
    fmt::print(stderr, "lithoscan: scan {}: {}\n", acquisition::run_state_name(summary->state), summary->error->message);
    if (summary->sectors_stored > 0) {
      fmt::print(stderr, "lithoscan: the {} sectors stored before that are intact in {}\n", summary->sectors_stored,
                 (summary->folder / "sectors").string());
    }
    return summary->state == acquisition::RunState::aborted ? 130 : kExitFailure;
  }
  return kExitOk;
}

const RegisterCommand registered([](CLI::App& app, int& exit_code) {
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
  cmd->add_option("--tunnel", o->tunnel_design, "Process the sectors live against this tunnel design; outputs in OUT/tunnel");
  cmd->add_flag("--quiet", o->quiet, "No progress bar");
  cmd->add_flag("--json", o->json, "Print run.json to stdout at the end");
  cmd->callback([o, &exit_code] { exit_code = run_scan(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
