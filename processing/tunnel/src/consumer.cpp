// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <sstream>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/kdtree.hpp"
#include "lithoscan/processing/tunnel/sections_dxf.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"
#include "lithoscan/core/clock.hpp"
#include "report_parts.hpp"

namespace lithoscan::processing::tunnel {
namespace {

using Clock = std::chrono::steady_clock;

const char* anchor_name(VoxelAnchor a) { return a == VoxelAnchor::origin ? "origin" : "bounding_box"; }

}  // namespace

namespace report_parts {

// The report's mesh quality, under the names and units it has always had.
nlohmann::json face_quality_json(const mesh::Quality& q) {
  return {{"faces", q.faces},
          {"radius_ratio_mean", q.radius_ratio_mean},
          {"radius_ratio_p05", q.radius_ratio_p05},
          {"min_angle_median_deg", q.median_min_angle_deg},
          {"faces_with_angle_below_20deg_pct", 100.0 * q.share_min_angle_below_20},
          {"faces_with_angle_below_10deg_pct", 100.0 * q.share_min_angle_below_10},
          {"area_m2", q.area}};
}

std::vector<std::string> deviation_ply_comments(const ColourRamp& ramp) {
  return {"lithoscan tunnel: points kept by the model filter; deviation = signed distance to the design (m), + over-excavation",
          fmt::format("colour ramp: blue (0,0,255) at {:.4f} m to light blue below 0, yellow at 0 to red (255,0,0) at {:.4f} m", ramp.min,
                      ramp.max)};
}

std::vector<std::string> mesh_ply_comments(const TunnelParams& prm) {
  return {fmt::format("lithoscan tunnel mesh: alpha {:g} m on a {:g} m improved voxel sample{}", prm.alpha_m, prm.voxel_m,
                      prm.optimize ? ", optimised" : ""),
          "vertex colours: mean of the nearest rendered points; deviation per vertex in metres"};
}

SurfaceParams surface_params(const TunnelParams& prm) {
  SurfaceParams sprm;
  sprm.alpha_m = prm.alpha_m;
  sprm.optimize = prm.optimize;
  sprm.hole_max_m = prm.hole_max_m;
  return sprm;
}

void colour_mesh_vertices(TriangleMesh& mesh, const PointCloud& rendered, int neighbours, unsigned workers) {
  const mesh::KdTree tree(rendered.points);
  mesh.colors.resize(mesh.vertices.size());
  const auto k = static_cast<std::size_t>(neighbours);
  parallel_for(
      0, mesh.vertices.size(),
      [&](std::size_t v) {
        std::uint32_t idx[mesh::KdTree::kMaxK];
        const std::size_t found = tree.knn(mesh.vertices[v], k, idx, nullptr);
        int r = 0, g = 0, b = 0;
        for (std::size_t j = 0; j < found; ++j) {
          r += rendered.colors[idx[j]][0];
          g += rendered.colors[idx[j]][1];
          b += rendered.colors[idx[j]][2];
        }
        const int f = static_cast<int>(std::max<std::size_t>(1, found));
        mesh.colors[v] = Rgb{static_cast<std::uint8_t>((r + f / 2) / f), static_cast<std::uint8_t>((g + f / 2) / f),
                             static_cast<std::uint8_t>((b + f / 2) / f)};
      },
      workers == 0 ? default_worker_count() : workers);
}

nlohmann::json mesh_checks_json(const SurfaceResult& surface) {
  nlohmann::json mesh_json = surface.to_json();
  const mesh::Topology topology(surface.mesh);
  mesh_json["manifold"] = mesh::check_manifold(surface.mesh, &topology).to_json();
  mesh_json["quality"] = face_quality_json(mesh::measure_quality(surface.mesh, &topology, {.distribution = true}));
  return mesh_json;
}

nlohmann::json deviation_stats_json(const std::vector<float>& dev, double allowable) {
  nlohmann::json stats;
  const std::size_t n = dev.size();
  if (n == 0) return stats;
  double sum = 0, sum2 = 0, lo = 1e300, hi = -1e300;
  std::uint64_t over = 0, under = 0, over_allowed = 0, under_allowed = 0;
  for (float f : dev) {
    const double d = static_cast<double>(f);
    sum += d;
    sum2 += d * d;
    lo = std::min(lo, d);
    hi = std::max(hi, d);
    over += d > 0 ? 1 : 0;
    under += d < 0 ? 1 : 0;
    over_allowed += d > allowable ? 1 : 0;
    under_allowed += d < -allowable ? 1 : 0;
  }
  return {{"points", n},
          {"min_m", lo},
          {"max_m", hi},
          {"mean_m", sum / static_cast<double>(n)},
          {"rms_m", std::sqrt(sum2 / static_cast<double>(n))},
          {"p01_m", percentile(dev, 1.0)},
          {"p50_m", percentile(dev, 50.0)},
          {"p99_m", percentile(dev, 99.0)},
          {"overbreak_fraction", static_cast<double>(over) / static_cast<double>(n)},
          {"underbreak_fraction", static_cast<double>(under) / static_cast<double>(n)},
          {"beyond_allowable_over", over_allowed},
          {"beyond_allowable_under", under_allowed}};
}

nlohmann::json report_json(const ReportInputs& in) {
  const auto& design = *in.design;
  const auto& prm = *in.params;
  const auto& counts = *in.counts;
  nlohmann::json report;
  report["format"] = "lithoscan-tunnel-report";
  report["version"] = 1;
  report["unit"] = "m";
  report["software"] = {{"name", kProjectName}, {"version", kVersion}};
  report["input"] = prm.input.is_null() ? nlohmann::json::object() : prm.input;
  report["input"]["points_consumed"] = in.consumed;
  report["input"]["sectors"] = in.sectors;
  report["design"] = {{"source", design.source},
                      {"name", design.name},
                      {"length_m", design.length()},
                      {"allowable_error_m", design.allowable_error_m},
                      {"chainage_at_start_m", design.chainage_offset_m},
                      {"axis", design.axis.type_name()},
                      {"profile", design.profile.type() == TunnelProfile::Type::circular    ? "circular"
                                  : design.profile.type() == TunnelProfile::Type::horseshoe ? "horseshoe"
                                                                                             : "polyline"},
                      {"surface_length_m", design.profile.surface_length()}};
  report["parameters"] = {{"allowable_error_m", prm.allowable_error_m.value_or(design.allowable_error_m)},
                          {"filter_factor", prm.filter_factor},
                          {"filter_threshold_m", prm.threshold(design)},
                          {"voxel_m", prm.voxel_m},
                          {"voxel_anchor", anchor_name(prm.voxel_anchor)},
                          {"alpha_m", prm.alpha_m},
                          {"hole_max_m", prm.hole_max_m},
                          {"section_step_m", prm.section_step_m},
                          {"colour_limits", prm.ramp == RampLimits::min_max ? "min_max" : "percentile"},
                          {"colour_percentiles", {prm.ramp_low_pct, prm.ramp_high_pct}},
                          {"colour_neighbours", prm.colour_neighbours},
                          {"stages", {{"model_filter", prm.model_filter}, {"voxel_filter", prm.voxel_filter}, {"mesh", prm.mesh},
                                      {"optimize", prm.optimize}, {"colour_mesh", prm.colour_mesh}}}};
  report["counts"] = {{"input", in.consumed},
                      {"model_filter_kept", counts.kept},
                      {"model_filter_dropped", {{"outside_chainage_span", counts.outside_span},
                                                {"nearest_the_open_bottom", counts.open_bottom},
                                                {"too_far_inside", counts.too_far_inside},
                                                {"too_far_outside", counts.too_far_outside}}},
                      {"deviation_points", in.deviation_points},
                      {"voxel_filter_kept", in.voxel_kept}};
  report["colour_limits_m"] = {{"min", in.ramp.min}, {"max", in.ramp.max}};
  report["deviation"] = *in.stats;
  double vol_over = 0, vol_under = 0;
  for (const auto& r : *in.rows) {
    vol_over += r.overbreak_volume_m3;
    vol_under += r.underbreak_volume_m3;
  }
  report["volumes_m3"] = {{"overbreak", vol_over}, {"underbreak", vol_under}, {"net", vol_over - vol_under}};
  report["map"] = {{"width_px", in.map->width()}, {"height_px", in.map->height()}, {"covered_px", in.map->covered()},
                   {"interpolated_from_mesh_px", in.map_from_mesh}};
  if (in.mesh_json != nullptr && !in.mesh_json->is_null()) report["mesh"] = *in.mesh_json;
  return report;
}

Result<void> write_report(const std::filesystem::path& out, nlohmann::json report, nlohmann::json timings, Outputs& result) {
  report["timings_s"] = std::move(timings);
  std::vector<std::string> names;
  for (const auto& f : result.files) names.push_back(f.filename().string());
  names.push_back("report.json");
  report["files"] = names;
  LITHOSCAN_TRY(write_file_atomic(out / "report.json", report.dump(2) + "\n"));
  result.files.push_back(out / "report.json");
  result.report = std::move(report);
  return {};
}

}  // namespace report_parts

Result<void> validate(const TunnelParams& p) {
  auto positive = [](double v, const char* option, double hi) -> Result<void> {
    if (!(v > 0.0) || !(v <= hi)) return fail(Errc::invalid_argument, "{} must be positive and at most {:g} (got {:g})", option, hi, v);
    return {};
  };
  if (p.allowable_error_m) LITHOSCAN_TRY(positive(*p.allowable_error_m, "--allowable-error", 10.0));
  LITHOSCAN_TRY(positive(p.filter_factor, "--filter-factor", 100.0));
  LITHOSCAN_TRY(positive(p.voxel_m, "--voxel", 10.0));
  LITHOSCAN_TRY(positive(p.alpha_m, "--alpha", 100.0));
  LITHOSCAN_TRY(positive(p.section_step_m, "--section-step", 10000.0));
  LITHOSCAN_TRY(positive(p.hole_max_m, "--hole-max", 1000.0));
  if (p.map_pixel_m < 0.0) return fail(Errc::invalid_argument, "--map-pixel must not be negative");
  if (!(p.map_pixel_deg > 0.0 && p.map_pixel_deg <= 10.0)) return fail(Errc::invalid_argument, "--map-pixel-deg must be in (0, 10]");
  if (!(p.ramp_low_pct >= 0.0 && p.ramp_low_pct < p.ramp_high_pct && p.ramp_high_pct <= 100.0)) {
    return fail(Errc::invalid_argument, "--robust-limits needs 0 <= low < high <= 100 (got {:g} and {:g})", p.ramp_low_pct, p.ramp_high_pct);
  }
  if (p.colour_neighbours < 1 || p.colour_neighbours > static_cast<int>(mesh::KdTree::kMaxK)) {
    return fail(Errc::invalid_argument, "--colour-neighbours must be between 1 and {}", mesh::KdTree::kMaxK);
  }
  return {};
}

namespace report_parts {

Error not_on_design(const ModelFilterCounts& c, double threshold, double length) {
  const double pct = c.input ? 100.0 * static_cast<double>(c.kept) / static_cast<double>(c.input) : 0.0;
  return Error{Errc::invalid_argument,
               fmt::format("the cloud does not lie along the design's axis: only {} of {} points ({:.2f} %) are within {:.3f} m of the "
                           "design surface between chainage 0 and {:.2f} m ({} outside that span, {} farther than the threshold, {} "
                           "nearest the open bottom); check the design's axis and the cloud's coordinate frame",
                           c.kept, c.input, pct, threshold, length, c.outside_span, c.too_far_inside + c.too_far_outside, c.open_bottom)};
}

}  // namespace report_parts

Result<void> check_on_design(const TunnelDesign& design, const TunnelParams& params, std::span<const Eigen::Vector3d> points,
                             std::size_t max_samples) {
  if (!params.model_filter || points.empty()) return {};
  const std::size_t stride = std::max<std::size_t>(1, points.size() / std::max<std::size_t>(1, max_samples));
  std::vector<Eigen::Vector3d> sample;
  for (std::size_t i = 0; i < points.size(); i += stride) sample.push_back(points[i]);
  std::vector<LocatedPoint> loc;
  std::vector<FilterReason> why;
  const auto c = model_filter(design, sample, params.threshold(design), loc, why, params.workers);
  if (static_cast<double>(c.kept) < params.min_on_design_fraction * static_cast<double>(c.input)) {
    return fail(report_parts::not_on_design(c, params.threshold(design), design.length()));
  }
  return {};
}

struct TunnelConsumer::State {
  TunnelDesign design;
  TunnelParams params;
  double threshold = 0.0;
  std::vector<Eigen::Vector3d> pts;
  std::vector<LocatedPoint> loc;
  std::vector<std::uint64_t> index;      // consumed-point index of every kept point
  std::vector<float> intensity;
  bool all_intensity = true;
  std::vector<std::uint8_t> kept_flag;   // per consumed point
  ModelFilterCounts counts;
  std::uint64_t consumed = 0, sectors = 0;
  double filter_s = 0.0;
  EvidenceGrid evidence;
  SectionGrid sections;
  DeviationMap map;
  // Scratch per sector.
  std::vector<LocatedPoint> located;
  std::vector<FilterReason> reasons;

