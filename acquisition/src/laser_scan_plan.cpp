// SPDX-License-Identifier: GPL-3.0-or-later
// Laser-scan plans (stations and scanner settings from YAML) and the split of a simulated sector's
// points from its truth.
#include "lithoscan/acquisition/laser_scan.hpp"

#include <algorithm>

#include <fmt/format.h>

#include "lithoscan/hal/ground_truth.hpp"
#include "plan_support.hpp"

namespace lithoscan::acquisition {
namespace {

using detail::location_of;

namespace fs = std::filesystem;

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
      if (!node) return fail(node.error());  // `key:` with no value
      auto text = node->as<std::string>();
      if (!text) return fail(text.error());
      for (const char* p : kStationPoseProperties) {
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

}  // namespace lithoscan::acquisition
