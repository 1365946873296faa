// SPDX-License-Identifier: GPL-3.0-or-later
// Plans: what a run should do. ZStackPlan is read from YAML (a file, or the daemon's JSON body, which
// is the same document). Syntax and type errors name the file, line and key; range checks against the
// instrument happen later, in ConfocalMicroscope::validate, and locate() points them back at the plan.
//
//   kind: zstack
//   settings: {objective: 20x, laser_nm: 488, format: 512, scan_hz: 400,
//              channels: [fluorescence, reflection, transmission]}
//   zstack: {start_um: 0.0, step_um: 1.0, slices: 40}     # or end_um instead of slices
//   processing: [summary, {reconstruct: {method: mc}}]   # steps, bare or with parameters
//   time_scale: 1.0                                       # simulators only (also scales a time series' interval)
//   tiles: {grid: [4, 3], overlap: 0.10, order: snake}    # a tile scan (or positions: [[x_um, y_um], ...])
//   timelapse: {every_s: 600, count: 12}                  # a time series of the stack or the tile scan
//   focus_map: {method: reflection_peak, points: 5}       # the sample surface under the tiles, a fitted plane
#pragma once

#include <array>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/step_spec.hpp"
#include "lithoscan/hal/microscope.hpp"

namespace lithoscan::acquisition {

// A tile scan: the stage moves the sample under the objective, one z-stack per tile. Either a grid
// (columns x rows around `centre_um`, neighbours `overlap` of the field apart, visited row by row:
// raster, or every other row backwards: snake) or explicit tile centres (`positions`). Sample
// coordinates in um (along the image axes; the stage's calibration, hal/stage_calibration.hpp, turns
// them into stage moves: the identity without one); the field size comes from the objective, zoom and
// format (engine validation).
struct TileSpec {
  std::uint32_t columns = 0, rows = 0;        // grid (0 x 0 when positions are given)
  double overlap = 0.10;                      // share of the field shared by neighbours (0 < overlap <= 0.5)
  bool snake = true;                          // order: snake (true) or raster
  std::array<double, 2> centre_um{0.0, 0.0};  // the grid's centre (sample coordinates)
  std::vector<std::array<double, 2>> positions;
  bool home = false;                          // home the stage first unless it is homed already
  std::string location;                       // "plan.yaml:7", for the engine's refusals

  [[nodiscard]] std::uint32_t count() const noexcept {
    return positions.empty() ? columns * rows : static_cast<std::uint32_t>(positions.size());
  }
  // The nominal tile centres in acquisition order for a field of field_x_um x field_y_um.
  [[nodiscard]] std::vector<std::array<double, 2>> layout(double field_x_um, double field_y_um) const;
};

// A time series: the whole stack (or tile scan) `count` times, one every `every_s` seconds (from the
// start of the first; a time point that takes longer starts the next at once).
struct TimelapseSpec {
  double every_s = 0.0;
  std::uint32_t count = 1;
  std::string location;
};

// A focus map of a tile scan: the sample surface found at `points` tiles as the peak of the mean
// reflection signal over a focus sweep (range_um around the nominal focus, step_um apart), a plane
// z = a + b x + c y fitted to them, and each tile's z range shifted by the plane at its centre. Measured
// once, at the start of the run (focus_map.json keeps it for a resumed run).
struct FocusMapSpec {
  std::string method = "reflection_peak";
  std::uint32_t points = 5;
  std::array<double, 2> range_um{-50.0, 50.0};
  double step_um = 2.0;
  std::string location;
};

struct ZStackPlan {
  std::string name;                    // optional label
  hal::MicroscopeSettings settings;
  double start_um = 0.0;
  double step_um = 1.0;
  std::uint32_t slices = 40;
  std::vector<StepSpec> processing;    // steps on the slices as they are stored, with their parameters
  std::optional<double> time_scale;
  bool resume_after_crash = true;      // daemon: continue an interrupted run from its next slice
  // Stack files written as slices are stored: "ome-tiff" (always: the journal and resume read it) and
  // optionally "ome-zarr" (stack.ome.zarr beside stack.ome.tif).
  std::vector<std::string> output{"ome-tiff"};
  // "plan.yaml:4" for each settings key that was given ("laser_nm", "format", ...), for locate().
  std::map<std::string, std::string> locations;
  // Tile scan and time series (absent: one z-stack where the stage is, as before).
  std::optional<TileSpec> tiles;
  std::optional<TimelapseSpec> timelapse;
  std::optional<FocusMapSpec> focus_map;  // tile scans only

  // Tiles per time point (1 without tiles), time points (1 without a time series), their product.
  [[nodiscard]] std::uint32_t tile_count() const noexcept { return tiles ? tiles->count() : 1; }
  [[nodiscard]] std::uint32_t time_points() const noexcept { return timelapse ? timelapse->count : 1; }
  [[nodiscard]] std::uint32_t stacks() const noexcept { return tile_count() * time_points(); }
  [[nodiscard]] bool multi_stack() const noexcept { return tiles.has_value() || timelapse.has_value(); }

  [[nodiscard]] double z_at(std::uint32_t slice) const noexcept { return start_um + step_um * slice; }
  [[nodiscard]] double last_z() const noexcept { return z_at(slices == 0 ? 0 : slices - 1); }

  // Prefixes an instrument validation error ("laser_nm: ...") with the plan location of that key.
  [[nodiscard]] Error locate(const Error& error) const;
};

// Processing step names a build supports, to refuse unknown ones while parsing.
struct PlanLimits {
  std::vector<std::string> processing;  // empty: no processing available
  std::uint32_t max_slices = 100000;
};

Result<ZStackPlan> parse_zstack_plan(const ConfigNode& doc, const PlanLimits& limits = {});
// The plan's `processing:` list (absent: empty): each item a step's name (its defaults) or a map of one
// key, the name, to the step's parameters. Every name is checked against limits.processing; the
// parameters are checked by the processing runner, which knows each step's keys.
Result<std::vector<StepSpec>> parse_processing(const ConfigNode& doc, const PlanLimits& limits);
// The list as a plan writes it (bare names where a step has no parameters).
nlohmann::json to_json(const std::vector<StepSpec>& steps);
Result<ZStackPlan> load_zstack_plan(const std::filesystem::path& file, const PlanLimits& limits = {});

// "512" -> 512x512, "1024x768" -> 1024 x 768.
Result<std::pair<std::uint32_t, std::uint32_t>> parse_format(std::string_view text);

nlohmann::json to_json(const ZStackPlan& plan);

}  // namespace lithoscan::acquisition