  State(TunnelDesign d, TunnelParams p)
      : design(std::move(d)), params(std::move(p)), threshold(params.threshold(design)), sections(design, params.section_step_m),
        map(design, params.map_pixel_m, params.map_pixel_deg) {
    evidence.cell = 0.25;
    evidence.s0 = 0.0;
    evidence.u0 = 0.0;
    evidence.ns = std::max(1, static_cast<int>(std::ceil(design.length() / evidence.cell)));
    evidence.nu = std::max(1, static_cast<int>(std::ceil(design.profile.design().length() / evidence.cell)));
    evidence.outside.assign(static_cast<std::size_t>(evidence.ns) * static_cast<std::size_t>(evidence.nu), 0);
  }
};

TunnelConsumer::TunnelConsumer(TunnelDesign design, TunnelParams params) : state_(std::make_unique<State>(std::move(design), std::move(params))) {}
TunnelConsumer::~TunnelConsumer() = default;

std::uint64_t TunnelConsumer::points_consumed() const noexcept { return state_->consumed; }
std::uint64_t TunnelConsumer::points_kept() const noexcept { return state_->pts.size(); }

Result<void> TunnelConsumer::consume(const PointSector& sector) {
  auto& st = *state_;
  const auto t0 = Clock::now();
  const auto& cloud = sector.points;
  const std::size_t n = cloud.size();
  const double thr = st.params.model_filter ? st.threshold : std::numeric_limits<double>::max();
  const auto counts = model_filter(st.design, cloud.points, thr, st.located, st.reasons, st.params.workers);
  const bool has_i = cloud.has_intensity();
  if (!has_i && n > 0) st.all_intensity = false;
  st.kept_flag.resize(st.consumed + n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    const auto r = st.reasons[i];
    const bool keep = st.params.model_filter ? r == FilterReason::kept : true;
    if (!keep) {
      if (r == FilterReason::too_far_outside) st.evidence.mark(static_cast<double>(st.located[i].s), static_cast<double>(st.located[i].u));
      continue;
    }
    st.kept_flag[st.consumed + i] = 1;
    st.pts.push_back(cloud.points[i]);
    st.loc.push_back(st.located[i]);
    st.index.push_back(st.consumed + i);
    st.intensity.push_back(has_i ? cloud.intensity[i] : 0.0f);
    if (r == FilterReason::kept) {
      st.sections.add(st.located[i]);
      st.map.add(st.located[i]);
    }
  }
  ModelFilterCounts c = counts;
  if (!st.params.model_filter) {
    c.kept = n;
    c.outside_span = c.open_bottom = c.too_far_inside = c.too_far_outside = 0;
  }
  st.counts.add(c);
  st.consumed += n;
  ++st.sectors;
  st.filter_s += seconds_since(t0);
  return {};
}

Result<std::string> TunnelConsumer::preview_png() const {
  const auto& st = *state_;
  return st.map.render_png(ColourRamp{-st.threshold, st.threshold},
                           fmt::format("LIVE: {} POINTS, {} SECTORS (LIMITS +-{:.3f} M)", st.pts.size(), st.sectors, st.threshold));
}

Result<Outputs> TunnelConsumer::finish(const std::filesystem::path& out, const ProgressCallback& progress) {
  auto& st = *state_;
  auto log = log::get("tunnel");
  const auto& prm = st.params;
  auto tell = [&](const char* stage, double fraction, std::string detail = {}) {
    if (progress) progress(StageProgress{stage, fraction, std::move(detail)});
    log->debug("{} {:.0f} % {}", stage, 100 * fraction, detail);
  };
  if (st.consumed == 0) return fail(Errc::invalid_argument, "the cloud has no points");
  const double on_design = static_cast<double>(st.counts.kept) / static_cast<double>(st.consumed);
  if (prm.model_filter && on_design < prm.min_on_design_fraction) return fail(report_parts::not_on_design(st.counts, st.threshold, st.design.length()));
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the folder: {}", out.string(), ec.message());
  Outputs result;
  nlohmann::json timings;
  timings["model_filter_s"] = st.filter_s;
  const std::size_t n = st.pts.size();

  // Deviation colours.
  auto t0 = Clock::now();
  std::vector<float> dev(n);
  for (std::size_t i = 0; i < n; ++i) dev[i] = st.loc[i].deviation;
  const ColourRamp ramp = ramp_limits(dev, prm.ramp, prm.ramp_low_pct, prm.ramp_high_pct);
  PointCloud rendered;
  rendered.points = st.pts;
  rendered.colors.resize(n);
  for (std::size_t i = 0; i < n; ++i) rendered.colors[i] = ramp(static_cast<double>(dev[i]));
  timings["colour_s"] = seconds_since(t0);
  t0 = Clock::now();
  {
    PointCloud file = rendered;
    file.scalars["deviation"] = dev;
    auto& ch = file.scalars["chainage_m"];
    auto& an = file.scalars["angle_deg"];
    ch.resize(n);
    an.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      ch[i] = static_cast<float>(static_cast<double>(st.loc[i].s) + st.design.chainage_offset_m);
      an[i] = st.loc[i].angle_deg;
    }
    if (st.all_intensity) file.intensity = st.intensity;
    formats::PlyWriteOptions o;
    o.comments = report_parts::deviation_ply_comments(ramp);
    LITHOSCAN_TRY(formats::write_ply(out / "deviation.ply", file, o));
    result.files.push_back(out / "deviation.ply");
  }
  timings["write_deviation_s"] = seconds_since(t0);
  tell("deviation", 1.0, fmt::format("{} points", n));

