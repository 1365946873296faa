// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/plan.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdlib>

#include <fmt/ranges.h>
#include <nlohmann/json.hpp>
#include "plan_support.hpp"

namespace lithoscan::acquisition {
namespace {

using detail::location_of;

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
      const bool top = candidate.rfind("zstack", 0) == 0 || candidate.rfind("tiles", 0) == 0 ||
                       candidate.rfind("timelapse", 0) == 0 || candidate.rfind("focus_map", 0) == 0;
      return Error{error.code, fmt::format("{}: {}{}", it->second, top ? "" : "settings.", error.message)};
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

// `tiles:` of a plan: a grid or positions, the overlap and the order. Refused here: an overlap outside
// 0..0.5, a grid whose tiles would not overlap (overlap 0), an empty or huge grid. The stage limits and
// whether explicit positions overlap need the instrument: AcquisitionEngine::validate.
Result<TileSpec> parse_tiles(const ConfigNode& t) {
  TileSpec spec;
  spec.location = location_of(t);
  if (!t.is_map()) return fail(t.error(Errc::parse_error, "expected a map: {grid: [columns, rows], overlap, order} or {positions: [[x_um, y_um], ...]}"));
  LITHOSCAN_TRY(t.check_keys({"grid", "positions", "overlap", "order", "centre_um", "home"}));
  auto home = t.get_or<bool>("home", false);
  if (!home) return fail(home.error());
  spec.home = *home;
  const bool grid = t.has("grid"), positions = t.has("positions");
  if (grid == positions) return fail(t.error(Errc::invalid_argument, "give either grid: [columns, rows] or positions: [[x_um, y_um], ...]"));
  if (grid) {
    auto g = t.child("grid");
    auto v = g->as_list<std::int64_t>();
    if (!v) return fail(v.error());
    if (v->size() != 2 || (*v)[0] < 1 || (*v)[1] < 1 || (*v)[0] > 1000 || (*v)[1] > 1000) {
      return fail(g->error(Errc::invalid_argument, "expected [columns, rows], each 1 to 1000"));
    }
    spec.columns = static_cast<std::uint32_t>((*v)[0]);
    spec.rows = static_cast<std::uint32_t>((*v)[1]);
  } else {
    auto n = t.child("positions");
    if (!n->is_sequence()) return fail(n->error(Errc::parse_error, "expected a list of [x_um, y_um]"));
    for (std::size_t i = 0; i < n->size(); ++i) {
      auto item = n->element(i);
      auto v = item.as_list<double>();
      if (!v) return fail(v.error());
      if (v->size() != 2 || !std::isfinite((*v)[0]) || !std::isfinite((*v)[1])) {
        return fail(item.error(Errc::invalid_argument, fmt::format("tile {}: expected [x_um, y_um]", i)));
      }
      spec.positions.push_back({(*v)[0], (*v)[1]});
    }
    if (spec.positions.empty()) return fail(n->error(Errc::invalid_argument, "at least one position is needed"));
    if (spec.positions.size() > 100000) return fail(n->error(Errc::invalid_argument, "more than 100000 tiles"));
  }
  if (auto o = t.optional_child("overlap")) {
    auto v = o->as<double>();
    if (!v) return fail(v.error());
    if (!(*v >= 0.0 && *v <= 0.5)) {
      return fail(o->error(Errc::invalid_argument, fmt::format("overlap {:g} is out of range (limits: 0 to 0.5 of the field)", *v)));
    }
    if (grid && *v == 0.0) {
      return fail(o->error(Errc::invalid_argument,
                           "overlap 0: the tiles would not overlap (stitching needs a shared strip; limits: more than 0 up to 0.5)"));
    }
    spec.overlap = *v;
  }
  if (auto o = t.optional_child("order")) {
    auto v = o->as<std::string>();
    if (!v) return fail(v.error());
    if (*v != "snake" && *v != "raster") return fail(o->error(Errc::invalid_argument, fmt::format("'{}' is not an order (allowed: snake, raster)", *v)));
    spec.snake = *v == "snake";
  }
  if (auto c = t.optional_child("centre_um")) {
    auto v = c->as_list<double>();
    if (!v) return fail(v.error());
    if (v->size() != 2) return fail(c->error(Errc::invalid_argument, "expected [x_um, y_um]"));
    spec.centre_um = {(*v)[0], (*v)[1]};
  }
  return spec;
}

Result<TimelapseSpec> parse_timelapse(const ConfigNode& t) {
  TimelapseSpec spec;
  spec.location = location_of(t);
  if (!t.is_map()) return fail(t.error(Errc::parse_error, "expected a map: {every_s, count}"));
  LITHOSCAN_TRY(t.check_keys({"every_s", "count"}));
  auto every = t.child("every_s");
  if (!every) return fail(every.error());
  auto e = every->as<double>();
  if (!e) return fail(e.error());
  if (!(*e > 0.0) || *e > 30.0 * 86400.0) {
    return fail(every->error(Errc::invalid_argument, fmt::format("{:g} s is out of range (limits: more than 0 up to 30 days)", *e)));
  }
  spec.every_s = *e;
  auto count = t.child("count");
  if (!count) return fail(count.error());
  auto c = count->as<std::int64_t>();
  if (!c) return fail(c.error());
  if (*c < 1 || *c > 100000) return fail(count->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 1 to 100000)", *c)));
  spec.count = static_cast<std::uint32_t>(*c);
  return spec;
}

Result<FocusMapSpec> parse_focus_map(const ConfigNode& t) {
  FocusMapSpec spec;
  spec.location = location_of(t);
  if (!t.is_map()) return fail(t.error(Errc::parse_error, "expected a map: {method: reflection_peak, points, range_um, step_um}"));
  LITHOSCAN_TRY(t.check_keys({"method", "points", "range_um", "step_um"}));
  if (auto m = t.optional_child("method")) {
    auto v = m->as<std::string>();
    if (!v) return fail(v.error());
    if (*v != "reflection_peak") return fail(m->error(Errc::invalid_argument, fmt::format("'{}' is not a method (allowed: reflection_peak)", *v)));
  }
  if (auto n = t.optional_child("points")) {
    auto v = n->as<std::int64_t>();
    if (!v) return fail(v.error());
    if (*v < 1 || *v > 100) return fail(n->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 1 to 100)", *v)));
    spec.points = static_cast<std::uint32_t>(*v);
  }
  if (auto r = t.optional_child("range_um")) {
    auto v = r->as_list<double>();
    if (!v) return fail(v.error());
    if (v->size() != 2 || (*v)[0] >= (*v)[1] || (*v)[1] - (*v)[0] > 2000.0) {
      return fail(r->error(Errc::invalid_argument, "expected [below, above] um around the nominal focus, below < above, at most 2000 um apart"));
    }
    spec.range_um = {(*v)[0], (*v)[1]};
  }
  if (auto s = t.optional_child("step_um")) {
    auto v = s->as<double>();
    if (!v) return fail(v.error());
    if (!(*v > 0.0) || *v > 100.0) return fail(s->error(Errc::invalid_argument, fmt::format("{:g} um is out of range (limits: more than 0 up to 100 um)", *v)));
    spec.step_um = *v;
  }
  if ((spec.range_um[1] - spec.range_um[0]) / spec.step_um > 2000.0) {
    return fail(t.error(Errc::invalid_argument, "more than 2000 focus positions per point (a larger step_um or a smaller range_um)"));
  }
  return spec;
}

}  // namespace

std::vector<std::array<double, 2>> TileSpec::layout(double field_x_um, double field_y_um) const {
  if (!positions.empty()) return positions;
  std::vector<std::array<double, 2>> out;
  const double dx = field_x_um * (1.0 - overlap), dy = field_y_um * (1.0 - overlap);
  for (std::uint32_t r = 0; r < rows; ++r) {
    for (std::uint32_t i = 0; i < columns; ++i) {
      const std::uint32_t c = snake && r % 2 == 1 ? columns - 1 - i : i;
      out.push_back({centre_um[0] + (static_cast<double>(c) - 0.5 * (columns - 1)) * dx,
                     centre_um[1] + (static_cast<double>(r) - 0.5 * (rows - 1)) * dy});
    }
  }
  return out;
}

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
  LITHOSCAN_TRY(doc.check_keys({"kind", "name", "settings", "zstack", "processing", "time_scale", "resume", "output", "tiles",
                                "timelapse", "focus_map"}));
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
  if (auto out = doc.optional_child("output")) {
    auto list = out->as_list<std::string>();
    if (!list) return fail(list.error());
    for (const auto& o : *list) {
      if (o != "ome-tiff" && o != "ome-zarr") return fail(out->error(Errc::invalid_argument, fmt::format("'{}' is not a stack output (ome-tiff, ome-zarr)", o)));
      if (std::count(list->begin(), list->end(), o) > 1) return fail(out->error(Errc::invalid_argument, fmt::format("'{}' is listed twice", o)));
    }
    if (std::find(list->begin(), list->end(), "ome-tiff") == list->end()) {
      return fail(out->error(Errc::invalid_argument, "ome-tiff must be listed: it is always written (the journal and resume read it)"));
    }
    plan.output = std::move(*list);
  }
  if (auto t = doc.optional_child("tiles")) {
    auto tiles = parse_tiles(*t);
    if (!tiles) return fail(tiles.error());
    plan.tiles = std::move(*tiles);
    plan.locations["tiles"] = plan.tiles->location;
  }
  if (auto t = doc.optional_child("timelapse")) {
    auto tl = parse_timelapse(*t);
    if (!tl) return fail(tl.error());
    plan.timelapse = std::move(*tl);
    plan.locations["timelapse"] = plan.timelapse->location;
  }
  if (auto t = doc.optional_child("focus_map")) {
    if (!plan.tiles) return fail(t->error(Errc::invalid_argument, "a focus map needs tiles: (it places each tile's z range)"));
    auto fm = parse_focus_map(*t);
    if (!fm) return fail(fm.error());
    plan.focus_map = std::move(*fm);
    plan.locations["focus_map"] = plan.focus_map->location;
  }
  if (plan.timelapse && std::find(plan.output.begin(), plan.output.end(), "ome-zarr") != plan.output.end()) {
    return fail(doc.child("output")->error(Errc::invalid_argument, "ome-zarr is not written for time series yet (each stack is its own "
                                                                   "OME-TIFF); a tile scan writes its fused mosaic as fused.ome.zarr with "
                                                                   "processing: [stitch]"));
  }
  if (plan.tiles && std::find(plan.output.begin(), plan.output.end(), "ome-zarr") != plan.output.end() &&
      std::none_of(plan.processing.begin(), plan.processing.end(), [](const StepSpec& spec) { return spec.name == "stitch"; })) {
    // The tiles stay OME-TIFFs (the journal and resume read them); the OME-Zarr of a tile scan is its
    // fused mosaic, which the stitch step writes.
    return fail(doc.child("output")->error(Errc::invalid_argument, "ome-zarr of a tile scan is its fused mosaic "
                                                                   "(results/stitch/fused.ome.zarr): add processing: [stitch]"));
  }
  if (plan.timelapse && !plan.processing.empty()) {
    // A tile scan's steps are checked by the processing runner (stitch, and the one-stack steps after
    // it on the fused mosaic); one mosaic per time point is not built yet.
    return fail(doc.child("processing")->error(
        Errc::invalid_argument, "processing during a time series is not supported yet (run lithoscan stitch or lithoscan process "
                                "afterwards on the stored stacks of one time point)"));
  }
  if (static_cast<std::uint64_t>(plan.stacks()) * plan.slices > 100000000ULL) {
    return fail(doc.error(Errc::invalid_argument, fmt::format("{} stacks of {} slices is more than the limit of 1e8 slices",
                                                              plan.stacks(), plan.slices)));
  }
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
  if (p.output != std::vector<std::string>{"ome-tiff"}) j["output"] = p.output;
  if (p.tiles) {
    nlohmann::json t;
    if (p.tiles->positions.empty()) {
      t["grid"] = {p.tiles->columns, p.tiles->rows};
      t["order"] = p.tiles->snake ? "snake" : "raster";
      t["centre_um"] = p.tiles->centre_um;
    } else {
      t["positions"] = p.tiles->positions;
    }
    t["overlap"] = p.tiles->overlap;
    if (p.tiles->home) t["home"] = true;
    j["tiles"] = std::move(t);
  }
  if (p.timelapse) j["timelapse"] = {{"every_s", p.timelapse->every_s}, {"count", p.timelapse->count}};
  if (p.focus_map) {
    j["focus_map"] = {{"method", p.focus_map->method}, {"points", p.focus_map->points}, {"range_um", p.focus_map->range_um},
                      {"step_um", p.focus_map->step_um}};
  }
  return j;
}

}  // namespace lithoscan::acquisition
