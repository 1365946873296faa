// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan register SCAN... --out DIR: refines the rough poses of several laser-scan stations (issue
// 22): the scans are PLY, PCD, XYZ, LAS/LAZ files (points in each station's own frame) or E57 files
// (every scan with its pose; one E57 may hold them all); rough poses from the E57 poses or from
// --poses poses.csv (name,tx,ty,tz,qw,qx,qy,qz, a scan found by its name: the E57 scan name or the file
// name without extension). Writes poses.csv, report.json (per pair residuals, the directions the
// geometry cannot fix), registered.ply and registered.e57. --truth poses.csv adds each scan's error
// against true poses (relative to the first scan) to report.json. docs/processing-register.md.
#include <chrono>
#include <cmath>
#include <map>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "common.hpp"
#include "lithoscan/core/clock.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/station_poses.hpp"
#include "lithoscan/processing/register.hpp"

namespace lithoscan::cli {
namespace {

namespace fs = std::filesystem;
namespace reg = processing::registration;

struct RegisterCliOptions {
  std::vector<std::string> scans;
  std::string out, poses, truth;
  reg::RegisterOptions reg;
  bool no_e57 = false, quiet = false;
};

struct LoadedScan {
  std::string name, file;
  PointCloud cloud;  // local frame
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  bool has_pose = false;
};

Error register_bad(std::string message) { return Error{Errc::invalid_argument, std::move(message)}; }

std::string lower_extension(const fs::path& p) {
  std::string e = p.extension().string();
  for (auto& ch : e) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return e;
}

Result<std::vector<LoadedScan>> load_scans(const std::vector<std::string>& files) {
  std::vector<LoadedScan> out;
  for (const auto& file : files) {
    std::error_code ec;
    if (!fs::is_regular_file(file, ec)) return std::unexpected(register_bad(fmt::format("{}: no such file", file)));
    if (lower_extension(file) == ".e57") {
      auto reader = formats::E57Reader::open(file);
      if (!reader) return std::unexpected(Error{Errc::invalid_argument, reader.error().message});
      const auto& scans = reader->scans();
      if (scans.empty()) return std::unexpected(register_bad(fmt::format("{}: the E57 file holds no scan", file)));
      for (std::size_t i = 0; i < scans.size(); ++i) {
        LoadedScan s;
        s.file = file;
        s.name = !scans[i].name.empty() ? scans[i].name : fmt::format("{}#{}", fs::path(file).stem().string(), i);
        auto r = reader->read_scan(i, s.cloud);
        if (!r) return std::unexpected(Error{Errc::invalid_argument, r.error().message});
        s.has_pose = scans[i].has_pose;
        s.pose = Eigen::Isometry3d::Identity();
        s.pose.linear() = scans[i].rotation.normalized().toRotationMatrix();
        s.pose.translation() = scans[i].translation;
        // read_scan applied the pose: back to the scanner's frame.
        const Eigen::Isometry3d inv = s.pose.inverse();
        for (auto& p : s.cloud.points) p = inv * p;
        for (auto& nrm : s.cloud.normals) nrm = (inv.linear() * nrm.cast<double>()).cast<float>();
        out.push_back(std::move(s));
      }
      continue;
    }
    auto c = formats::read_point_cloud(file);
    if (!c) return std::unexpected(Error{Errc::invalid_argument, c.error().message});
    LoadedScan s;
    s.file = file;
    s.name = fs::path(file).stem().string();
    s.cloud = std::move(c->cloud);
    out.push_back(std::move(s));
  }
  std::map<std::string, int> seen;
  for (const auto& s : out) {
    if (++seen[s.name] > 1) return std::unexpected(register_bad(fmt::format("two scans are named '{}' ({}): names must be unique", s.name, s.file)));
  }
  return out;
}

int run_register(RegisterCliOptions& o) {
  const auto started = std::chrono::steady_clock::now();
  auto loaded = load_scans(o.scans);
  if (!loaded) return report(loaded.error());
  auto& scans = *loaded;
  if (scans.size() < 2) {
    return report(register_bad(fmt::format("{}: {} scan given; registration needs at least two (several files, or one E57 with several scans)",
                                           o.scans.front(), scans.size())));
  }
  if (!o.poses.empty()) {
    auto poses = read_station_poses(o.poses);
    if (!poses) return report(Error{Errc::invalid_argument, poses.error().message});
    std::map<std::string, Eigen::Isometry3d> by_name;
    for (const auto& p : *poses) by_name[p.name] = p.pose;
    for (auto& s : scans) {
      auto it = by_name.find(s.name);
      if (it == by_name.end()) return report(register_bad(fmt::format("{}: no pose for scan '{}' ({})", o.poses, s.name, s.file)));
      s.pose = it->second;
      s.has_pose = true;
    }
  }
  std::vector<std::string> names;
  std::vector<PointCloud> clouds;
  std::vector<reg::ScanInput> inputs;
  for (auto& s : scans) {
    names.push_back(s.name);
    clouds.push_back(std::move(s.cloud));
  }
  for (std::size_t i = 0; i < scans.size(); ++i) inputs.push_back({names[i], clouds[i].points, scans[i].pose});
  const double read_seconds = seconds_since(started);
  auto r = reg::register_scans(inputs, o.reg);
  if (!r) return report(r.error());
  nlohmann::json extra;
  extra["inputs"] = o.scans;
  extra["read_seconds"] = read_seconds;
  if (!o.truth.empty()) {
    auto truth = read_station_poses(o.truth);
    if (!truth) return report(Error{Errc::invalid_argument, truth.error().message});
    std::map<std::string, Eigen::Isometry3d> by_name;
    for (const auto& p : *truth) by_name[p.name] = p.pose;
    nlohmann::json errs = nlohmann::json::array();
    double max_t = 0, max_r = 0;
    const auto t0 = by_name.find(names[0]);
    if (t0 == by_name.end()) return report(register_bad(fmt::format("{}: no true pose for scan '{}'", o.truth, names[0])));
    for (std::size_t i = 0; i < names.size(); ++i) {
      auto it = by_name.find(names[i]);
      if (it == by_name.end()) return report(register_bad(fmt::format("{}: no true pose for scan '{}'", o.truth, names[i])));
      // Relative to the first scan: the registration fixes it at its given pose.
      const auto est = r->poses[0].inverse() * r->poses[i];
      const auto tru = t0->second.inverse() * it->second;
      const auto rough = scans[0].pose.inverse() * scans[i].pose;
      const auto d = pose_difference(est, tru);
      const auto d0 = pose_difference(rough, tru);
      max_t = std::max(max_t, d.translation_m);
      max_r = std::max(max_r, d.rotation_deg);
      errs.push_back({{"name", names[i]},
                      {"translation_error_m", d.translation_m},
                      {"rotation_error_deg", d.rotation_deg},
                      {"initial_translation_error_m", d0.translation_m},
                      {"initial_rotation_error_deg", d0.rotation_deg}});
    }
    extra["truth"] = {{"file", o.truth}, {"scans", errs}, {"max_translation_error_m", max_t}, {"max_rotation_error_deg", max_r}};
  }
  extra["total_seconds"] = seconds_since(started);
  auto files = reg::write_outputs(o.out, names, clouds, *r, !o.no_e57, extra);
  if (!files) return report(files.error());
  if (!o.quiet) {
    fmt::print("{} scans, {} pairs, rms {:.4f} m in {:.1f} s\n", names.size(), r->pairs.size(), r->rms_m, seconds_since(started));
    for (const auto& p : r->pairs) {
      fmt::print("  {} - {}: overlap {:.0f} %, inliers {:.0f} %, rms {:.4f} m\n", names[p.a], names[p.b], 100 * p.overlap, 100 * p.inlier_fraction,
                 p.rms_m);
      for (const auto& d : p.unconstrained) fmt::print("    {}\n", d.describe());
    }
    if (extra.contains("truth")) {
      fmt::print("against {}: max error {:.4f} m, {:.4f} deg\n", o.truth, extra["truth"]["max_translation_error_m"].get<double>(),
                 extra["truth"]["max_rotation_error_deg"].get<double>());
    }
    print_files(*files);
  }
  return kExitOk;
}

const RegisterCommand registered_register([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<RegisterCliOptions>();
  auto* cmd = app.add_subcommand("register", "Register the scans of several stations: pairwise ICP on the overlaps, a global fit of the poses");
  cmd->add_option("scans", o->scans, "Scans: PLY/PCD/XYZ/LAS/LAZ (each in its station's frame) or E57 (every scan with its pose)")->required();
  cmd->add_option("--out", o->out, "Output folder: poses.csv, report.json, registered.ply, registered.e57")->required();
  cmd->add_option("--poses", o->poses, "Rough poses instead of the E57 poses: CSV name,tx,ty,tz,qw,qx,qy,qz");
  cmd->add_option("--truth", o->truth, "True poses (CSV as --poses): each scan's error, relative to the first, in report.json");
  cmd->add_option("--voxel", o->reg.voxel_m, "Voxel of the reduced clouds, m (default 0.08)")->check(CLI::Range(0.005, 5.0));
  cmd->add_option("--max-distance", o->reg.max_distance_m, "Correspondence distance of the first ICP iteration, m: the rough poses' error (default 1)")
      ->check(CLI::Range(0.01, 50.0));
  cmd->add_option("--min-overlap", o->reg.min_overlap, "Smallest overlap fraction that makes two scans a pair (default 0.05)")->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--degenerate-ratio", o->reg.degenerate_ratio,
                  "A direction whose J^T J eigenvalue is below this fraction of the largest is reported unconstrained (default 0.001)")
      ->check(CLI::Range(0.0, 0.5));
  cmd->add_flag("--no-e57", o->no_e57, "Do not write registered.e57");
  cmd->add_flag("--quiet", o->quiet, "Print nothing on success");
  cmd->callback([o, &exit_code] { exit_code = run_register(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