  // Improved voxel filter.
  t0 = Clock::now();
  std::vector<std::uint32_t> sample;
  if (prm.voxel_filter) {
    sample = improved_voxel_filter(st.pts, prm.voxel_m, prm.voxel_anchor).kept;
  } else {
    sample.resize(n);
    for (std::size_t i = 0; i < n; ++i) sample[i] = static_cast<std::uint32_t>(i);
  }
  timings["voxel_filter_s"] = seconds_since(t0);
  tell("voxel_filter", 1.0, fmt::format("{} points", sample.size()));

  // Reconstruction, optimisation, colours.
  nlohmann::json mesh_json;
  std::uint64_t report_map_from_mesh = 0;
  if (prm.mesh && sample.size() >= 3) {
    t0 = Clock::now();
    std::vector<Eigen::Vector3d> sp(sample.size());
    std::vector<float> ss(sample.size()), su(sample.size()), sd(sample.size());
    for (std::size_t k = 0; k < sample.size(); ++k) {
      const auto i = sample[k];
      sp[k] = st.pts[i];
      ss[k] = st.loc[i].s;
      su[k] = st.loc[i].u;
      sd[k] = st.loc[i].deviation;
    }
    SurfaceInput in{sp, ss, su, sd, &st.design, &st.evidence};
    SurfaceResult surface = reconstruct_surface(in, report_parts::surface_params(prm));
    timings["reconstruct_s"] = surface.triangulate_s + surface.alpha_s;
    timings["optimize_s"] = surface.optimize_s;
    timings["mesh_total_s"] = seconds_since(t0);
    tell("mesh", 1.0, fmt::format("{} faces", surface.mesh.faces.size()));
    if (prm.colour_mesh && !surface.mesh.vertices.empty()) {
      t0 = Clock::now();
      report_parts::colour_mesh_vertices(surface.mesh, rendered, prm.colour_neighbours, prm.workers);
      timings["colour_mesh_s"] = seconds_since(t0);
    }
    t0 = Clock::now();
    formats::PlyWriteOptions o;
    o.comments = report_parts::mesh_ply_comments(prm);
    LITHOSCAN_TRY(formats::write_ply(out / "mesh.ply", surface.mesh, o));
    result.files.push_back(out / "mesh.ply");
    timings["write_mesh_s"] = seconds_since(t0);
    report_map_from_mesh = st.map.fill_from_mesh(surface.mesh, surface.mesh.scalars.at("deviation"));
    mesh_json = report_parts::mesh_checks_json(surface);
  }

