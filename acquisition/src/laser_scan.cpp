// SPDX-License-Identifier: GPL-3.0-or-later
// The laser-scan engine: the laser scan as a kind of run (the unit is a sector of a station's sweep,
// stored as sectors/sSS_kKKKK.ply) on the one run skeleton of run_skeleton.hpp. The plans are in
// laser_scan_plan.cpp.
#include "lithoscan/acquisition/laser_scan.hpp"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "run_skeleton.hpp"

namespace lithoscan::acquisition {
namespace {

using detail::Clock;
namespace fs = std::filesystem;

struct SectorItem {
  std::uint32_t station = 0;
  std::shared_ptr<const PointSector> sector;  // data only (truth split off)
  std::optional<PointCloud> truth;
  Clock::time_point acquired_at;
};

// A copy of `cloud` with a `station` scalar.
PointCloud with_station(PointCloud cloud, std::uint32_t station) {
  cloud.scalars["station"].assign(cloud.size(), static_cast<float>(station));
  return cloud;
}

}  // namespace

// The laser scan as a kind of run.
class LaserScanEngine::Sectors final : public detail::RunUnits<SectorItem> {
 public:
  Sectors(LaserScanEngine& engine, const LaserScanPlan& plan, ScanSummary& summary)
      : engine_(engine), scanner_(engine.scanner_), options_(engine.options_), plan_(plan), summary_(summary) {}

  std::string_view engine_name() const override { return "scan engine"; }
  std::string_view run_word() const override { return "scan"; }
  std::string_view unit_plural() const override { return "sectors"; }

  Result<void> validate(const fs::path& folder, bool resume) override {
    engine_.stations_ = static_cast<std::uint32_t>(plan_.stations.size());
    engine_.station_ = engine_.acquired_ = engine_.stored_ = 0;
    engine_.points_ = 0;
    if (auto v = engine_.validate(plan_); !v) return v;
    already_ = resume ? formats::stored_sectors(folder) : std::vector<StoredSector>{};
    return {};
  }

  // Every ray a point of ~30 bytes, stored twice (sectors and scan.ply) and once more as truth; the
  // angles are the plan's where it sets them, else the scanner's.
  double planned_bytes() const override {
    auto angle = [&](const char* key, double current) {
      for (const auto& [k, text] : plan_.settings) {
        if (k != key) continue;
        if (auto v = scanner_.spec(key)->parse(text, scanner_.name())) return hal::as_real(*v);
      }
      return current;
    };
    const double rays = std::round(angle("h_fov_deg", scanner_.h_fov_deg()) / angle("h_step_deg", scanner_.h_step_deg())) *
                        (std::floor((angle("v_max_deg", scanner_.v_max_deg()) - angle("v_min_deg", scanner_.v_min_deg())) /
                                    angle("v_step_deg", scanner_.v_step_deg())) +
                         1.0);
    return rays * static_cast<double>(plan_.stations.size()) * 90.0 * 1.05;
  }

  Result<void> apply() override {
    for (const auto& [key, text] : plan_.settings) {
      auto v = scanner_.spec(key)->parse(text, scanner_.name());
      if (auto r = scanner_.set(key, *v); !r) return r;
    }
    if (plan_.time_scale) return scanner_.set("time_scale", *plan_.time_scale);
    return {};
  }

  Result<void> open(detail::RunContext& run) override {
    std::error_code ec;
    fs::create_directories(run.folder / "sectors", ec);
    if (ec) return fail(Errc::io_error, "{}: cannot create the folder: {}", run.folder.string(), ec.message());
    summary_.stations_planned = static_cast<std::uint32_t>(plan_.stations.size());
    // Ground truth of the scene, when the scanner is simulated.
    if (const auto* truth = dynamic_cast<const hal::ScanTruthSource*>(&scanner_)) {
      truth_labels_ = truth->truth_labels();
      auto files = truth->export_scan_truth(run.folder);
      if (files) {
        for (const auto& f : *files) {
          summary_.files.push_back(f);
          truth_files_.push_back(f.filename().string());
        }
      } else {
        summary_.warnings.push_back("scene truth not exported: " + files.error().message);
      }
    }
    // A resumed run: the stored sectors stay; scan.ply and truth.ply will hold them again; the station
    // they stop in is swept again, its sectors already stored discarded as they arrive.
    for (const auto& st : already_) {
      auto sector = formats::read_stored_sector(st);
      if (!sector) return fail(sector.error().with_context("resuming: reading the stored sectors back"));
      engine_.points_ += sector->points.size();
      if (options_.merge && !sector->points.empty()) {
        merged_.append(with_station(std::move(sector->points), st.station));
        if (!st.truth.empty()) {
          auto t = formats::read_ply(st.truth);
          if (!t) return fail(t.error().with_context("resuming: reading the stored truth back"));
          merged_truth_.append(with_station(std::move(t->vertices), st.station));
          any_truth_ = true;
        }
      }
      resume_skip_ = st.station == resume_station_ ? resume_skip_ + 1 : 1;
      resume_station_ = st.station;
    }
    first_sector_ = static_cast<std::uint32_t>(already_.size());
    engine_.stored_ = first_sector_;
    engine_.acquired_ = first_sector_;
    return {};
  }

