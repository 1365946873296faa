// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/laser_scan.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "run_support.hpp"

namespace lithoscan::acquisition {
namespace {

using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;
using detail::seconds_since;

std::string location_of(const ConfigNode& node) {
  const int line = node.line();
  return line > 0 ? fmt::format("{}:{}", node.source(), line) : node.source();
}

constexpr const char* kStationProperties[] = {"station_x_m", "station_y_m", "station_z_m", "heading_deg"};

struct SectorItem {
  std::uint32_t station = 0;
  std::shared_ptr<const PointSector> sector;  // data only (truth split off)
  std::optional<PointCloud> truth;
  Clock::time_point acquired_at;
};


}  // namespace

SplitSector split_truth(const PointCloud& points) {
  SplitSector out;
  out.data = points;
  const std::string prefix = hal::kTruthScalarPrefix;
  std::map<std::string, std::vector<float>> truth;
  for (auto it = out.data.scalars.begin(); it != out.data.scalars.end();) {
    if (it->first.rfind(prefix, 0) == 0) {
      truth[it->first.substr(prefix.size())] = std::move(it->second);
      it = out.data.scalars.erase(it);
    } else {
      ++it;
    }
  }
  if (truth.empty()) return out;
  PointCloud t;
  t.unit = points.unit;
  t.points = points.points;
  const std::size_t n = points.size();
  auto delta = [&](const char* key) -> const std::vector<float>* {
    auto it = truth.find(key);
    return it != truth.end() && it->second.size() == n ? &it->second : nullptr;
  };
  const auto* dx = delta("dx");
  const auto* dy = delta("dy");
  const auto* dz = delta("dz");
  if (dx && dy && dz) {
    for (std::size_t i = 0; i < n; ++i) {
      t.points[i] += Eigen::Vector3d(static_cast<double>((*dx)[i]), static_cast<double>((*dy)[i]), static_cast<double>((*dz)[i]));
    }
  }
  for (auto& [key, values] : truth) {
    if (key == "dx" || key == "dy" || key == "dz" || values.size() != n) continue;
    t.scalars[key == "deviation" ? "true_deviation" : key] = std::move(values);
  }
  out.truth = std::move(t);
  return out;
}

Result<LaserScanPlan> parse_laser_scan_plan(const ConfigNode& doc, const PlanLimits& limits) {
  LaserScanPlan plan;
  plan.source = doc.source();
  if (!doc.is_map()) return fail(doc.error(Errc::parse_error, "a laser-scan plan must be a map (kind, settings, stations)"));
  LITHOSCAN_TRY(doc.check_keys({"kind", "name", "settings", "stations", "time_scale", "processing", "tunnel", "resume"}));
  auto kind = doc.get_or<std::string>("kind", "laser_scan");
  if (!kind) return fail(kind.error());
  if (*kind != "laser_scan") {
    return fail(doc.child("kind")->error(Errc::invalid_argument, fmt::format("'{}' is not a laser-scan plan (kind: laser_scan)", *kind)));
  }
  auto name = doc.get_or<std::string>("name", "");
  if (!name) return fail(name.error());
  plan.name = *name;
  if (auto settings = doc.optional_child("settings")) {
    if (!settings->is_map()) return fail(settings->error(Errc::parse_error, "settings must be a map of scanner properties"));
    for (const auto& key : settings->keys()) {
      auto node = settings->child(key);
      auto text = node->as<std::string>();
      if (!text) return fail(text.error());
      for (const char* p : kStationProperties) {
        if (key == p) return fail(node->error(Errc::invalid_argument, "the station pose comes from 'stations', not from settings"));
      }
      plan.settings.emplace_back(key, *text);
      plan.locations[key] = location_of(*node);
    }
  }
  auto stations = doc.child("stations");
  if (!stations) return fail(stations.error());
  auto list = stations->elements();
  if (!list) return fail(list.error());
  if (list->empty()) return fail(stations->error(Errc::invalid_argument, "a scan needs at least one station"));
  for (const auto& s : *list) {
    ScanStation st;
    st.location = location_of(s);
    if (s.is_sequence()) {
      auto v = s.as_list<double>();
      if (!v) return fail(v.error());
      if (v->size() != 3 && v->size() != 4) return fail(s.error(Errc::parse_error, "a station is [x, y, z] or [x, y, z, heading_deg]"));
      st.position = Eigen::Vector3d((*v)[0], (*v)[1], (*v)[2]);
      if (v->size() == 4) st.heading_deg = (*v)[3];
    } else {
      LITHOSCAN_TRY(s.check_keys({"x", "y", "z", "heading_deg"}));
      for (int a = 0; a < 3; ++a) {
        auto v = s.get<double>(std::string(1, "xyz"[a]));
        if (!v) return fail(v.error());
        st.position[a] = *v;
      }
      auto h = s.get_or<double>("heading_deg", 0.0);
      if (!h) return fail(h.error());
      st.heading_deg = *h;
    }
    plan.stations.push_back(st);
  }
  if (auto t = doc.optional_child("time_scale")) {
    auto v = t->as<double>();
    if (!v) return fail(v.error());
    plan.time_scale = *v;
    plan.locations["time_scale"] = location_of(*t);
  }
  auto processing = parse_processing(doc, limits);
  if (!processing) return fail(processing.error());
  plan.processing = std::move(*processing);
  if (auto t = doc.optional_child("tunnel")) {
    // Before steps took parameters: a top-level `tunnel: {design: FILE}` beside `processing: [tunnel]`.
    // Still accepted, with a warning naming the new form; it becomes the tunnel step's `design`.
    if (!t->is_map()) return fail(t->error(Errc::parse_error, "tunnel must be a map: {design: FILE}"));
    LITHOSCAN_TRY(t->check_keys({"design"}));
    auto design = t->get<std::string>("design");
    if (!design) return fail(design.error());
    auto step = std::find_if(plan.processing.begin(), plan.processing.end(), [](const StepSpec& s) { return s.name == "tunnel"; });
    if (step == plan.processing.end()) {
      return fail(t->error(Errc::invalid_argument, "tunnel: {design: ...} is given but processing has no tunnel step; write "
                                                   "processing: [{tunnel: {design: FILE}}]"));
    }
    if (step->param("design") == nullptr) step->set("design", *design);
    plan.warnings.push_back(fmt::format("{}: the top-level 'tunnel: {{design: ...}}' is the old form; write processing: [{{tunnel: "
                                        "{{design: {}}}}}] (docs/configuration.md)", location_of(*t), *design));
  }
  auto resume = doc.get_or<bool>("resume", true);
  if (!resume) return fail(resume.error());
  plan.resume_after_crash = *resume;
  return plan;
}

Result<LaserScanPlan> load_laser_scan_plan(const fs::path& file, const PlanLimits& limits) {
  auto doc = load_config_file(file);
  if (!doc) return fail(doc.error());
  return parse_laser_scan_plan(*doc, limits);
}

nlohmann::json to_json(const LaserScanPlan& plan) {
  nlohmann::json settings = nlohmann::json::object();
  for (const auto& [k, v] : plan.settings) settings[k] = v;
  nlohmann::json stations = nlohmann::json::array();
  for (const auto& s : plan.stations) {
    stations.push_back({{"x", s.position.x()}, {"y", s.position.y()}, {"z", s.position.z()}, {"heading_deg", s.heading_deg}});
  }
  nlohmann::json j{{"kind", "laser_scan"}, {"name", plan.name}, {"settings", settings}, {"stations", stations}};
  if (plan.time_scale) j["time_scale"] = *plan.time_scale;
  j["processing"] = to_json(plan.processing);
  j["resume"] = plan.resume_after_crash;
  return j;
}

// ---------------------------------------------------------------------------------------------------

LaserScanEngine::LaserScanEngine(hal::LaserScanner& scanner, ScanEngineOptions options) : scanner_(scanner), options_(std::move(options)) {}


ScanProgress LaserScanEngine::progress() const {
  return ScanProgress{stations_.load(), station_.load(), acquired_.load(), stored_.load(), points_.load(), state_.load()};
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
  auto log = log::get("acquisition");
  if (auto claimed = detail::claim_engine(state_, "scan engine"); !claimed) return fail(claimed.error());
  control_.reset();
  stations_ = static_cast<std::uint32_t>(plan.stations.size());
  station_ = acquired_ = stored_ = 0;
  points_ = 0;
  auto back_to_idle = [&](Error e) {
    state_ = RunState::idle;
    return fail(std::move(e));
  };

  // 1. Validate everything before anything moves or is written.
  if (auto v = validate(plan); !v) return back_to_idle(v.error());
  std::error_code ec;
  const std::vector<StoredSector> already = run_options.resume ? stored_sectors(folder) : std::vector<StoredSector>{};
  if (auto r = detail::check_run_folder(folder, run_options.resume); !r) return back_to_idle(r.error());
  // 2. Set the scanner up (after validation nothing here should fail; if it does, nothing is written).
  for (const auto& [key, text] : plan.settings) {
    auto spec = scanner_.spec(key);
    auto v = spec->parse(text, scanner_.name());
    if (auto r = scanner_.set(key, *v); !r) return back_to_idle(r.error());
  }
  if (plan.time_scale) {
    if (auto r = scanner_.set("time_scale", *plan.time_scale); !r) return back_to_idle(r.error());
  }
  // Space: every ray a point of ~30 bytes, stored twice (sectors and scan.ply) and once more as truth.
  const double rays = std::round(scanner_.h_fov_deg() / scanner_.h_step_deg()) *
                      (std::floor((scanner_.v_max_deg() - scanner_.v_min_deg()) / scanner_.v_step_deg()) + 1.0);
  const double planned_bytes = rays * static_cast<double>(plan.stations.size()) * 90.0;
  if (auto free = free_disk_bytes(folder); free && static_cast<double>(*free) < planned_bytes * 1.05) {
    return back_to_idle(Error{Errc::resource_exhausted, fmt::format("{}: the scan needs about {:.0f} MB but only {:.0f} MB are free",
                                                                    folder.string(), planned_bytes / 1e6, static_cast<double>(*free) / 1e6)});
  }
  fs::create_directories(folder / "sectors", ec);
  if (ec) return back_to_idle(Error{Errc::io_error, fmt::format("{}: cannot create the folder: {}", folder.string(), ec.message())});
  // Held while the run writes: `lithoscan process` and a second engine on the same folder are refused.
  auto folder_lock = try_lock_file(folder / "run.lock");
  if (!folder_lock) return back_to_idle(folder_lock.error().with_context("the run folder is in use"));

  const auto started_wall = std::chrono::system_clock::now();
  const auto started = Clock::now();
  ScanSummary summary;
  summary.run_id = options_.run_id.empty() ? detail::new_run_id() : options_.run_id;
  summary.folder = folder;
  summary.stations_planned = static_cast<std::uint32_t>(plan.stations.size());

  const fs::path events_path = folder / "events.jsonl";
  detail::DocumentPublisher publisher(events_path, summary.run_id, on_document,
                                      run_options.resume ? detail::documents_in(events_path) : 0);
  auto publish = [&](DocumentKind kind, nlohmann::json body, std::shared_ptr<const PointSector> sector = nullptr) {
    publisher.publish(kind, std::move(body), nullptr, std::move(sector));
  };

  // Ground truth of the scene, when the scanner is simulated.
  std::vector<std::string> truth_labels;
  std::vector<std::string> truth_files;
  if (const auto* truth = dynamic_cast<const hal::ScanTruthSource*>(&scanner_)) {
    truth_labels = truth->truth_labels();
    auto files = truth->export_scan_truth(folder);
    if (files) {
      for (const auto& f : *files) {
        summary.files.push_back(f);
        truth_files.push_back(f.filename().string());
      }
    } else {
      summary.warnings.push_back("scene truth not exported: " + files.error().message);
    }
  }

  nlohmann::json report;
  report["format"] = "lithoscan-run";
  report["version"] = 1;
  report["kind"] = "laser_scan";
  report["run_id"] = summary.run_id;
  report["software"] = {{"name", kProjectName}, {"version", kVersion}};
  report["plan"] = to_json(plan);
  report["profile"] = options_.profile_name;
  report["unit"] = "m";
  report["instrument"] = nlohmann::json::array({detail::device_json(scanner_)});
  report["started"] = utc_timestamp(started_wall);
  report["state"] = "running";
  if (auto r = write_file_atomic(folder / "run.json", report.dump(2) + "\n"); !r) log->warn("{}", r.error().describe());

  // A resumed run: the stored sectors stay; scan.ply and truth.ply will hold them again.
  PointCloud merged, merged_truth;
  bool any_truth = false;
  std::uint32_t resume_station = 0, resume_skip = 0;  // the station to sweep again, its sectors already stored
  for (const auto& st : already) {
    auto sector = read_stored_sector(st);
    if (!sector) return back_to_idle(sector.error().with_context("resuming: reading the stored sectors back"));
    if (options_.merge && !sector->points.empty()) {
      PointCloud with_station = std::move(sector->points);
      with_station.scalars["station"].assign(with_station.size(), static_cast<float>(st.station));
      points_ += with_station.size();
      merged.append(with_station);
      if (!st.truth.empty()) {
        auto t = formats::read_ply(st.truth);
        if (!t) return back_to_idle(t.error().with_context("resuming: reading the stored truth back"));
        t->vertices.scalars["station"].assign(t->vertices.size(), static_cast<float>(st.station));
        merged_truth.append(t->vertices);
        any_truth = true;
      }
    } else {
      points_ += sector->points.size();
    }
    resume_skip = st.station == resume_station ? resume_skip + 1 : 1;
    resume_station = st.station;
  }
  const auto first_sector = static_cast<std::uint32_t>(already.size());
  stored_ = first_sector;
  acquired_ = first_sector;

  publish(DocumentKind::start, {{"time", utc_timestamp(started_wall)},
                                {"kind", "laser_scan"},
                                {"plan", to_json(plan)},
                                {"stations_planned", plan.stations.size()},
                                {"first_sector", first_sector},
                                {"first_station", resume_station},
                                {"resumed", run_options.resume},
                                {"folder", folder.string()}});
  publish(DocumentKind::descriptor, {{"stream", "sectors"},
                                     {"unit", "m"},
                                     {"fields", {"x", "y", "z", "red", "green", "blue", "intensity", "time_s"}},
                                     {"files", "sectors/sSS_kKKKK.ply"},
                                     {"truth_labels", truth_labels}});
  state_ = RunState::running;

  // 3. The writer thread: store, make durable, then announce.
  std::vector<double> write_times, latency_times;
  std::uint64_t dropped_returns = 0;
  detail::StorageThread<SectorItem> storage(options_.queue_capacity, [&](SectorItem& item) -> Result<void> {
    const auto t0 = Clock::now();
    const auto& s = *item.sector;
    formats::PlyWriteOptions o;
    o.comments = {fmt::format("station {}", item.station), fmt::format("sector {} of {}", s.index, s.sectors_total),
                  fmt::format("azimuth_deg {:.4f} {:.4f}", s.azimuth_start_deg, s.azimuth_end_deg),
                  fmt::format("dropped_returns {}", s.dropped_returns), fmt::format("time {}", utc_timestamp(s.timestamp))};
    const std::string name = formats::sector_file_name(item.station, s.index);
    Result<void> r = formats::write_ply(folder / "sectors" / name, s.points, o);
    if (r && item.truth) {
      fs::create_directories(folder / "truth", ec);
      r = formats::write_ply(folder / "truth" / name, *item.truth, o);
    }
    if (!r) return fail(r.error().with_context(fmt::format("storing station {} sector {}", item.station, s.index)));
    write_times.push_back(seconds_since(t0));
    latency_times.push_back(seconds_since(item.acquired_at));
    if (options_.merge && !s.points.empty()) {  // (an empty first cloud would drop the attributes of the rest)
      PointCloud with_station = s.points;
      with_station.scalars["station"].assign(s.points.size(), static_cast<float>(item.station));
      merged.append(with_station);
      if (item.truth) {
        PointCloud t = *item.truth;
        t.scalars["station"].assign(t.size(), static_cast<float>(item.station));
        merged_truth.append(t);
        any_truth = true;
      }
    }
    dropped_returns += s.dropped_returns;
    const auto stored = stored_.fetch_add(1) + 1;
    points_ += s.points.size();
    publish(DocumentKind::event, {{"station", item.station},
                                  {"sector", s.index},
                                  {"sectors_total", s.sectors_total},
                                  {"sectors_stored", stored},
                                  {"points", s.points.size()},
                                  {"points_stored", points_.load()},
                                  {"dropped_returns", s.dropped_returns},
                                  {"azimuth_deg", {s.azimuth_start_deg, s.azimuth_end_deg}},
                                  {"time", utc_timestamp(std::chrono::system_clock::now())},
                                  {"stored_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(
                                                         std::chrono::system_clock::now().time_since_epoch()).count()},
                                  {"file", "sectors/" + name}},
            item.sector);
    return {};
  });
  // 4. Scan, station by station.
  std::optional<Error> acquire_error;
  bool aborted = false;
  std::vector<double> sector_times, wait_times;
  std::uint64_t discarded = 0;  // sectors swept again (a resume, a retry, a pause) and dropped as already stored
  summary.stations_done = resume_station;
  for (std::uint32_t i = resume_station; i < plan.stations.size() && !acquire_error && !aborted && !storage.failed(); ++i) {
    const auto& st = plan.stations[i];
    std::uint32_t skip = (first_sector > 0 && i == resume_station) ? resume_skip : 0;
    station_ = i;
    scanner_.lock_for_run(false);
    const double pose[] = {st.position.x(), st.position.y(), st.position.z(), st.heading_deg};
    for (int k = 0; k < 4 && !acquire_error; ++k) {
      if (auto r = scanner_.set(kStationProperties[k], pose[k]); !r) acquire_error = r.error().with_context(st.location);
    }
    scanner_.lock_for_run(true);
    if (acquire_error) break;
    if (!control_.wait_while_paused()) {
      aborted = true;
      break;
    }
    if (auto r = scanner_.start_scan(); !r) {
      acquire_error = r.error().with_context(fmt::format("station {}", i));
      break;
    }
    std::uint64_t station_points = 0;
    std::uint32_t next_index = skip;  // the first sector of this station not stored yet
    std::uint32_t attempt = 1;  // sweeps of this station (a device error sweeps it again, as the policy says)
    auto backoff = options_.retry.backoff;
    // Stops the sweep and starts it again from the station's start once `wait` allows; the sectors
    // already stored are discarded as they arrive. False when the run was aborted meanwhile.
    auto sweep_again = [&](const std::function<bool()>& wait) -> bool {
      (void)scanner_.stop_scan();
      if (!wait()) return false;
      skip = std::max(skip, next_index);
      if (auto r = scanner_.start_scan(); !r) acquire_error = r.error().with_context(fmt::format("station {}", i));
      return true;
    };
    while (true) {
      if (control_.aborted()) {
        aborted = true;
        break;
      }
      if (storage.failed()) break;
      if (control_.paused()) {
        log->info("station {}: paused after {} sectors; the station is swept again on resume", i, next_index);
        ++summary.pauses;
        if (!sweep_again([&] { return control_.wait_while_paused(); })) {
          aborted = true;
          break;
        }
        if (acquire_error) break;
        continue;
      }
      const auto timeout = options_.sector_timeout.count() > 0 ? options_.sector_timeout : scanner_.default_timeout();
      const auto t0 = Clock::now();
      auto next = scanner_.next_sector(t0 + timeout);
      if (!next) {
        if (options_.retry.retries(next.error().code) && attempt < options_.retry.attempts && !control_.aborted()) {
          log->warn("station {}: {} (attempt {} of {}; sweeping the station again in {} ms)", i, next.error().describe(), attempt,
                    options_.retry.attempts, backoff.count());
          if (!sweep_again([&] { return control_.wait_for(backoff); })) {
            aborted = true;
            break;
          }
          backoff = options_.retry.next(backoff);
          ++attempt;
          ++summary.retries;
          if (acquire_error) break;
          continue;
        }
        acquire_error = next.error().with_context(attempt > 1 ? fmt::format("station {} (after {} attempts)", i, attempt)
                                                              : fmt::format("station {}", i));
        break;
      }
      if (!*next) break;  // the sweep is complete
      if ((*next)->index < skip) {
        ++discarded;
        continue;
      }
      sector_times.push_back(seconds_since(t0));
      next_index = (*next)->index + 1;
      PointSector sector = std::move(**next);
      sector.station = i;
      auto split = split_truth(sector.points);
      sector.points = std::move(split.data);
      // What processing sees live is what the sector file holds (and a re-run reads back).
      formats::round_to_stored_precision(sector.points);
      station_points += sector.points.size();
      acquired_ += 1;
      SectorItem item{i, std::make_shared<const PointSector>(std::move(sector)), std::move(split.truth), Clock::now()};
      const auto w0 = Clock::now();
      const auto status = storage.push(std::move(item), options_.queue_timeout);
      wait_times.push_back(seconds_since(w0));
      if (status == QueueStatus::timeout) {
        acquire_error = Error{Errc::resource_exhausted, fmt::format("station {}: storage did not keep up: the queue of {} sectors stayed full for {} ms",
                                                                    i, options_.queue_capacity, options_.queue_timeout.count())};
        break;
      }
    }
    if (acquire_error || aborted) {
      (void)scanner_.stop_scan();
      break;
    }
    if (station_points == 0 && skip == 0) summary.warnings.push_back(fmt::format("station {} ({}) returned no points: is it inside the scene?", i, st.location));
    summary.stations_done = i + 1;
  }
  // 5. Finishing: drain and store what was acquired, merge, release the scanner.
  state_ = RunState::finishing;
  storage.finish();
  std::optional<Error> writer_error = storage.error();
  scanner_.lock_for_run(false);
  summary.queue = storage.counters();
  summary.sectors_stored = stored_.load();
  summary.points_stored = points_.load();
  summary.dropped_returns = dropped_returns;
  std::vector<std::string> files{"run.json", "events.jsonl"};
  for (const auto& f : truth_files) files.push_back(f);
  if (options_.merge && !writer_error) {
    formats::PlyWriteOptions o;
    o.comments = {fmt::format("lithoscan laser scan {}: {} stations, {} sectors", summary.run_id, summary.stations_done, summary.sectors_stored)};
    if (auto r = formats::write_ply(folder / "scan.ply", merged, o); r) {
      files.push_back("scan.ply");
      summary.files.push_back(folder / "scan.ply");
    } else {
      writer_error = r.error();
    }
    if (any_truth) {
      std::string labels = "labels:";
      for (std::size_t k = 0; k < truth_labels.size(); ++k) labels += fmt::format(" {}={}", k, truth_labels[k]);
      o.comments.push_back(labels);
      o.comments.push_back("truth of scan.ply, point for point: x y z noise-free position, true_deviation (m, NaN where undefined)");
      o.comments.push_back(fmt::format("range_noise_m: {}", scanner_.range_noise_m()));
      if (auto r = formats::write_ply(folder / "truth.ply", merged_truth, o); r) {
        files.push_back("truth.ply");
        summary.files.push_back(folder / "truth.ply");
      } else {
        writer_error = r.error();
      }
    }
  }
  summary.wall_s = seconds_since(started);
  auto end = detail::end_of_run(writer_error, acquire_error, aborted, control_.interrupted(),
                                fmt::format("after {} sectors", summary.sectors_stored));
  summary.state = end.state;
  summary.error = std::move(end.error);
  report["state"] = run_state_name(summary.state);
  report["exit_status"] = detail::exit_status(summary.state);
  if (summary.error) report["reason"] = {{"code", errc_name(summary.error->code)}, {"message", summary.error->message}};
  report["ended"] = utc_timestamp(std::chrono::system_clock::now());
  report["wall_s"] = summary.wall_s;
  report["counters"] = {{"stations_planned", summary.stations_planned}, {"stations_done", summary.stations_done},
                        {"sectors_acquired", acquired_.load()},     {"sectors_stored", summary.sectors_stored},
                        {"points_stored", summary.points_stored},   {"dropped_returns", summary.dropped_returns},
                        {"sectors_dropped", summary.queue.dropped}, {"queue_capacity", summary.queue.capacity},
                        {"sectors_resumed_from", first_sector}, {"sectors_swept_again", discarded}, {"retries", summary.retries}, {"pauses", summary.pauses},
                        {"queue_high_water", summary.queue.high_water}, {"queue_push_timeouts", summary.queue.push_timeouts}};
  report["timings"] = {{"acquire_sector", detail::timing_stats(sector_times)},
                       {"queue_wait", detail::timing_stats(wait_times)},
                       {"write_sector", detail::timing_stats(write_times)},
                       {"acquired_to_stored", detail::timing_stats(latency_times)}};
  report["truth_labels"] = truth_labels;
  report["files"] = files;
  detail::conclude_run(summary, std::move(report), folder, events_path,
                       {{"sectors_stored", summary.sectors_stored}, {"points_stored", summary.points_stored}, {"wall_s", summary.wall_s}},
                       publisher, "scan");
  state_ = summary.state;
  return summary;
}

}  // namespace lithoscan::acquisition