  // Sections and the map.
  t0 = Clock::now();
  const auto rows = st.sections.rows();
  LITHOSCAN_TRY(write_sections_csv(out / "sections.csv", rows));
  result.files.push_back(out / "sections.csv");
  timings["sections_s"] = seconds_since(t0);
  t0 = Clock::now();
  auto png = st.map.render_png(ramp, fmt::format("DEVIATION FROM DESIGN{}", st.design.name.empty() ? "" : ": " + st.design.name));
  if (!png) return fail(png.error());
  LITHOSCAN_TRY(write_file_atomic(out / "deviation-map.png", *png));
  result.files.push_back(out / "deviation-map.png");
  timings["map_s"] = seconds_since(t0);

  // Statistics and the report.
  const nlohmann::json stats = report_parts::deviation_stats_json(dev, prm.allowable_error_m.value_or(st.design.allowable_error_m));
  nlohmann::json report = report_parts::report_json({.design = &st.design, .params = &prm, .counts = &st.counts, .consumed = st.consumed,
                                                     .sectors = st.sectors, .deviation_points = n, .voxel_kept = sample.size(),
                                                     .ramp = ramp, .stats = &stats, .rows = &rows, .map = &st.map,
                                                     .map_from_mesh = report_map_from_mesh, .mesh_json = &mesh_json});
  std::error_code truth_ec;
  if (!prm.truth_file.empty() && (!prm.truth_if_present || std::filesystem::exists(prm.truth_file, truth_ec))) {
    t0 = Clock::now();
    auto truth = read_truth(prm.truth_file);
    if (!truth) return fail(truth.error());
    if (truth->label.size() != st.consumed) {
      return fail(Errc::invalid_argument, "{}: the truth has {} points, the cloud {}: --truth must be the truth.ply of the same scan",
                  prm.truth_file.string(), truth->label.size(), st.consumed);
    }
    report["truth"] = truth_metrics(*truth, st.kept_flag, st.index, dev);
    report["truth"]["file"] = prm.truth_file.string();
    timings["truth_s"] = seconds_since(t0);
  }
  LITHOSCAN_TRY(report_parts::write_report(out, std::move(report), std::move(timings), result));
  if (!prm.sections_dxf.empty()) {
    const auto file = prm.sections_dxf.is_absolute() ? prm.sections_dxf : out / prm.sections_dxf;
    auto dxf = write_sections_dxf(file, st.design, prm.section_step_m, out);
    if (!dxf) return fail(dxf.error());
    result.files.push_back(file);
  }
  return result;
}

