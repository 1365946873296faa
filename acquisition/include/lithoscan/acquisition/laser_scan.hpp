// SPDX-License-Identifier: GPL-3.0-or-later
// Laser scans: LaserScanPlan (stations and scanner settings, from YAML: a plan file or the `scan:` map of
// a scanner profile) and LaserScanEngine, which runs a plan on a hal::LaserScanner into a run folder in
// the style of the z-stack AcquisitionEngine (engine.hpp): validate everything first, one writer thread,
// every sector durable before it is announced, the same document stream.
//
//   kind: laser_scan
//   name: heading 3, round 12
//   settings: {h_step_deg: 0.2, v_step_deg: 0.2, range_noise_m: 0.003}   # any scanner property
//   stations:
//     - {x: 19.29, y: -4.16, z: 54.95, heading_deg: 67.5}
//   time_scale: 0                                                        # simulators only
//   processing: [{tunnel: {design: designs/example-circular.yaml}}]   # steps on the sectors, with parameters
//   resume: true                         # lithoscand: continue after a crash from the next sector
//
// Threads: run() scans on the caller's thread (next_sector) and starts one writer thread; sectors pass
// between them through a BoundedQueue (back-pressure; a wait longer than queue_timeout fails the run,
// nothing is dropped). `event` documents come from the writer thread; abort(), interrupt(), pause(),
// resume(), state() and progress() from any thread (the same RunControl as the z-stack engine).
//
// Pause: a scanner cannot hold a sweep half done, so a pause stops the sweep after the sector in
// progress is stored; resume sweeps that station again from its start and discards the sectors already
// stored as they arrive (as a resume after a crash does). Abort and interrupt end the run after the
// sector in progress; interrupted (a signal, a shutdown) is resumable.
//
// Stop sequence (finishing): stop the sweep; close the queue; let the writer store every sector already
// acquired; write scan.ply and truth.ply (every stored sector, in order); unlock the scanner; write
// run.json; publish `stop`.
//
// Resume (RunOptions::resume, the daemon after a crash or SIGTERM): the sectors already in sectors/ are
// kept; the station they stop in sweeps again and its sectors already stored are discarded as they
// arrive (a scanner cannot start mid-sweep; the simulator's sectors are deterministic); scan.ply and
// truth.ply are rebuilt from every stored sector.
//
// Run folder: sectors/sSS_kKKKK.ply (each sector as stored, metres), truth/sSS_kKKKK.ply (simulators),
// scan.ply (all stored sectors), truth.ply (per point of scan.ply: label, true_deviation, noise-free
// position), the scene's truth files (design.yaml, scene.json), run.json, events.jsonl.
#pragma once

#include <atomic>
#include <chrono>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/documents.hpp"
#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/plan.hpp"
#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/formats/run_folder.hpp"
#include "lithoscan/hal/laser_scanner.hpp"

namespace lithoscan::acquisition {

struct ScanStation {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // project frame, metres
  double heading_deg = 0.0;
  std::string location;  // "plan.yaml:7" for messages
};

struct LaserScanPlan {
  std::string name;
  // Scanner property -> value (as text; validated against the scanner's property specs).
  std::vector<std::pair<std::string, std::string>> settings;
  std::vector<ScanStation> stations;
  std::optional<double> time_scale;
  std::map<std::string, std::string> locations;  // settings key -> "plan.yaml:4"
  std::string source;                            // file or "profile scan:"
  std::vector<StepSpec> processing;              // steps on the sectors, with their parameters
  std::vector<std::string> warnings;             // e.g. an old form that was accepted
  bool resume_after_crash = true;                // daemon: continue an interrupted run from its next sector
};

// `limits.processing` lists the step names the caller runs (checked when the plan names any).
Result<LaserScanPlan> parse_laser_scan_plan(const ConfigNode& doc, const PlanLimits& limits = {});
Result<LaserScanPlan> load_laser_scan_plan(const std::filesystem::path& file, const PlanLimits& limits = {});
nlohmann::json to_json(const LaserScanPlan& plan);

// The scanner properties a station's pose sets (not allowed in a plan's settings).
inline constexpr const char* kStationPoseProperties[] = {"station_x_m", "station_y_m", "station_z_m", "heading_deg"};

// RunEngineOptions (run_control.hpp) and the scanner's own. Its retry policy: a sector that times out
// or whose scanner disconnects sweeps the station again (its sectors already stored discarded as they
// arrive) after the back-off, up to `attempts` sweeps in all.
struct ScanEngineOptions : RunEngineOptions {
  std::chrono::milliseconds sector_timeout{0};     // 0: the scanner's timeout_ms plus the sector's own time
  bool merge = true;                               // write scan.ply / truth.ply at the end
};

struct ScanProgress {
  std::uint32_t stations_planned = 0, station = 0;
  std::uint32_t sectors_acquired = 0, sectors_stored = 0;
  std::uint64_t points_stored = 0;
  RunState state = RunState::idle;
  QueueCounters queue;  // the scanner -> storage queue of the run in progress
};

// RunOutcome (run_control.hpp) with the stations and sectors; `retries` counts stations swept again
// after a device error.
struct ScanSummary : RunOutcome {
  std::uint32_t stations_planned = 0, stations_done = 0;
  std::uint32_t sectors_stored = 0;
  std::uint64_t points_stored = 0, dropped_returns = 0;
  std::uint32_t pauses = 0;   // stations swept again after a pause
};

class LaserScanEngine : public EngineControls {
 public:
  LaserScanEngine(hal::LaserScanner& scanner, ScanEngineOptions options = {});
  ~LaserScanEngine();
  LaserScanEngine(const LaserScanEngine&) = delete;
  LaserScanEngine& operator=(const LaserScanEngine&) = delete;

  // Checks the plan against the scanner; touches nothing. Errors point at the plan's keys.
  [[nodiscard]] Result<void> validate(const LaserScanPlan& plan) const;
  // Validates and runs; an invalid plan or an unusable folder return an error and leave nothing behind.
  // With run_options.resume the folder may hold the sectors of an earlier, stopped run of this plan.
  Result<ScanSummary> run(const LaserScanPlan& plan, const std::filesystem::path& folder, const DocumentCallback& on_document,
                          RunOptions run_options = {});

  // abort(), interrupt(), pause(), resume(), paused(), state(): EngineControls (run_control.hpp).
  [[nodiscard]] ScanProgress progress() const;

 private:
  class Sectors;  // the laser scan as a kind of run (laser_scan.cpp)
  hal::LaserScanner& scanner_;
  ScanEngineOptions options_;
  std::atomic<std::uint32_t> stations_{0}, station_{0}, acquired_{0}, stored_{0};
  std::atomic<std::uint64_t> points_{0};
};

// Splits a sector's points into the data (written to the scan) and the simulator's truth scalars
// (hal::kTruthScalarPrefix), which are returned as a cloud whose points are the noise-free positions.
struct SplitSector {
  PointCloud data;
  std::optional<PointCloud> truth;  // scalars: label, true_deviation; points: noise-free positions
};
SplitSector split_truth(const PointCloud& points);

// The stored sectors of a run folder (formats/run_folder.hpp), under their old names.
using formats::read_stored_sector;
using formats::stored_sectors;
using formats::StoredSector;

}  // namespace lithoscan::acquisition
