// SPDX-License-Identifier: GPL-3.0-or-later
// Cross sections for CAD (`lithoscan tunnel --sections-dxf FILE`, docs/processing-tunnel.md): one
// section per row of sections.csv (per chainage step), laid out on a sheet in profile coordinates
// (metres, x to the right of the axis, y up), with layers per kind:
//   DESIGN            the design profile (lines, arcs as bulges), without an open bottom
//   AS_BUILT          the measured profile: the mean deviation of the step's points per bin of developed
//                     length along the design, offset along the design normal; broken at gaps
//   DEVIATION         at stations every station_spacing_m of developed length: the line design -> as-built
//   DEVIATION_VALUES  the deviation there, signed, in metres ("+0.123")
//   SECTION_LABELS    the chainage and the row's values of sections.csv
//   AXIS              a cross at the axis (the profile origin) of every section
// The writer (libdxflib) is formats/dxf.hpp; this file only draws.
#pragma once

#include <array>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/formats/dxf.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/tunnel/sections.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"

namespace lithoscan::processing::tunnel {

struct SectionsDxfOptions {
  double bin_m = 0.1;               // as-built: bin of developed length along the design
  double station_spacing_m = 1.0;   // deviation labels along the profile
  double max_gap_m = 0.5;           // as-built polylines break at gaps longer than this
  double text_height_m = 0.15;
  int columns = 5;                  // sections per row of the sheet
};

struct SectionsDxfSummary {
  std::size_t sections = 0, as_built_polylines = 0, as_built_vertices = 0, stations = 0;
};

// Layer names, in the order of the header comment.
inline constexpr const char* kDxfLayerDesign = "DESIGN";
inline constexpr const char* kDxfLayerAsBuilt = "AS_BUILT";
inline constexpr const char* kDxfLayerDeviation = "DEVIATION";
inline constexpr const char* kDxfLayerDeviationValues = "DEVIATION_VALUES";
inline constexpr const char* kDxfLayerLabels = "SECTION_LABELS";
inline constexpr const char* kDxfLayerAxis = "AXIS";

// The drawing of `rows` (chainage steps of step_m from the axis start, as in sections.csv) from located
// points (only points with reason kept count, as in sections.csv).
formats::DxfDrawing draw_sections(const TunnelDesign& design, std::span<const SectionRow> rows, double step_m,
                                  std::span<const LocatedPoint> points, const SectionsDxfOptions& options, SectionsDxfSummary* summary = nullptr);

// The three lines of a section's label (also what the tests compare with sections.csv).
std::array<std::string, 3> section_label(const SectionRow& row);

// sections.csv as written by write_sections_csv (errors name the file and line).
Result<std::vector<SectionRow>> read_sections_csv(const std::filesystem::path& file);

// After TunnelConsumer::finish into `out`: reads out/sections.csv and out/deviation.ply, locates the
// points again and writes the DXF to `file`.
Result<SectionsDxfSummary> write_sections_dxf(const std::filesystem::path& file, const TunnelDesign& design, double step_m,
                                              const std::filesystem::path& out, const SectionsDxfOptions& options = {});

}  // namespace lithoscan::processing::tunnel