// ---------------------------------------------------------------------------------------------------

Result<TruthInput> read_truth(const std::filesystem::path& file) {
  auto loaded = formats::read_point_cloud(file);
  if (!loaded) return fail(loaded.error());
  TruthInput t;
  auto& sc = loaded->cloud.scalars;
  auto label = sc.find("label");
  auto dev = sc.find("true_deviation");
  if (label == sc.end() || dev == sc.end()) {
    return fail(Errc::invalid_argument, "{}: not a truth file (needs the per-point properties label and true_deviation)", file.string());
  }
  t.label = std::move(label->second);
  t.true_deviation = std::move(dev->second);
  if (auto th = sc.find("thickness"); th != sc.end()) t.thickness = std::move(th->second);
  for (const auto& c : loaded->comments) {
    if (c.rfind("labels:", 0) == 0) {
      std::istringstream in(c.substr(7));
      for (std::string w; in >> w;) t.label_names.push_back(w.substr(w.find('=') + 1));
    }
    if (c.rfind("range_noise_m:", 0) == 0) t.range_noise_m = std::atof(c.substr(14).c_str());
  }
  if (t.label_names.empty()) t.label_names = {"wall", "floor", "scaffolding", "person", "vehicle", "stray", "face", "outside", "opening"};
  return t;
}

