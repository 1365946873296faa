// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/sections_dxf.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numbers>
#include <sstream>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

namespace lithoscan::processing::tunnel {
namespace {

using formats::DxfDrawing;
using formats::DxfLine;
using formats::DxfPolyline;
using formats::DxfText;
using formats::DxfVertex;

// The design surface as one polyline with arcs as bulges (pieces of at most 90 degrees).
DxfPolyline sdxf_design_polyline(const TunnelDesign& design, const Eigen::Vector2d& origin) {
  DxfPolyline pl;
  pl.layer = kDxfLayerDesign;
  const auto& prof = design.profile;
  const bool open = prof.open_bottom() && prof.bottom_y().has_value();
  pl.closed = !open;
  const ProfileSegment* last = nullptr;
  for (const auto& seg : prof.design().segments()) {
    if (seg.chord && open) continue;
    if (seg.kind == ProfileSegment::Kind::line) {
      pl.vertices.push_back({origin + seg.a, 0.0});
    } else {
      const double sweep = seg.angle1 - seg.angle0;
      const int n = std::max(1, static_cast<int>(std::ceil(sweep / (0.5 * std::numbers::pi) - 1e-9)));
      const double d = sweep / n;
      for (int i = 0; i < n; ++i) {
        const double a = seg.angle0 + i * d;
        pl.vertices.push_back({origin + seg.center + seg.radius * Eigen::Vector2d(std::cos(a), std::sin(a)), std::tan(d / 4.0)});
      }
    }
    last = &seg;
  }
  if (open && last) pl.vertices.push_back({origin + last->b, 0.0});
  return pl;
}

}  // namespace

std::array<std::string, 3> section_label(const SectionRow& r) {
  return {fmt::format("CH {:.3f} - {:.3f}", r.chainage_start_m, r.chainage_end_m),
          fmt::format("POINTS {}  COVERAGE {:.1f} %  MEAN {:.4f}", r.points, r.coverage_pct, r.mean_deviation_m),
          fmt::format("MAX OVER {:.4f}  UNDER {:.4f}  AREA OVER {:.4f}  UNDER {:.4f} M2", r.max_overbreak_m, r.max_underbreak_m, r.overbreak_area_m2,
                      r.underbreak_area_m2)};
}

DxfDrawing draw_sections(const TunnelDesign& design, std::span<const SectionRow> rows, double step_m, std::span<const LocatedPoint> points,
                         const SectionsDxfOptions& o, SectionsDxfSummary* summary) {
  DxfDrawing dr;
  dr.layers = {{kDxfLayerDesign, 7}, {kDxfLayerAsBuilt, 1}, {kDxfLayerDeviation, 3}, {kDxfLayerDeviationValues, 3}, {kDxfLayerLabels, 7}, {kDxfLayerAxis, 8}};
  SectionsDxfSummary sum;
  const auto& curve = design.profile.design();
  const double total_u = design.profile.surface_length();
  const double bin = o.bin_m > 0 ? o.bin_m : 0.1;
  const auto nb = static_cast<std::size_t>(std::max(1.0, std::ceil(total_u / bin)));
  const auto steps = rows.size();
  const double step = step_m > 0 ? step_m : 1.0;
  // Mean deviation and developed length per (step, bin).
  std::vector<double> dsum(steps * nb, 0.0), usum(steps * nb, 0.0);
  std::vector<std::uint32_t> count(steps * nb, 0);
  if (steps > 0) {
    for (const auto& p : points) {
      const auto k = static_cast<std::size_t>(std::clamp(static_cast<long>(std::floor(static_cast<double>(p.s) / step)), 0L, static_cast<long>(steps) - 1));
      const auto j = static_cast<std::size_t>(std::clamp(static_cast<long>(std::floor(static_cast<double>(p.u) / bin)), 0L, static_cast<long>(nb) - 1));
      dsum[k * nb + j] += static_cast<double>(p.deviation);
      usum[k * nb + j] += static_cast<double>(p.u);
      ++count[k * nb + j];
    }
  }
  const double th = o.text_height_m > 0 ? o.text_height_m : 0.15;
  const double wx = curve.max_x() - curve.min_x(), wy = curve.max_y() - curve.min_y();
  const double pad = std::max(1.0, 0.2 * std::max(wx, wy));
  const double cell_w = wx + 2 * pad, cell_h = wy + 2 * pad + 6 * th;
  const int cols = std::max(1, o.columns);
  const auto gap_bins = static_cast<long>(std::floor(o.max_gap_m / bin + 1e-9));
  for (std::size_t k = 0; k < steps; ++k) {
    const auto col = static_cast<double>(k % static_cast<std::size_t>(cols)), row = static_cast<double>(k / static_cast<std::size_t>(cols));
    const Eigen::Vector2d corner(col * cell_w, -row * cell_h);
    const Eigen::Vector2d origin = corner + Eigen::Vector2d(pad - curve.min_x(), 6 * th + pad - curve.min_y());
    dr.polylines.push_back(sdxf_design_polyline(design, origin));
    dr.lines.push_back({kDxfLayerAxis, origin - Eigen::Vector2d(0.3, 0), origin + Eigen::Vector2d(0.3, 0)});
    dr.lines.push_back({kDxfLayerAxis, origin - Eigen::Vector2d(0, 0.3), origin + Eigen::Vector2d(0, 0.3)});
    const auto label = section_label(rows[k]);
    dr.texts.push_back({kDxfLayerLabels, corner + Eigen::Vector2d(pad, 4.4 * th), 1.2 * th, label[0], DxfText::Align::left});
    dr.texts.push_back({kDxfLayerLabels, corner + Eigen::Vector2d(pad, 2.6 * th), th, label[1], DxfText::Align::left});
    dr.texts.push_back({kDxfLayerLabels, corner + Eigen::Vector2d(pad, 1.0 * th), th, label[2], DxfText::Align::left});
    // As-built polylines.
    DxfPolyline pl;
    pl.layer = kDxfLayerAsBuilt;
    long last = -1;
    auto flush = [&] {
      if (pl.vertices.size() >= 2) {
        ++sum.as_built_polylines;
        sum.as_built_vertices += pl.vertices.size();
        dr.polylines.push_back(pl);
      }
      pl.vertices.clear();
    };
    for (std::size_t j = 0; j < nb; ++j) {
      const auto c = count[k * nb + j];
      if (c == 0) continue;
      if (last >= 0 && static_cast<long>(j) - last - 1 > gap_bins) flush();
      const double mean = dsum[k * nb + j] / c;
      const auto [foot, normal] = curve.at(std::clamp(usum[k * nb + j] / c, 0.0, total_u));
      pl.vertices.push_back({origin + foot + mean * normal, 0.0});
      last = static_cast<long>(j);
    }
    flush();
    // Deviation at stations along the profile.
    const double spacing = o.station_spacing_m > 0 ? o.station_spacing_m : 1.0;
    for (double u = 0.5 * spacing; u <= total_u; u += spacing) {
      const auto j = std::min(nb - 1, static_cast<std::size_t>(std::floor(u / bin)));
      const auto c = count[k * nb + j];
      if (c == 0) continue;
      const double mean = dsum[k * nb + j] / c;
      const auto [foot, normal] = curve.at(u);
      dr.lines.push_back({kDxfLayerDeviation, origin + foot, origin + foot + mean * normal});
      dr.texts.push_back({kDxfLayerDeviationValues, origin + foot + (std::max(mean, 0.0) + 0.1 + th) * normal - Eigen::Vector2d(0, 0.5 * th), th,
                          fmt::format("{:+.3f}", mean), DxfText::Align::centre});
      ++sum.stations;
    }
    ++sum.sections;
  }
  if (summary) *summary = sum;
  return dr;
}

Result<std::vector<SectionRow>> read_sections_csv(const std::filesystem::path& file) {
  auto text = read_file(file);
  if (!text) return fail(Errc::not_found, "{}: cannot read sections.csv", file.string());
  std::vector<SectionRow> rows;
  std::istringstream in(*text);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty() || line[0] == '#' || line.starts_with("chainage_start_m")) continue;
    std::vector<double> v;
    std::size_t pos = 0;
    while (pos <= line.size()) {
      const auto next = std::min(line.find(',', pos), line.size());
      const std::string field = line.substr(pos, next - pos);
      char* end = nullptr;
      const double d = std::strtod(field.c_str(), &end);
      if (field.empty() || end != field.c_str() + field.size()) {
        return fail(Errc::parse_error, "{}:{}: '{}' is not a number", file.string(), number, field.substr(0, 40));
      }
      v.push_back(d);
      pos = next + 1;
    }
    if (v.size() != 11) return fail(Errc::parse_error, "{}:{}: expected 11 columns, got {}", file.string(), number, v.size());
    SectionRow r;
    r.chainage_start_m = v[0];
    r.chainage_end_m = v[1];
    r.points = static_cast<std::uint64_t>(v[2]);
    r.coverage_pct = v[3];
    r.max_overbreak_m = v[4];
    r.max_underbreak_m = v[5];
    r.mean_deviation_m = v[6];
    r.overbreak_area_m2 = v[7];
    r.underbreak_area_m2 = v[8];
    r.overbreak_volume_m3 = v[9];
    r.underbreak_volume_m3 = v[10];
    rows.push_back(r);
  }
  return rows;
}

Result<SectionsDxfSummary> write_sections_dxf(const std::filesystem::path& file, const TunnelDesign& design, double step_m,
                                              const std::filesystem::path& out, const SectionsDxfOptions& options) {
  auto rows = read_sections_csv(out / "sections.csv");
  if (!rows) return fail(rows.error());
  auto cloud = formats::read_point_cloud(out / "deviation.ply");
  if (!cloud) return fail(cloud.error());
  std::vector<LocatedPoint> located;
  std::vector<FilterReason> reasons;
  model_filter(design, cloud->cloud.points, std::numeric_limits<double>::max(), located, reasons);
  std::size_t n = 0;
  for (std::size_t i = 0; i < located.size(); ++i) {
    if (reasons[i] == FilterReason::kept) located[n++] = located[i];
  }
  located.resize(n);
  SectionsDxfSummary summary;
  const auto drawing = draw_sections(design, *rows, step_m, located, options, &summary);
  LITHOSCAN_TRY(formats::write_dxf(file, drawing));
  return summary;
}

}  // namespace lithoscan::processing::tunnel
