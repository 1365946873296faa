// SPDX-License-Identifier: GPL-3.0-or-later
// What the site engineer reads: sections.csv (per chainage step: the largest over- and under-break,
// mean deviation, over/under-break areas of the section and the volumes between design and surface)
// and deviation-map.png (the surface unrolled: chainage across, angle around the profile up, in the
// colour ramp, with axes and a scale bar). Both come from grids that points are added to one by one,
// so a live scan fills them in sector by sector. Not thread-safe: one thread adds, the same thread reads.
#pragma once

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"

namespace lithoscan::processing::tunnel {

struct SectionRow {
  double chainage_start_m = 0, chainage_end_m = 0;  // as reported (design chainage + chainage_at_start_m)
  std::uint64_t points = 0;
  double coverage_pct = 0;           // cells of the developed surface with data
  double max_overbreak_m = 0;        // largest positive deviation (0 when none)
  double max_underbreak_m = 0;       // largest negative deviation, as a positive number (0 when none)
  double mean_deviation_m = 0;
  double overbreak_area_m2 = 0;      // cross-section area between design and surface, outside / inside,
  double underbreak_area_m2 = 0;     //   averaged over the step
  double overbreak_volume_m3 = 0;    // over the step's length
  double underbreak_volume_m3 = 0;
};

// Deviation accumulated on (s, u) cells: cell_m along the axis and along the developed profile.
class SectionGrid {
 public:
  SectionGrid(const TunnelDesign& design, double step_m, double cell_m = 0.1);
  void add(const LocatedPoint& p) noexcept;
  // Rows of every step; gaps along u shorter than gap_fill_m are interpolated before areas are summed.
  [[nodiscard]] std::vector<SectionRow> rows(double gap_fill_m = 1.0) const;

 private:
  const TunnelDesign* design_;
  double step_, cell_;
  int ns_ = 0, nu_ = 0, steps_ = 0;
  std::vector<double> sum_;
  std::vector<std::uint32_t> count_;
  struct Step {
    std::uint64_t points = 0;
    double sum = 0, max = -1e300, min = 1e300;
  };
  std::vector<Step> step_stats_;
};

Result<void> write_sections_csv(const std::filesystem::path& file, const std::vector<SectionRow>& rows);

// What the map's scale bar says: the deviation map's by default; the thickness map (thickness.hpp)
// puts thickness - minimum into the map and shows the labels + offset.
struct MapLegend {
  std::string quantity = "DEVIATION", unit = "(M)", above = "+ OVER", below = "- UNDER";
  double offset = 0.0;        // added to the values on the scale bar
  bool signed_labels = true;  // "+0.050" rather than "0.050"
};

// Mean deviation per (chainage, angle) pixel for the map.
class DeviationMap {
 public:
  explicit DeviationMap(const TunnelDesign& design, double pixel_m = 0.0, double pixel_deg = 0.25);
  void add(const LocatedPoint& p) noexcept;
  [[nodiscard]] std::uint64_t covered() const noexcept;
  // Pixels without points inside a mesh face take the face's interpolated deviation (far from the
  // stations the scan lines are sparser than the pixels; filled holes appear too). Returns the pixels set.
  std::uint64_t fill_from_mesh(const TriangleMesh& mesh, std::span<const float> vertex_deviation);
  // The map as an RGB PNG with axes, labels and a scale bar for `ramp`.
  [[nodiscard]] Result<std::string> render_png(const ColourRamp& ramp, const std::string& title, const MapLegend& legend = {}) const;
  [[nodiscard]] int width() const noexcept { return nx_; }
  [[nodiscard]] int height() const noexcept { return na_; }
  // The points added so far as bytes, and back into a map of the same design and pixels (a tiled run
  // whose stages run as separate processes: tiler.hpp). restore() fails on another map's bytes.
  [[nodiscard]] std::string state() const;
  Result<void> restore(std::string_view bytes);

 private:
  const TunnelDesign* design_;
  double ds_, da_, a0_, a1_;
  int nx_ = 0, na_ = 0;
  std::vector<float> sum_;
  std::vector<std::uint32_t> count_;
  std::vector<float> from_mesh_;  // NaN, or the mesh's deviation where no point fell
};

}  // namespace lithoscan::processing::tunnel