nlohmann::json truth_metrics(const TruthInput& truth, const std::vector<std::uint8_t>& kept, const std::vector<std::uint64_t>& kept_index,
                             const std::vector<float>& kept_deviation) {
  const auto& names = truth.label_names;
  auto is = [&](float label, const char* name) {
    const auto k = static_cast<std::size_t>(label);
    return k < names.size() && names[k] == name;
  };
  auto clutter = [&](float label) {
    for (const char* c : {"floor", "scaffolding", "person", "vehicle", "stray", "face"}) {
      if (is(label, c)) return true;
    }
    return false;
  };
  std::vector<std::uint64_t> total(names.size() + 1, 0), kept_count(names.size() + 1, 0);
  std::uint64_t wall = 0, wall_kept = 0, cl = 0, cl_removed = 0;
  for (std::size_t i = 0; i < truth.label.size(); ++i) {
    const float l = truth.label[i];
    const auto k = std::min(static_cast<std::size_t>(std::max(0.0f, l)), names.size());
    ++total[k];
    kept_count[k] += kept[i];
    if (is(l, "wall")) {
      ++wall;
      wall_kept += kept[i];
    } else if (clutter(l)) {
      ++cl;
      cl_removed += kept[i] ? 0 : 1;
    }
  }
  double sum = 0, sum2 = 0, max_abs = 0;
  std::vector<float> abs_err;
  for (std::size_t k = 0; k < kept_index.size(); ++k) {
    const auto i = kept_index[k];
    if (!is(truth.label[i], "wall") || !std::isfinite(truth.true_deviation[i])) continue;
    const double e = static_cast<double>(kept_deviation[k]) - static_cast<double>(truth.true_deviation[i]);
    sum += e;
    sum2 += e * e;
    max_abs = std::max(max_abs, std::fabs(e));
    abs_err.push_back(static_cast<float>(std::fabs(e)));
  }
  nlohmann::json per = nlohmann::json::object();
  for (std::size_t k = 0; k < names.size(); ++k) {
    if (total[k] == 0) continue;
    per[names[k]] = {{"points", total[k]}, {"kept", kept_count[k]}, {"kept_pct", 100.0 * static_cast<double>(kept_count[k]) / static_cast<double>(total[k])}};
  }
  nlohmann::json j;
  j["labels"] = per;
  j["wall_points"] = wall;
  j["wall_retention_pct"] = wall ? 100.0 * static_cast<double>(wall_kept) / static_cast<double>(wall) : 0.0;
  j["clutter_points"] = cl;
  j["clutter_recall_pct"] = cl ? 100.0 * static_cast<double>(cl_removed) / static_cast<double>(cl) : 100.0;
  const double nerr = static_cast<double>(abs_err.size());
  const double rms = nerr > 0 ? std::sqrt(sum2 / nerr) : 0.0;
  j["deviation_error"] = {{"points", abs_err.size()},
                          {"rms_m", rms},
                          {"mean_m", nerr > 0 ? sum / nerr : 0.0},
                          {"p95_abs_m", percentile(abs_err, 95.0)},
                          {"max_abs_m", max_abs}};
  if (truth.range_noise_m > 0) {
    j["range_noise_m"] = truth.range_noise_m;
    j["deviation_error"]["rms_over_range_noise"] = rms / truth.range_noise_m;
  }
  j["targets"] = {{"clutter_recall_at_least_99_pct", j["clutter_recall_pct"].get<double>() >= 99.0},
                  {"wall_retention_at_least_99_pct", j["wall_retention_pct"].get<double>() >= 99.0},
                  {"deviation_rms_at_most_1_5_noise", truth.range_noise_m > 0 ? nlohmann::json(rms <= 1.5 * truth.range_noise_m) : nlohmann::json(nullptr)}};
  return j;
}

}  // namespace lithoscan::processing::tunnel