  std::vector<hal::Device*> devices() const override { return {&scanner_}; }

  void describe(nlohmann::json& report) const override {
    report["kind"] = "laser_scan";
    report["plan"] = to_json(plan_);
    report["unit"] = "m";
  }
  nlohmann::json start_document() const override {
    return {{"plan_name", "laser_scan"},
            {"kind", "laser_scan"},
            {"plan", to_json(plan_)},
            {"stations_planned", plan_.stations.size()},
            {"first_sector", first_sector_},
            {"first_station", resume_station_},
            {"hints", {{"dimensions", nlohmann::json::array({nlohmann::json::array(
                                          {nlohmann::json::array({"station", "sector"}), "sectors"})})}}}};
  }
  // The stream "sectors": one event per stored sector; its points stay in the sector's PLY file
  // (external, `filled: false`: the event's value is a datum of the resource "sectors", whose
  // datum_kwargs name the file).
  nlohmann::json descriptor_document() const override {
    const std::string scanner = scanner_.name();
    auto key = [](const char* dtype, const std::string& source, const char* units, nlohmann::json shape = nlohmann::json::array()) {
      nlohmann::json k{{"dtype", dtype}, {"shape", std::move(shape)}, {"source", source}};
      if (units != nullptr) k["units"] = units;
      return k;
    };
    nlohmann::json keys = nlohmann::json::object();
    keys["cloud"] = key("array", scanner + ":points", "m", {nullptr, 8});
    keys["cloud"]["dims"] = {"point", "field"};
    keys["cloud"]["external"] = "PLY:";
    keys["cloud"]["object_name"] = scanner;
    keys["station"] = key("integer", "lithoscan:plan", nullptr);
    keys["sector"] = key("integer", scanner + ":sector", nullptr);
    keys["sectors_total"] = key("integer", scanner + ":sector", nullptr);
    keys["sectors_stored"] = key("integer", "lithoscan:engine", nullptr);
    keys["points"] = key("integer", scanner + ":points", nullptr);
    keys["points_stored"] = key("integer", "lithoscan:engine", nullptr);
    keys["dropped_returns"] = key("integer", scanner + ":points", nullptr);
    keys["azimuth_deg"] = key("array", scanner + ":azimuth", "deg", {2});
    keys["stored_unix_us"] = key("integer", "lithoscan:storage", "us");
    keys["recovered"] = key("boolean", "lithoscan:storage", nullptr);
    keys["file"] = key("string", "lithoscan:storage", nullptr);
    return {{"name", "sectors"},
            {"data_keys", std::move(keys)},
            {"object_keys", {{scanner, {"cloud", "sector", "sectors_total", "points", "dropped_returns", "azimuth_deg"}}}},
            {"hints", {{"fields", {"points"}}}},
            {"unit", "m"},
            {"fields", {"x", "y", "z", "red", "green", "blue", "intensity", "time_s"}},
            {"files", "sectors/sSS_kKKKK.ply"},
            {"truth_labels", truth_labels_}};
  }
  nlohmann::json resource_document() const override {
    return {{"spec", "PLY"}, {"resource_path", "sectors"}, {"resource_kwargs", {{"unit", "m"}}}};
  }
  void lock_devices(bool locked) override { scanner_.lock_for_run(locked); }

