// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/plan.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdlib>

#include <fmt/ranges.h>
#include <nlohmann/json.hpp>

namespace lithoscan::acquisition {
namespace {

std::string location_of(const ConfigNode& node) {
  const int line = node.line();
  return line > 0 ? fmt::format("{}:{}", node.source(), line) : node.source();
}

Result<std::uint32_t> parse_u32(std::string_view text) {
  std::uint32_t v = 0;
  auto [p, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || p != text.data() + text.size()) {
    return fail(Errc::invalid_argument, "'{}' is not a whole number of pixels", text);
  }
  return v;
}

}  // namespace

Result<std::pair<std::uint32_t, std::uint32_t>> parse_format(std::string_view text) {
  const auto x = text.find_first_of("xX");
  if (x == std::string_view::npos) {
    auto v = parse_u32(text);
    if (!v) return fail(v.error());
    return std::make_pair(*v, *v);
  }
  auto w = parse_u32(text.substr(0, x));
  if (!w) return fail(w.error());
  auto h = parse_u32(text.substr(x + 1));
  if (!h) return fail(h.error());
  return std::make_pair(*w, *h);
}

Error ZStackPlan::locate(const Error& error) const {
  const auto colon = error.message.find(':');
  if (colon == std::string::npos) return error;
  std::string key = error.message.substr(0, colon);
  const auto dot = key.find('.');
  const std::string head = dot == std::string::npos ? key : key.substr(0, dot);
  for (const auto& candidate : {key, head}) {
    auto it = locations.find(candidate);
    if (it != locations.end()) {
      return Error{error.code, fmt::format("{}: {}{}", it->second, candidate.rfind("zstack", 0) == 0 ? "" : "settings.",
                                           error.message)};
    }
  }
  return error;
}

namespace {

// JSON for a parameter's text: numbers and booleans as such, the rest as strings.
nlohmann::json param_json(const std::string& text) {
  if (text == "true") return true;
  if (text == "false") return false;
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (!text.empty() && end == text.c_str() + text.size() && std::isfinite(v)) {
    if (text.find_first_of(".eE") == std::string::npos && std::abs(v) < 9e15) return static_cast<std::int64_t>(v);
    return v;
  }
  return text;
}

}  // namespace

Result<std::vector<StepSpec>> parse_processing(const ConfigNode& doc, const PlanLimits& limits) {
  auto p = doc.optional_child("processing");
  if (!p) return std::vector<StepSpec>{};
  auto steps = parse_steps(*p);
  if (!steps) return fail(steps.error());
  for (const auto& spec : *steps) {
    if (std::find(limits.processing.begin(), limits.processing.end(), spec.name) == limits.processing.end()) {
      return fail(Errc::invalid_argument, "{}: processing '{}' is not available (available: {})", spec.location, spec.name,
                  limits.processing.empty() ? std::string("none") : fmt::format("{}", fmt::join(limits.processing, ", ")));
    }
  }
  return steps;
}

nlohmann::json to_json(const std::vector<StepSpec>& steps) {
  nlohmann::json out = nlohmann::json::array();
  for (const auto& s : steps) {
    if (s.params.empty()) {
      out.push_back(s.name);
      continue;
    }
    nlohmann::json params = nlohmann::json::object();
    for (const auto& [k, v] : s.params) params[k] = param_json(v);
    out.push_back({{s.name, params}});
  }
  return out;
}

Result<ZStackPlan> parse_zstack_plan(const ConfigNode& doc, const PlanLimits& limits) {
  ZStackPlan plan;
  if (!doc.is_map()) return fail(doc.error(Errc::parse_error, "a plan must be a map (kind, settings, zstack, ...)"));
  LITHOSCAN_TRY(doc.check_keys({"kind", "name", "settings", "zstack", "processing", "time_scale", "resume"}));
  auto kind = doc.get<std::string>("kind");
  if (!kind) return fail(kind.error());
  if (*kind != "zstack") {
    return fail(doc.child("kind")->error(Errc::invalid_argument, fmt::format("'{}' is not a z-stack plan (kind: zstack)", *kind)));
  }
  auto name = doc.get_or<std::string>("name", "");
  if (!name) return fail(name.error());
  plan.name = *name;

  auto settings = doc.child("settings");
  if (!settings) return fail(settings.error());
  LITHOSCAN_TRY(settings->check_keys({"objective", "laser_nm", "laser_power_pct", "format", "scan_hz", "zoom",
                                      "bidirectional", "line_average", "bit_depth", "channels", "detectors"}));
  auto& s = plan.settings;
  for (const auto& key : settings->keys()) {
    if (auto c = settings->child(key)) plan.locations[key] = location_of(*c);  // none for `key:` with no value
  }
  if (auto n = settings->optional_child("objective")) {
    auto v = n->as<std::string>();
    if (!v) return fail(v.error());
    std::string o = *v;
    for (auto& c : o) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (!o.empty() && std::isdigit(static_cast<unsigned char>(o.back()))) o += "x";  // 20 -> 20x
    s.objective = o;
  }
  auto laser = settings->get_or<std::int64_t>("laser_nm", s.laser_nm);
  if (!laser) return fail(laser.error());
  s.laser_nm = *laser;
  if (auto n = settings->optional_child("laser_power_pct")) {
    auto v = n->as<double>();
    if (!v) return fail(v.error());
    s.laser_power_pct = *v;
  }
  if (auto n = settings->optional_child("format")) {
    if (n->is_sequence()) {
      auto v = n->as_list<std::int64_t>();
      if (!v) return fail(v.error());
      if (v->size() != 2 || (*v)[0] < 0 || (*v)[1] < 0 || (*v)[0] > 1000000 || (*v)[1] > 1000000) {
        return fail(n->error(Errc::parse_error, "expected [width, height] in pixels"));
      }
      s.format_x = static_cast<std::uint32_t>((*v)[0]);
      s.format_y = static_cast<std::uint32_t>((*v)[1]);
    } else {
      auto text = n->as<std::string>();
      if (!text) return fail(text.error());
      auto f = parse_format(*text);
      if (!f) return fail(n->error(Errc::parse_error, f.error().message + " (expected 512, 1024, 2048 or WxH)"));
      s.format_x = f->first;
      s.format_y = f->second;
    }
  }
  auto hz = settings->get_or<std::int64_t>("scan_hz", s.scan_hz);
  if (!hz) return fail(hz.error());
  s.scan_hz = *hz;
  auto zoom = settings->get_or<double>("zoom", s.zoom);
  if (!zoom) return fail(zoom.error());
  s.zoom = *zoom;
  auto bidir = settings->get_or<bool>("bidirectional", s.bidirectional);
  if (!bidir) return fail(bidir.error());
  s.bidirectional = *bidir;
  auto avg = settings->get_or<std::int64_t>("line_average", s.line_average);
  if (!avg) return fail(avg.error());
  s.line_average = *avg;
  if (auto n = settings->optional_child("bit_depth")) {
    auto v = n->as<std::int64_t>();
    if (!v) return fail(v.error());
    s.bit_depth = *v;
  }
  if (auto n = settings->optional_child("channels")) {
    auto v = n->as_list<std::string>();
    if (!v) return fail(v.error());
    if (v->empty()) return fail(n->error(Errc::invalid_argument, "at least one channel is needed"));
    s.channels = *v;
  }
  if (auto n = settings->optional_child("detectors")) {
    if (!n->is_map()) return fail(n->error(Errc::parse_error, "expected a map of channel: {gain, offset}"));
    for (const auto& ch : n->keys()) {
      auto d = n->child(ch);
      if (!d) return fail(d.error());  // `name:` with no value
      LITHOSCAN_TRY(d->check_keys({"gain", "offset"}));
      hal::DetectorSettings ds;
      if (auto g = d->optional_child("gain")) {
        auto v = g->as<double>();
        if (!v) return fail(v.error());
        ds.gain = *v;
      }
      if (auto o = d->optional_child("offset")) {
        auto v = o->as<std::int64_t>();
        if (!v) return fail(v.error());
        ds.offset = *v;
      }
      s.detectors[ch] = ds;
      plan.locations["detectors." + hal::canonical_channel(ch)] = location_of(*d);
    }
  }

  auto z = doc.child("zstack");
  if (!z) return fail(z.error());
  LITHOSCAN_TRY(z->check_keys({"start_um", "step_um", "slices", "end_um"}));
  plan.locations["zstack"] = location_of(*z);
  plan.locations["zstack.start_um"] = z->has("start_um") ? location_of(*z->child("start_um")) : location_of(*z);
  auto start = z->get_or<double>("start_um", 0.0);
  if (!start) return fail(start.error());
  plan.start_um = *start;
  auto step_node = z->child("step_um");
  if (!step_node) return fail(step_node.error());
  auto step = step_node->as<double>();
  if (!step) return fail(step.error());
  if (!(*step > 0.0) || *step > 1000.0) {
    return fail(step_node->error(Errc::invalid_argument,
                                 fmt::format("{:g} um is out of range (limits: more than 0 up to 1000 um)", *step)));
  }
  plan.step_um = *step;
  const bool has_slices = z->has("slices"), has_end = z->has("end_um");
  if (has_slices && has_end) return fail(z->error(Errc::parse_error, "give either slices or end_um, not both"));
  if (!has_slices && !has_end) return fail(z->error(Errc::parse_error, "missing key 'slices' (or 'end_um')"));
  if (has_slices) {
    auto n = z->child("slices");
    auto v = n->as<std::int64_t>();
    if (!v) return fail(v.error());
    if (*v < 1 || *v > limits.max_slices) {
      return fail(n->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 1 to {})", *v, limits.max_slices)));
    }
    plan.slices = static_cast<std::uint32_t>(*v);
  } else {
    auto n = z->child("end_um");
    auto end = n->as<double>();
    if (!end) return fail(end.error());
    if (*end < plan.start_um) {
      return fail(n->error(Errc::invalid_argument, fmt::format("end_um {:g} is below start_um {:g}", *end, plan.start_um)));
    }
    const double count = std::floor((*end - plan.start_um) / plan.step_um + 1e-9) + 1.0;
    if (count > limits.max_slices) {
      return fail(n->error(Errc::invalid_argument, fmt::format("{:g} slices is more than the limit of {}", count, limits.max_slices)));
    }
    plan.slices = static_cast<std::uint32_t>(count);
  }

  auto processing = parse_processing(doc, limits);
  if (!processing) return fail(processing.error());
  plan.processing = std::move(*processing);
  if (auto t = doc.optional_child("time_scale")) {
    auto v = t->as<double>();
    if (!v) return fail(v.error());
    if (*v < 0.0 || *v > 100.0) return fail(t->error(Errc::invalid_argument, fmt::format("{:g} is out of range (limits: 0 to 100)", *v)));
    plan.time_scale = *v;
    plan.locations["time_scale"] = location_of(*t);
  }
  auto resume = doc.get_or<bool>("resume", true);
  if (!resume) return fail(resume.error());
  plan.resume_after_crash = *resume;
  return plan;
}

Result<ZStackPlan> load_zstack_plan(const std::filesystem::path& file, const PlanLimits& limits) {
  auto doc = load_config_file(file);
  if (!doc) return fail(doc.error());
  return parse_zstack_plan(*doc, limits);
}

nlohmann::json to_json(const ZStackPlan& p) {
  nlohmann::json s;
  s["objective"] = p.settings.objective;
  s["laser_nm"] = p.settings.laser_nm;
  if (p.settings.laser_power_pct) s["laser_power_pct"] = *p.settings.laser_power_pct;
  s["format"] = {p.settings.format_x, p.settings.format_y};
  s["scan_hz"] = p.settings.scan_hz;
  s["zoom"] = p.settings.zoom;
  s["bidirectional"] = p.settings.bidirectional;
  s["line_average"] = p.settings.line_average;
  if (p.settings.bit_depth) s["bit_depth"] = *p.settings.bit_depth;
  s["channels"] = p.settings.channels;
  if (!p.settings.detectors.empty()) {
    auto& d = s["detectors"];
    for (const auto& [ch, ds] : p.settings.detectors) {
      nlohmann::json o = nlohmann::json::object();
      if (ds.gain) o["gain"] = *ds.gain;
      if (ds.offset) o["offset"] = *ds.offset;
      d[ch] = o;
    }
  }
  nlohmann::json j;
  j["kind"] = "zstack";
  if (!p.name.empty()) j["name"] = p.name;
  j["settings"] = s;
  j["zstack"] = {{"start_um", p.start_um}, {"step_um", p.step_um}, {"slices", p.slices}};
  j["processing"] = to_json(p.processing);
  if (p.time_scale) j["time_scale"] = *p.time_scale;
  j["resume"] = p.resume_after_crash;
  return j;
}

}  // namespace lithoscan::acquisition
