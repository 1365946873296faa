// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan simulate-stations --profile PROFILE --out DIR: multi-station scans of the profile's simulated
// tunnel (backends: sim-laser-scanner: scene, seed) for registration (issue 22): N stations along the
// design axis, each in its own frame, rough poses with an injected error; writes scans.e57 (every scan
// with its rough pose), stations/<name>.ply and .las, rough_poses.csv and truth/poses.csv
// (simulators/laser_scanner/include/.../stations.hpp). `--scene FILE` takes a file whose root is the
// scene map instead of a profile; `--preset constrained|overbreak|smooth` a built-in one.
#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/simulators/laser_scanner/stations.hpp"

namespace lithoscan::cli {
namespace {

struct SimulateStationsOptions {
  std::string profile, scene, preset, out;
  sim::StationSetParams p;
  std::int64_t seed = -1;
  bool quiet = false;
};

int run_simulate_stations(SimulateStationsOptions& o) {
  const auto started = std::chrono::steady_clock::now();
  const int sources = static_cast<int>(!o.profile.empty()) + static_cast<int>(!o.scene.empty()) + static_cast<int>(!o.preset.empty());
  if (sources != 1) {
    return report(Error{Errc::invalid_argument, "simulate-stations: give one of --profile PROFILE, --scene SCENE.yaml, --preset NAME"});
  }
  Result<ConfigNode> root = ConfigNode{};
  if (!o.preset.empty()) {
    auto preset = sim::parse_station_scene_preset(o.preset);
    if (!preset) return report(preset.error());
    root = parse_config(sim::station_scene_yaml(*preset), "--preset " + o.preset);
  } else {
    root = load_config_file(o.profile.empty() ? o.scene : o.profile);
  }
  if (!root) return report(Error{Errc::invalid_argument, root.error().message});
  ConfigNode scene_node = *root;
  std::uint64_t seed = 1;
  if (!o.profile.empty()) {
    auto backends = root->child("backends");
    if (!backends) return report(Error{Errc::invalid_argument, backends.error().message});
    auto section = backends->child("sim-laser-scanner");
    if (!section) return report(Error{Errc::invalid_argument, section.error().message});
    auto s = section->get_or<std::int64_t>("seed", 1);
    if (!s) return report(Error{Errc::invalid_argument, s.error().message});
    seed = static_cast<std::uint64_t>(*s);
    auto sn = section->child("scene");
    if (!sn) return report(Error{Errc::invalid_argument, sn.error().message});
    scene_node = *sn;
  }
  if (o.seed >= 0) seed = static_cast<std::uint64_t>(o.seed);
  auto type = scene_node.get_or<std::string>("type", "tunnel");
  if (!type || *type != "tunnel") {
    return report(Error{Errc::invalid_argument, fmt::format("{}: simulate-stations needs a tunnel scene (type: tunnel)", scene_node.where())});
  }
  auto params = sim::parse_tunnel_scene(scene_node, seed);
  if (!params) return report(Error{Errc::invalid_argument, params.error().message});
  const sim::TunnelScene scene(std::move(*params));
  o.p.seed = seed;
  auto scans = sim::simulate_stations(scene, o.p);
  if (!scans) return report(scans.error());
  auto files = sim::write_station_set(o.out, *scans, scene);
  if (!files) return report(files.error());
  if (!o.quiet) {
    std::size_t points = 0;
    for (const auto& s : *scans) points += s.cloud.size();
    fmt::print("{} stations, {} points, pose errors {} m and {} deg injected, in {:.1f} s\n", scans->size(), points, o.p.pose_error_m,
               o.p.pose_error_deg, seconds_since(started));
    print_files(*files);
  }
  return kExitOk;
}

const RegisterCommand registered_simulate_stations([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<SimulateStationsOptions>();
  auto* cmd = app.add_subcommand("simulate-stations", "Simulate a multi-station survey of a tunnel with rough poses and the true ones");
  cmd->add_option("--profile", o->profile, "Profile with a sim-laser-scanner tunnel scene (e.g. config/sim-tunnel.yaml)");
  cmd->add_option("--scene", o->scene, "Instead of --profile: a YAML file whose root is the scene map (type: tunnel, ...)");
  cmd->add_option("--preset", o->preset, "Instead of --profile: a built-in scene, constrained, overbreak or smooth (docs/processing-register.md)");
  cmd->add_option("--out", o->out, "Output folder: scans.e57, stations/, rough_poses.csv, truth/")->required();
  cmd->add_option("--stations", o->p.stations, "Number of stations (default 3)")->check(CLI::Range(1, 200));
  cmd->add_option("--first-chainage", o->p.first_chainage_m, "Chainage of the first station, m (default 8)");
  cmd->add_option("--spacing", o->p.spacing_m, "Distance between stations along the axis, m (default 8)")->check(CLI::PositiveNumber);
  cmd->add_option("--height", o->p.height_m, "Scanner height above the floor, m (default 1.5)");
  cmd->add_option("--pose-error", o->p.pose_error_m, "Injected translation error of the rough poses, m (default 0.2)")->check(CLI::NonNegativeNumber);
  cmd->add_option("--pose-error-deg", o->p.pose_error_deg, "Injected rotation error of the rough poses, deg (default 2)")->check(CLI::Range(0.0, 89.0));
  cmd->add_option("--h-step", o->p.sweep.h_step_deg, "Horizontal angular step, deg (default 0.4)");
  cmd->add_option("--v-step", o->p.sweep.v_step_deg, "Vertical angular step, deg (default 0.4)");
  cmd->add_option("--noise", o->p.sweep.range_noise_m, "Range noise (1 sigma), m (default 0.002)")->check(CLI::NonNegativeNumber);
  cmd->add_option("--max-range", o->p.sweep.max_range_m, "Longest range with a return, m (default 40)")->check(CLI::PositiveNumber);
  cmd->add_option("--seed", o->seed, "Seed of the scene and the errors (default: the profile's)");
  cmd->add_flag("--quiet", o->quiet, "Print nothing on success");
  cmd->callback([o, &exit_code] { exit_code = run_simulate_stations(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