  Result<void> store(SectorItem& item, detail::RunContext& run) override {
    const auto& s = *item.sector;
    formats::PlyWriteOptions o;
    o.comments = {fmt::format("station {}", item.station), fmt::format("sector {} of {}", s.index, s.sectors_total),
                  fmt::format("azimuth_deg {:.4f} {:.4f}", s.azimuth_start_deg, s.azimuth_end_deg),
                  fmt::format("dropped_returns {}", s.dropped_returns), fmt::format("time {}", utc_timestamp(s.timestamp))};
    const std::string name = formats::sector_file_name(item.station, s.index);
    Result<void> r = formats::write_ply(run.folder / "sectors" / name, s.points, o);
    if (r && item.truth) {
      std::error_code ec;
      fs::create_directories(run.folder / "truth", ec);
      r = formats::write_ply(run.folder / "truth" / name, *item.truth, o);
    }
    if (!r) return fail(r.error().with_context(fmt::format("storing station {} sector {}", item.station, s.index)));
    if (options_.merge && !s.points.empty()) {  // (an empty first cloud would drop the attributes of the rest)
      merged_.append(with_station(s.points, item.station));
      if (item.truth) {
        merged_truth_.append(with_station(*item.truth, item.station));
        any_truth_ = true;
      }
    }
    dropped_returns_ += s.dropped_returns;
    const auto stored = engine_.stored_.fetch_add(1) + 1;
    engine_.points_ += s.points.size();
    const auto now = std::chrono::system_clock::now();
    run.publish_event(stored,
                      {{"station", item.station},
                       {"sector", s.index},
                       {"sectors_total", s.sectors_total},
                       {"sectors_stored", stored},
                       {"points", s.points.size()},
                       {"points_stored", engine_.points_.load()},
                       {"dropped_returns", s.dropped_returns},
                       {"azimuth_deg", {s.azimuth_start_deg, s.azimuth_end_deg}},
                       {"stored_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(now.time_since_epoch()).count()},
                       {"recovered", false},
                       {"file", "sectors/" + name}},
                      now, {{"cloud", {{"file", name}}}}, nullptr, item.sector);
    return {};
  }

  // Station by station from the one a resumed run stopped in.
  detail::AcquireEnd acquire(detail::RunContext& run, detail::UnitSink<SectorItem>& sink) override {
    summary_.stations_done = resume_station_;
    for (std::uint32_t i = resume_station_; i < plan_.stations.size() && !sink.storage_failed(); ++i) {
      const std::uint32_t skip = (first_sector_ > 0 && i == resume_station_) ? resume_skip_ : 0;
      auto end = sweep_station(run, sink, i, skip);
      if (end.error || end.aborted || sink.storage_failed()) {
        (void)scanner_.stop_scan();
        return end;
      }
      summary_.stations_done = i + 1;
    }
    return {};
  }

  // Station i's pose set, then its sweep, sector by sector, the first `skip` sectors already stored.
  // A scanner cannot hold a sweep half done: a pause, or a device error the retry policy retries,
  // stops the sweep and sweeps the station again from its start once the pause or the back-off is
  // over, discarding the sectors already stored as they arrive.
  detail::AcquireEnd sweep_station(detail::RunContext& run, detail::UnitSink<SectorItem>& sink, std::uint32_t i, std::uint32_t skip) {
    auto log = log::get("acquisition");
    const auto& st = plan_.stations[i];
    engine_.station_ = i;
    scanner_.lock_for_run(false);
    const double pose[] = {st.position.x(), st.position.y(), st.position.z(), st.heading_deg};
    for (int k = 0; k < 4; ++k) {
      if (auto r = scanner_.set(kStationPoseProperties[k], pose[k]); !r) {
        scanner_.lock_for_run(true);
        return {r.error().with_context(st.location)};
      }
    }
    if (auto r = scanner_.set("emission", true); !r) {  // the safe state turned it off
      scanner_.lock_for_run(true);
      return {r.error().with_context(st.location)};
    }
    scanner_.lock_for_run(true);
    if (!run.control.wait_while_paused()) return {std::nullopt, true};
    if (auto r = scanner_.start_scan(); !r) return {r.error().with_context(fmt::format("station {}", i))};
    std::uint64_t station_points = 0;
    std::uint32_t next_index = skip;  // the first sector of this station not stored yet
    std::uint32_t attempt = 1;        // sweeps of this station
    auto backoff = options_.retry.backoff;
    std::optional<Error> restart_error;
    // Stops the sweep and starts it again once `wait` allows. False when the run was aborted meanwhile.
    auto sweep_again = [&](const std::function<bool()>& wait) -> bool {
      (void)scanner_.stop_scan();
      if (!wait()) return false;
      skip = std::max(skip, next_index);
      if (auto r = scanner_.start_scan(); !r) restart_error = r.error().with_context(fmt::format("station {}", i));
      return true;
    };
    while (true) {
      if (run.control.aborted()) return {std::nullopt, true};
      if (sink.storage_failed()) return {};
      if (run.control.paused()) {
        log->info("station {}: paused after {} sectors; the station is swept again on resume", i, next_index);
        ++summary_.pauses;
        if (!sweep_again([&] { return run.control.wait_while_paused(); })) return {std::nullopt, true};
        if (restart_error) return {restart_error};
        continue;
      }
      const auto timeout = options_.sector_timeout.count() > 0 ? options_.sector_timeout : scanner_.default_timeout();
      const auto t0 = Clock::now();
      auto next = scanner_.next_sector(t0 + timeout);
      if (!next) {
        if (options_.retry.retries(next.error().code) && attempt < options_.retry.attempts && !run.control.aborted()) {
          log->warn("station {}: {} (attempt {} of {}; sweeping the station again in {} ms)", i, next.error().describe(), attempt,
                    options_.retry.attempts, backoff.count());
          if (!sweep_again([&] { return run.control.wait_for(backoff); })) return {std::nullopt, true};
          backoff = options_.retry.next(backoff);
          ++attempt;
          ++run.outcome.retries;
          if (restart_error) return {restart_error};
          continue;
        }
        return {next.error().with_context(attempt > 1 ? fmt::format("station {} (after {} attempts)", i, attempt)
                                                      : fmt::format("station {}", i))};
      }
      if (!*next) break;  // the sweep is complete
      if ((*next)->index < skip) {
        ++discarded_;
        continue;
      }
      sector_times_.push_back(seconds_since(t0));
      next_index = (*next)->index + 1;
      PointSector sector = std::move(**next);
      sector.station = i;
      auto split = split_truth(sector.points);
      sector.points = std::move(split.data);
      // What processing sees live is what the sector file holds (and a re-run reads back).
      formats::round_to_stored_precision(sector.points);
      station_points += sector.points.size();
      engine_.acquired_ += 1;
      SectorItem item{i, std::make_shared<const PointSector>(std::move(sector)), std::move(split.truth), Clock::now()};
      if (auto r = sink.push(std::move(item), fmt::format("station {}", i)); !r) {
        return {r.error()};
      }
    }
    if (station_points == 0 && skip == 0) {
      summary_.warnings.push_back(fmt::format("station {} ({}) returned no points: is it inside the scene?", i, st.location));
    }
    return {};
  }

  // scan.ply and truth.ply: every stored sector, in order.
  Result<void> close(detail::RunContext& run, bool storage_ok) override {
    if (!options_.merge || !storage_ok) return {};
    formats::PlyWriteOptions o;
    o.comments = {fmt::format("lithoscan laser scan {}: {} stations, {} sectors", run.outcome.run_id, summary_.stations_done,
                              engine_.stored_.load())};
    if (auto r = formats::write_ply(run.folder / "scan.ply", merged_, o); !r) return r;
    merged_files_.push_back("scan.ply");
    summary_.files.push_back(run.folder / "scan.ply");
    if (!any_truth_) return {};
    std::string labels = "labels:";
    for (std::size_t k = 0; k < truth_labels_.size(); ++k) labels += fmt::format(" {}={}", k, truth_labels_[k]);
    o.comments.push_back(labels);
    o.comments.push_back("truth of scan.ply, point for point: x y z noise-free position, true_deviation (m, NaN where undefined)");
    o.comments.push_back(fmt::format("range_noise_m: {}", scanner_.range_noise_m()));
    if (auto r = formats::write_ply(run.folder / "truth.ply", merged_truth_, o); !r) return r;
    merged_files_.push_back("truth.ply");
    summary_.files.push_back(run.folder / "truth.ply");
    return {};
  }

  void safe_state() override {
    if (auto r = scanner_.apply_safe_state(); !r) log::get("acquisition")->warn("safe state: {}", r.error().describe());
  }
  std::string counted() const override { return fmt::format("after {} sectors", engine_.stored_.load()); }

  void conclude(nlohmann::json& report, nlohmann::json& stop, const detail::RunContext& run) override {
    summary_.sectors_stored = engine_.stored_.load();
    summary_.points_stored = engine_.points_.load();
    summary_.dropped_returns = dropped_returns_;
    report["counters"] = {{"stations_planned", summary_.stations_planned},
                          {"stations_done", summary_.stations_done},
                          {"sectors_acquired", engine_.acquired_.load()},
                          {"sectors_stored", summary_.sectors_stored},
                          {"points_stored", summary_.points_stored},
                          {"dropped_returns", summary_.dropped_returns},
                          {"sectors_dropped", run.outcome.queue.dropped},
                          {"sectors_resumed_from", first_sector_},
                          {"sectors_swept_again", discarded_},
                          {"pauses", summary_.pauses}};
    report["truth_labels"] = truth_labels_;
    std::vector<std::string> files{"run.json", "events.jsonl"};
    files.insert(files.end(), truth_files_.begin(), truth_files_.end());
    files.insert(files.end(), merged_files_.begin(), merged_files_.end());
    report["files"] = files;
    stop["sectors_stored"] = summary_.sectors_stored;
    stop["points_stored"] = summary_.points_stored;
    stop["num_events"] = {{"sectors", summary_.sectors_stored}};
  }
  nlohmann::json timings() const override { return {{"acquire_sector", detail::timing_stats(sector_times_)}}; }

 private:
  LaserScanEngine& engine_;
  hal::LaserScanner& scanner_;
  const ScanEngineOptions& options_;
  const LaserScanPlan& plan_;
  ScanSummary& summary_;
  std::vector<StoredSector> already_;  // a resumed run's stored sectors
  std::uint32_t first_sector_ = 0, resume_station_ = 0, resume_skip_ = 0;
  std::vector<std::string> truth_labels_, truth_files_, merged_files_;
  PointCloud merged_, merged_truth_;  // written by the writer thread, read after it is joined
  bool any_truth_ = false;
  std::uint64_t dropped_returns_ = 0, discarded_ = 0;  // discarded: swept again and dropped as already stored
  std::vector<double> sector_times_;
};

LaserScanEngine::LaserScanEngine(hal::LaserScanner& scanner, ScanEngineOptions options) : scanner_(scanner), options_(std::move(options)) {}

LaserScanEngine::~LaserScanEngine() = default;

ScanProgress LaserScanEngine::progress() const {
  return ScanProgress{stations_.load(), station_.load(), acquired_.load(), stored_.load(), points_.load(), state_.load(), queue()};
}

Result<void> LaserScanEngine::validate(const LaserScanPlan& plan) const {
  auto at = [&](const std::string& key, const Error& e) {
    auto it = plan.locations.find(key);
    const std::string prefix = key == "time_scale" ? key : "settings." + key;
    return it == plan.locations.end() ? e : Error{e.code, fmt::format("{}: {}: {}", it->second, prefix, e.message)};
  };
  if (plan.stations.empty()) return fail(Errc::invalid_argument, "{}: a scan needs at least one station", plan.source);
  double v_min = scanner_.v_min_deg(), v_max = scanner_.v_max_deg();
  for (const auto& [key, text] : plan.settings) {
    auto spec = scanner_.spec(key);
    if (!spec) {
      std::string names;
      for (const auto& p : scanner_.properties()) names += (names.empty() ? "" : ", ") + p.spec.name;
      return fail(at(key, Error{Errc::invalid_argument, fmt::format("the scanner '{}' has no such property (properties: {})", scanner_.name(), names)}));
    }
    auto v = spec->parse(text, scanner_.name());
    if (!v) return fail(at(key, v.error()));
    if (spec->read_only) return fail(at(key, Error{Errc::read_only, "is read-only"}));
    if (key == "v_min_deg") v_min = hal::as_real(*v);
    if (key == "v_max_deg") v_max = hal::as_real(*v);
  }
  if (!(v_max > v_min)) {
    return fail(Errc::invalid_argument, "{}: v_max_deg ({}) must be above v_min_deg ({})", plan.source, v_max, v_min);
  }
  if (plan.time_scale) {
    auto spec = scanner_.spec("time_scale");
    if (!spec) return fail(at("time_scale", Error{Errc::invalid_argument, "applies only to simulated scanners"}));
    auto ok = spec->validate(*plan.time_scale, scanner_.name());
    if (!ok) return fail(at("time_scale", ok.error()));
  }
  return {};
}

Result<ScanSummary> LaserScanEngine::run(const LaserScanPlan& plan, const fs::path& folder, const DocumentCallback& on_document,
                                         RunOptions run_options) {
  ScanSummary summary;
  Sectors sectors(*this, plan, summary);
  if (auto r = detail::run_units(core(), sectors, options_, folder, on_document, run_options, summary); !r) return fail(r.error());
  return summary;
}

}  // namespace lithoscan::acquisition
