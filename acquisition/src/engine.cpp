// SPDX-License-Identifier: GPL-3.0-or-later
// The z-stack engine: the z-stack as a kind of run (the unit is a slice: every channel at one z,
// stored in stack.ome.tif, and in stack.ome.zarr when the plan's output lists ome-zarr) on the one
// run skeleton of run_skeleton.hpp.
#include "lithoscan/acquisition/engine.hpp"

#include <algorithm>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/ome_zarr.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "lithoscan/hal/registry.hpp"
#include "run_skeleton.hpp"

#include <queue>

namespace lithoscan::acquisition {
namespace {

using detail::Clock;
namespace fs = std::filesystem;

struct SliceItem {
  std::uint32_t index = 0;  // across the stacks of a tile scan or time series: stack x slices + z_index
  std::uint32_t stack = 0;
  std::uint32_t z_index = 0;
  std::optional<std::pair<double, double>> xy_um;  // the stage's reported position (tile scans)
  double z_um = 0;
  double delta_t_s = 0;
  Clock::time_point acquired_at;
  std::shared_ptr<const FrameSet> frames;
};

// A stored slice's event data and its external references (one page a channel in `file`): the same for a
// single stack and a tile scan's stacks, which add their own keys.
struct SliceEvent {
  nlohmann::json data;
  nlohmann::json external;
};
SliceEvent slice_event(const SliceItem& item, std::uint32_t planned, double write_s, const std::string& file,
                       const std::vector<std::string>& channels, std::chrono::system_clock::time_point now) {
  SliceEvent e{{{"slice", item.index},
                {"z_um", item.z_um},
                {"slices_stored", item.index + 1},
                {"slices_planned", planned},
                {"stored_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(now.time_since_epoch()).count()},
                {"delta_t_s", item.delta_t_s},
                {"write_s", write_s},
                {"recovered", false},
                {"file", file}},
               nlohmann::json::object()};
  for (std::size_t c = 0; c < channels.size(); ++c) {
    e.external[channels[c]] = {{"page", c + channels.size() * item.z_index}, {"channel", channels[c]}, {"slice", item.z_index}};
  }
  return e;
}

formats::OmeMetadata stack_metadata(const ValidatedPlan& v, const fs::path& folder, const std::string& profile_name,
                                    std::chrono::system_clock::time_point started) {
  const ZStackPlan& plan = v.plan;
  const hal::ValidatedSettings& vs = v.settings;
  formats::OmeMetadata meta;
  meta.image_name = plan.name.empty() ? folder.filename().string() : plan.name;
  meta.width = vs.settings.format_x;
  meta.height = vs.settings.format_y;
  meta.pixel_type = vs.pixel_type;
  meta.significant_bits = static_cast<std::uint8_t>(vs.bit_depth);
  meta.voxel = VoxelSize{vs.pixel_size_um, vs.pixel_size_y_um, plan.step_um};
  for (const auto& ch : vs.settings.channels) {
    const bool fluorescence = ch != "transmission";
    meta.channels.push_back({ch, fluorescence ? std::optional<double>(static_cast<double>(vs.settings.laser_nm)) : std::nullopt});
  }
  meta.acquisition_date = started;
  meta.microscope_model = profile_name.empty() ? std::string("Lithoscan instrument") : profile_name;
  meta.objective_name = vs.objective.name;
  meta.objective_magnification = vs.objective.magnification;
  meta.objective_na = vs.objective.numerical_aperture;
  meta.objective_immersion = vs.objective.immersion;
  meta.laser_nm = static_cast<double>(vs.settings.laser_nm);
  meta.annotations = {{"scan_hz", std::to_string(vs.settings.scan_hz)},
                      {"zoom", fmt::format("{:g}", vs.settings.zoom)},
                      {"format", fmt::format("{}x{}", vs.settings.format_x, vs.settings.format_y)},
                      {"bidirectional", vs.settings.bidirectional ? "true" : "false"},
                      {"line_average", std::to_string(vs.settings.line_average)},
                      {"bit_depth", std::to_string(vs.bit_depth)},
                      {"z_start_um", fmt::format("{:g}", plan.start_um)},
                      {"software", fmt::format("{} {}", kProjectName, kVersion)}};
  return meta;
}

// tiles/t000_tile003.ome.tif: stack s of a tile scan or time series (relative to the run folder).
std::string stack_file(std::uint32_t stack, std::uint32_t tiles) {
  return fmt::format("tiles/t{:03}_tile{:03}.ome.tif", stack / tiles, stack % tiles);
}

// The refusals of a tile scan or time series that need the instrument: a stage, every tile inside its
// travel, explicit tiles that overlap a neighbour, a time series whose interval holds one time point.
Result<void> validate_stacks(const ZStackPlan& plan, const hal::ConfocalMicroscope& microscope, ValidatedPlan& out) {
  const hal::ValidatedSettings& vs = out.settings;
  const double field_x = vs.pixel_size_um * vs.settings.format_x, field_y = vs.pixel_size_y_um * vs.settings.format_y;
  const auto& focus = microscope.focus();
  const double frame_s = std::chrono::duration<double>(vs.frame_time).count();
  const double slice_s = frame_s + plan.step_um / focus.speed_um_s() + focus.settle_ms() / 1000.0;
  double stack_s = plan.slices * slice_s + std::fabs(plan.last_z() - plan.start_um) / focus.speed_um_s();
  double pass_s = stack_s;
  if (plan.tiles) {
    const hal::XyStage* stage = microscope.stage();
    if (stage == nullptr) {
      return fail(Errc::invalid_argument, "tiles: the instrument has no xy_stage device (a tile scan needs one; see docs/hardware.md)");
    }
    // Tile centres are sample coordinates (the image axes); the stage calibration turns them into stage
    // moves. A real stage without one would place its tiles rotated, flipped or scaled: refused.
    const auto calibration = stage->calibration();
    if (!calibration && stage->needs_calibration()) {
      return fail(Errc::invalid_argument, "tiles: the xy stage '{}' has no stage-to-image calibration, so its tiles cannot be placed; "
                  "run `lithoscan calibrate-stage --profile PROFILE` (it writes the file the stage's `calibration:` key names; "
                  "docs/hardware.md \"Stage calibration\")", stage->name());
    }
    out.stage_calibration = calibration.value_or(hal::StageCalibration{});
    out.tile_positions = plan.tiles->layout(field_x, field_y);
    const auto& t = out.tile_positions;
    for (const auto& p : t) out.stage_positions.push_back(out.stage_calibration.to_stage(p[0], p[1]));
    for (std::size_t i = 0; i < t.size(); ++i) {
      const auto& sp = out.stage_positions[i];
      const bool x_out = sp[0] < stage->x_min_um() || sp[0] > stage->x_max_um();
      const bool y_out = sp[1] < stage->y_min_um() || sp[1] > stage->y_max_um();
      if (x_out || y_out) {
        return fail(Errc::invalid_argument, "tiles: tile {} at ({:g}, {:g}) um leaves the stage travel ({} limits: {:g} to {:g} um; "
                    "a {:.0f} x {:.0f} um field{})", i, t[i][0], t[i][1], x_out ? "x_um" : "y_um",
                    x_out ? stage->x_min_um() : stage->y_min_um(), x_out ? stage->x_max_um() : stage->y_max_um(), field_x, field_y,
                    out.stage_calibration.identity() ? "" : fmt::format("; stage position ({:g}, {:g}) um", sp[0], sp[1]));
      }
    }
    // Every tile overlaps another, and all of them hang together (a grid does by construction).
    if (t.size() > 1) {
      auto overlap = [&](std::size_t a, std::size_t b) {
        return std::fabs(t[a][0] - t[b][0]) < field_x && std::fabs(t[a][1] - t[b][1]) < field_y;
      };
      std::vector<bool> reached(t.size(), false);
      std::queue<std::size_t> next;
      next.push(0);
      reached[0] = true;
      while (!next.empty()) {
        const std::size_t a = next.front();
        next.pop();
        for (std::size_t b = 0; b < t.size(); ++b) {
          if (!reached[b] && overlap(a, b)) {
            reached[b] = true;
            next.push(b);
          }
        }
      }
      for (std::size_t i = 0; i < t.size(); ++i) {
        if (!reached[i]) {
          return fail(Errc::invalid_argument, "tiles: tile {} at ({:g}, {:g}) um does not overlap the mosaic of tile 0 (the field is "
                      "{:.1f} x {:.1f} um; neighbours must be closer than that to be stitched)", i, t[i][0], t[i][1], field_x, field_y);
        }
      }
    }
    // One pass: the stacks and the stage moves between them (the longer axis at the stage's speed).
    pass_s = 0.0;
    const auto& st = out.stage_positions;
    std::array<double, 2> at = st.front();
    for (const auto& p : st) {
      pass_s += stack_s + std::max(std::fabs(p[0] - at[0]), std::fabs(p[1] - at[1])) / stage->speed_um_s() + stage->settle_ms() / 1000.0;
      at = p;
    }
    pass_s += std::max(std::fabs(st.front()[0] - at[0]), std::fabs(st.front()[1] - at[1])) / stage->speed_um_s();
  }
  if (plan.focus_map) {
    const auto& fm = *plan.focus_map;
    const hal::Detector* reflection = microscope.detector("reflection");
    if (reflection == nullptr || !reflection->enabled()) {
      return fail(Errc::invalid_argument, "focus_map: the instrument has no enabled reflection detector (the surface is found as the "
                  "peak of the reflection signal)");
    }
    for (const double z : {fm.range_um[0], fm.range_um[1]}) {
      if (z < focus.min_um() || z > focus.max_um()) {
        return fail(Errc::invalid_argument, "focus_map: the sweep to {:g} um leaves the focus travel (position_um limits: {:g} to {:g} um)",
                    z, focus.min_um(), focus.max_um());
      }
    }
    // (measured once, at the start of the run: not part of a time point's estimate)
  }
  out.stack_estimate_s = pass_s;
  if (plan.timelapse && plan.timelapse->count > 1 && plan.timelapse->every_s < pass_s) {
    return fail(Errc::invalid_argument, "timelapse: every_s {:g} s is shorter than one time point (an estimated {:.1f} s: {} tile{} of {} "
                "slices at {:.3f} s per slice; limit: every_s >= {:.1f} s)", plan.timelapse->every_s, pass_s, plan.tile_count(),
                plan.tile_count() == 1 ? "" : "s", plan.slices, slice_s, std::ceil(pass_s * 10.0) / 10.0);
  }
  return {};
}

}  // namespace

// The z-stack as a kind of run.
class AcquisitionEngine::Slices final : public detail::RunUnits<SliceItem> {
 public:
  Slices(AcquisitionEngine& engine, const ZStackPlan& plan, RunSummary& summary)
      : engine_(engine), microscope_(engine.microscope_), options_(engine.options_), plan_in_(plan), summary_(summary) {}

  std::string_view engine_name() const override { return "engine"; }
  std::string_view run_word() const override { return "run"; }
  std::string_view unit_plural() const override { return "slices"; }

  Result<void> validate(const fs::path& folder, bool resume) override {
    engine_.planned_ = engine_.acquired_ = engine_.stored_ = engine_.retries_ = 0;
    engine_.tile_ = engine_.time_point_ = 0;
    engine_.tiles_ = engine_.time_points_ = 1;
    auto v = engine_.validate(plan_in_);
    if (!v) return fail(v.error());
    validated_ = std::move(*v);
    multi_ = validated_.plan.multi_stack();
    tiles_ = validated_.plan.tile_count();
    stack_path_ = folder / (multi_ ? "tiles" : "stack.ome.tif");
    zarr_path_ = folder / "stack.ome.zarr";
    const auto& out = validated_.plan.output;
    with_zarr_ = !multi_ && std::find(out.begin(), out.end(), "ome-zarr") != out.end();
    std::error_code ec;
    if (resume && !fs::exists(stack_path_, ec)) {
      return fail(Errc::not_found, "{}: nothing to resume (no {})", folder.string(), multi_ ? "tiles/" : "stack.ome.tif");
    }
    return {};
  }
  // With the OME-Zarr: its worst case too (incompressible pixels, the pyramid adds up to 1/3).
  double planned_bytes() const override {
    return static_cast<double>(validated_.planned_bytes) * (with_zarr_ ? 1.0 + 4.0 / 3.0 : 1.0) * options_.disk_margin;
  }

  Result<void> apply() override {
    const ZStackPlan& plan = validated_.plan;
    if (auto r = microscope_.apply(plan.settings, plan.start_um, plan.last_z(), plan.step_um); !r) return fail(plan.locate(r.error()));
    if (plan.time_scale) return microscope_.scan_head().set("time_scale", *plan.time_scale);
    return {};
  }

  Result<void> open(detail::RunContext& run) override {
    const ZStackPlan& plan = validated_.plan;
    const hal::ValidatedSettings& vs = validated_.settings;
    if (multi_) return open_stacks(run);
    const auto meta = stack_metadata(validated_, run.folder, options_.profile_name, run.started_wall);
    auto opened = run.resume ? formats::OmeTiffWriter::open_existing(stack_path_, options_.fsync)
                             : formats::OmeTiffWriter::create(stack_path_, meta, plan.slices, formats::TiffFlavour::automatic,
                                                              options_.fsync);
    if (!opened) return fail(opened.error());
    writer_.emplace(std::move(*opened));
    if (run.resume) {
      const auto& m = writer_->metadata();
      if (m.width != meta.width || m.height != meta.height || m.pixel_type != meta.pixel_type || m.channels.size() != meta.channels.size()) {
        return fail(Errc::invalid_argument, "{}: the stored stack ({}x{}, {} channels) does not match the plan ({}x{}, {} channels)",
                    stack_path_.string(), m.width, m.height, m.channels.size(), meta.width, meta.height, meta.channels.size());
      }
    }
    first_ = writer_->slices();
    if (with_zarr_) {
      // The OME-TIFF is the journal: a resumed run writes the OME-Zarr again from its slices (the chunks
      // a killed writer left may be partial), then continues both.
      formats::OmeZarrOptions zo;
      zo.sync = options_.fsync;
      auto z = run.resume ? formats::rebuild_ome_zarr_from_tiff(stack_path_, zarr_path_, meta, plan.slices, zo)
                          : formats::OmeZarrWriter::create(zarr_path_, meta, plan.slices, zo);
      if (!z) return fail(z.error().with_context("ome-zarr"));
      zarr_.emplace(std::move(*z));
    }
    summary_.planned = plan.slices;
    summary_.first_slice = first_;
    summary_.warnings = vs.warnings;
    summary_.files.push_back(stack_path_);
    if (with_zarr_) summary_.files.push_back(zarr_path_);
    engine_.planned_ = plan.slices;
    engine_.stored_ = first_;
    engine_.acquired_ = first_;
    // Ground truth, when the source knows it.
    const hal::StackGeometry geometry{vs.settings.format_x, vs.settings.format_y, plan.slices, vs.pixel_size_um,
                                      vs.pixel_size_y_um, plan.start_um, plan.step_um};
    if (const auto* truth = dynamic_cast<const hal::GroundTruthSource*>(&microscope_.scan_head())) {
      auto files = truth->export_ground_truth(geometry, run.folder);
      if (files) {
        summary_.files.insert(summary_.files.end(), files->begin(), files->end());
      } else {
        summary_.warnings.push_back("ground truth not exported: " + files.error().message);
      }
    }
    return {};
  }

  std::vector<hal::Device*> devices() const override { return microscope_.all_devices(); }

  void describe(nlohmann::json& report) const override {
    const ZStackPlan& plan = validated_.plan;
    const hal::ValidatedSettings& vs = validated_.settings;
    report["kind"] = "zstack";
    report["plan"] = to_json(plan);
    report["settings"] = {{"objective", vs.objective.name},
                          {"magnification", vs.objective.magnification},
                          {"numerical_aperture", vs.objective.numerical_aperture},
                          {"immersion", vs.objective.immersion},
                          {"laser_nm", vs.settings.laser_nm},
                          {"format", {vs.settings.format_x, vs.settings.format_y}},
                          {"scan_hz", vs.settings.scan_hz},
                          {"zoom", vs.settings.zoom},
                          {"bidirectional", vs.settings.bidirectional},
                          {"line_average", vs.settings.line_average},
                          {"bit_depth", vs.bit_depth},
                          {"channels", vs.settings.channels}};
    report["derived"] = {{"pixel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um}},
                         {"voxel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um, plan.step_um}},
                         {"scan_field_um", vs.scan_field_um},
                         {"lateral_fwhm_um", vs.lateral_fwhm_um},
                         {"axial_fwhm_um", vs.axial_fwhm_um},
                         {"nyquist_z_step_um", vs.nyquist_z_step_um},
                         {"frame_time_s", std::chrono::duration<double>(vs.frame_time).count()},
                         {"planned_bytes", validated_.planned_bytes}};
    report["files"] = {"stack.ome.tif"};
    if (with_zarr_) report["files"].push_back("stack.ome.zarr");
    if (multi_) describe_stacks(report);
  }

  nlohmann::json start_document() const override {
    nlohmann::json start{{"plan_name", "zstack"},
                         {"kind", "zstack"},
                         {"plan", to_json(validated_.plan)},
                         {"num_points", planned_units()},
                         {"slices_planned", planned_units()},
                         {"first_slice", first_},
                         {"hints", {{"dimensions", nlohmann::json::array({nlohmann::json::array({nlohmann::json::array({"z_um"}), "primary"})})}}}};
    if (multi_) {
      start["plan_name"] = validated_.plan.tiles ? "tile_scan" : "time_series";
      start["stacks_planned"] = validated_.plan.stacks();
      start["tiles_planned"] = tiles_;
      start["time_points_planned"] = validated_.plan.time_points();
      start["slices_per_stack"] = validated_.plan.slices;
      start["hints"]["dimensions"] = nlohmann::json::array(
          {nlohmann::json::array({nlohmann::json::array({"time_point", "tile", "z_um"}), "primary"})});
    }
    return start;
  }
  // The stream "primary": one event per slice; the pixels of each channel stay in stack.ome.tif
  // (external, `filled: false`): the event's value is a datum of the resource below, whose
  // datum_kwargs say the page (channel + channels x slice).
  nlohmann::json descriptor_document() const override {
    const hal::ValidatedSettings& vs = validated_.settings;
    const std::string head = microscope_.scan_head().name(), focus = microscope_.focus().name();
    const bool wide = vs.pixel_type != PixelType::u8;
    nlohmann::json keys = nlohmann::json::object();
    for (const auto& ch : vs.settings.channels) {
      keys[ch] = {{"dtype", "array"},
                  {"dtype_numpy", wide ? "<u2" : "|u1"},
                  {"shape", {vs.settings.format_y, vs.settings.format_x}},
                  {"dims", {"y", "x"}},
                  {"source", fmt::format("{}:{}", head, ch)},
                  {"object_name", head},
                  {"units", "counts"},
                  {"external", "OMETIFF:"}};
    }
    auto scalar = [](const char* dtype, const std::string& source, const char* units) {
      nlohmann::json k{{"dtype", dtype}, {"shape", nlohmann::json::array()}, {"source", source}};
      if (units != nullptr) k["units"] = units;
      return k;
    };
    keys["slice"] = scalar("integer", "lithoscan:engine", nullptr);
    keys["z_um"] = scalar("number", focus + ":position_um", "um");
    keys["slices_stored"] = scalar("integer", "lithoscan:engine", nullptr);
    keys["slices_planned"] = scalar("integer", "lithoscan:plan", nullptr);
    keys["stored_unix_us"] = scalar("integer", "lithoscan:storage", "us");
    keys["delta_t_s"] = scalar("number", "lithoscan:engine", "s");
    keys["write_s"] = scalar("number", "lithoscan:storage", "s");
    keys["recovered"] = scalar("boolean", "lithoscan:storage", nullptr);
    keys["file"] = scalar("string", "lithoscan:storage", nullptr);
    if (multi_) {
      const std::string stage = microscope_.stage() != nullptr ? microscope_.stage()->name() : std::string("lithoscan:plan");
      keys["stack"] = scalar("integer", "lithoscan:engine", nullptr);
      keys["tile"] = scalar("integer", "lithoscan:engine", nullptr);
      keys["time_point"] = scalar("integer", "lithoscan:engine", nullptr);
      keys["z_index"] = scalar("integer", "lithoscan:engine", nullptr);
      keys["x_um"] = scalar("number", stage + ":x_um", "um");
      keys["y_um"] = scalar("number", stage + ":y_um", "um");
      keys["tiles_planned"] = scalar("integer", "lithoscan:plan", nullptr);
      keys["time_points_planned"] = scalar("integer", "lithoscan:plan", nullptr);
    }
    return {{"name", "primary"},
            {"data_keys", std::move(keys)},
            {"object_keys", {{head, vs.settings.channels}, {focus, {"z_um"}}}},
            {"hints", {{"fields", vs.settings.channels}}},
            {"channels", vs.settings.channels},
            {"shape", {vs.settings.format_y, vs.settings.format_x}},
            {"dtype", pixel_type_name(vs.pixel_type)},
            {"voxel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um, validated_.plan.step_um}},
            {"file", multi_ ? "tiles/" : "stack.ome.tif"}};
  }
  nlohmann::json resource_document() const override {
    if (multi_) {
      // One OME-TIFF per stack in the folder tiles/; a datum's kwargs name its file and page.
      return {{"spec", "OMETIFF_STACKS"},
              {"resource_path", "tiles"},
              {"resource_kwargs", {{"channels", validated_.settings.settings.channels},
                                   {"dimension_order", "XYCZT"},
                                   {"file_pattern", "tiles/t{time_point:03}_tile{tile:03}.ome.tif"}}}};
    }
    return {{"spec", "OMETIFF"},
            {"resource_path", "stack.ome.tif"},
            {"resource_kwargs", {{"channels", validated_.settings.settings.channels}, {"dimension_order", "XYCZT"}}}};
  }
  void lock_devices(bool locked) override { microscope_.lock_for_run(locked); }

  Result<void> store(SliceItem& item, detail::RunContext& run) override { return store_group(std::span<SliceItem>(&item, 1), run); }
  [[nodiscard]] bool groups_units() const override { return !multi_; }

  // The slices of one group made durable together (OmeTiffWriter::append_slices: one round of
  // fdatasyncs), then announced in order. Tile scans store slice by slice (each tile its own file).
  Result<void> store_group(std::span<SliceItem> items, detail::RunContext& run) override {
    if (multi_) {
      for (auto& item : items) {
        if (auto r = store_stacked(item, run); !r) return r;
      }
      return {};
    }
    const auto t0 = Clock::now();
    std::vector<formats::OmeTiffWriter::SliceToWrite> group;
    for (const auto& item : items) group.push_back({item.frames.get(), item.z_um, item.delta_t_s, std::nullopt});
    if (auto r = writer_->append_slices(group); !r) {
      return fail(r.error().with_context(items.size() == 1 ? fmt::format("storing slice {}", items.front().index)
                                                          : fmt::format("storing slices {} to {}", items.front().index, items.back().index)));
    }
    if (zarr_) {
      for (const auto& item : items) {
        if (auto r = zarr_->append_slice(*item.frames); !r) return fail(r.error().with_context(fmt::format("storing slice {} in the OME-Zarr", item.index)));
      }
    }
    const double write_s = seconds_since(t0) / static_cast<double>(items.size());
    for (auto& item : items) announce(item, write_s, run);
    return {};
  }

  void announce(SliceItem& item, double write_s, detail::RunContext& run) {
    engine_.stored_ = item.index + 1;
    const auto now = std::chrono::system_clock::now();
    auto e = slice_event(item, validated_.plan.slices, write_s, "stack.ome.tif", validated_.settings.settings.channels, now);
    run.publish_event(item.index + 1, std::move(e.data), now, e.external, item.frames);
  }

  // Slice by slice from the first not stored: each acquired with the retry policy, checked, labelled
  // and handed to the writer.
  detail::AcquireEnd acquire(detail::RunContext& run, detail::UnitSink<SliceItem>& sink) override {
    auto log = log::get("acquisition");
    const ZStackPlan& plan = validated_.plan;
    const auto& channels = validated_.settings.settings.channels;
    const std::uint32_t units = planned_units();
    std::optional<std::pair<double, double>> xy;
    for (std::uint32_t k = first_; k < units; ++k) {
      if (!run.control.wait_while_paused()) return {std::nullopt, true};
      if (sink.storage_failed()) return {};
      const std::uint32_t stack = k / plan.slices, zk = k % plan.slices;
      if (multi_ && (k == first_ || zk == 0)) {
        // A new stack (or the one a resumed run continues): wait for its time point, move the stage.
        auto r = begin_stack(run, stack, xy);
        if (!r && run.control.aborted()) return {std::nullopt, true};
        if (!r) return {r.error()};
      }
      const double z = plan.z_at(zk) + z_offset(stack);
      const auto t0 = Clock::now();
      std::uint32_t attempts = 1;
      auto frames = detail::acquire_with_retry(
          run.control, options_.retry, [&] { return microscope_.acquire_slice(static_cast<std::int32_t>(zk), z, channels); },
          [&](const Error& e, std::uint32_t attempt, std::chrono::milliseconds backoff) {
            log->warn("slice {}: {} (attempt {} of {}; trying again in {} ms)", k, e.describe(), attempt, options_.retry.attempts,
                      backoff.count());
            ++engine_.retries_;
            ++run.outcome.retries;
          },
          attempts);
      if (!frames && run.control.aborted()) return {std::nullopt, true};
      if (!frames) {
        const std::string where = multi_ ? fmt::format("{}, slice {}", stack_name(stack), zk) : fmt::format("slice {}", k);
        return {frames.error().with_context(attempts > 1 ? fmt::format("{} at z = {:g} um (after {} attempts)", where, z, attempts)
                                                         : fmt::format("{} at z = {:g} um", where, z))};
      }
      acquire_times_.push_back(seconds_since(t0));
      if (auto r = check_frames(*frames, zk, z); !r) return {r.error()};
      engine_.acquired_ = k + 1;
      SliceItem item{k, stack, zk, xy, z, run.elapsed_s(), Clock::now(), std::make_shared<const FrameSet>(std::move(*frames))};
      if (auto r = sink.push(std::move(item), fmt::format("slice {}", k)); !r) {
        return {r.error()};
      }
    }
    return {};
  }

  Result<void> close(detail::RunContext&, bool) override {
    if (!writer_) return {};
    add_counters(writer_->counters());
    auto closed = writer_->close();
    if (zarr_) {
      // What was stored is in both files; a failed finish is the run's error unless the TIFF had one.
      auto finished = zarr_->finish();
      if (closed && !finished) return fail(finished.error().with_context("ome-zarr"));
    }
    return closed;
  }
  void safe_state() override {
    for (const auto& r : hal::apply_safe_state(microscope_.all_devices())) {
      if (r.error) log::get("acquisition")->warn("safe state: {}", r.describe());
    }
  }
  std::string counted() const override {
    if (multi_) {
      const std::uint32_t stored = engine_.stored_.load(), n = validated_.plan.slices;
      return fmt::format("after {} of {} slices ({} of {} stacks complete; next: {}, slice {})", stored, planned_units(), stored / n,
                         validated_.plan.stacks(), stored / n < validated_.plan.stacks() ? stack_name(stored / n) : "none", stored % n);
    }
    return fmt::format("after {} of {} slices", engine_.stored_.load(), validated_.plan.slices);
  }

  void conclude(nlohmann::json& report, nlohmann::json& stop, const detail::RunContext& run) override {
    summary_.stored = engine_.stored_.load();
    if (multi_) return conclude_stacks(report, stop, run);
    const auto& wc = writer_->counters();
    report["counters"] = {{"slices_planned", validated_.plan.slices},
                          {"slices_acquired", engine_.acquired_.load()},
                          {"slices_stored", summary_.stored},
                          {"first_slice", first_},
                          {"frames_dropped", run.outcome.queue.dropped},
                          {"bytes_written", wc.bytes},
                          {"write_s", wc.write_seconds},
                          {"sync_s", wc.sync_seconds}};
    std::error_code ec;
    report["files"] = fs::exists(run.folder / "truth.json", ec) ? nlohmann::json{"stack.ome.tif", "truth.json"}
                                                                : nlohmann::json{"stack.ome.tif"};
    if (zarr_) {
      report["files"].push_back("stack.ome.zarr");
      const auto& zc = zarr_->counters();
      report["counters"]["zarr_chunks"] = zc.chunks;
      report["counters"]["zarr_bytes_written"] = zc.stored_bytes;
      report["counters"]["zarr_compress_s"] = zc.compress_seconds;
      report["counters"]["zarr_write_s"] = zc.write_seconds;
    }
    stop["slices_stored"] = summary_.stored;
    stop["slices_planned"] = validated_.plan.slices;
    stop["num_events"] = {{"primary", summary_.stored}};
  }
  nlohmann::json timings() const override {
    nlohmann::json t{{"acquire_slice", detail::timing_stats(acquire_times_)}};
    if (multi_) t["stage_move"] = detail::timing_stats(move_times_);
    return t;
  }

 private:
  // --- tile scans and time series --------------------------------------------------------------------
  // The focus map's shift of stack `stack`'s z range (0 without one).
  [[nodiscard]] double z_offset(std::uint32_t stack) const {
    if (!focus_plane_ || validated_.tile_positions.empty()) return 0.0;
    const auto& p = validated_.tile_positions[stack % tiles_];
    return (*focus_plane_)[0] + (*focus_plane_)[1] * p[0] + (*focus_plane_)[2] * p[1];
  }

  // The focus map (plan focus_map:): at up to `points` tiles spread over the mosaic, a focus sweep of the
  // reflection channel; the surface is the sweep's peak; a plane z = a + b x + c y is fitted (least
  // squares; fewer than 3 points or collinear ones: a level plane). A resumed run reads focus_map.json,
  // so its stacks keep the z ranges of the first session. Refused when a sweep shows no surface.
  Result<void> focus_map(detail::RunContext& run) {
    auto log = log::get("acquisition");
    const ZStackPlan& plan = validated_.plan;
    const FocusMapSpec& fm = *plan.focus_map;
    const fs::path file = run.folder / "focus_map.json";
    if (run.resume) {
      if (auto text = read_file(file)) {
        auto j = nlohmann::json::parse(*text, nullptr, false);
        if (!j.is_discarded() && j.contains("plane") && j["plane"].is_array() && j["plane"].size() == 3) {
          focus_plane_ = std::array<double, 3>{j["plane"][0].get<double>(), j["plane"][1].get<double>(), j["plane"][2].get<double>()};
          focus_report_ = j;
          return check_focus_ranges();
        }
      }
    }
    hal::XyStage* stage = microscope_.stage();
    const auto& tiles = validated_.tile_positions;
    std::vector<std::size_t> chosen;
    const std::size_t n = std::min<std::size_t>(fm.points, tiles.size());
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t k = n == 1 ? tiles.size() / 2 : (i * (tiles.size() - 1) + (n - 1) / 2) / (n - 1);
      if (std::find(chosen.begin(), chosen.end(), k) == chosen.end()) chosen.push_back(k);
    }
    const std::vector<std::string> channel{"reflection"};
    nlohmann::json points = nlohmann::json::array();
    std::vector<std::array<double, 3>> surface;
    const auto steps = static_cast<std::uint32_t>(std::floor((fm.range_um[1] - fm.range_um[0]) / fm.step_um + 1e-9)) + 1;
    for (const std::size_t k : chosen) {
      if (run.control.aborted()) return fail(Errc::aborted, "aborted during the focus map");
      const auto& p = tiles[k];
      const auto& sp = validated_.stage_positions[k];
      LITHOSCAN_TRY(stage->move_to(sp[0], sp[1]));
      std::vector<double> signal;
      for (std::uint32_t i = 0; i < steps; ++i) {
        if (run.control.aborted()) return fail(Errc::aborted, "aborted during the focus map");
        const double z = fm.range_um[0] + fm.step_um * i;
        auto frames = microscope_.acquire_slice(static_cast<std::int32_t>(i), z, channel);
        if (!frames) return fail(frames.error().with_context(fmt::format("focus map at tile {}, z = {:g} um", k, z)));
        const Frame& f = frames->front();
        double sum = 0.0;
        if (f.pixel_type() == PixelType::u8) {
          for (auto v : f.pixels8()) sum += v;
        } else {
          for (auto v : f.pixels16()) sum += v;
        }
        signal.push_back(sum / static_cast<double>(std::max<std::size_t>(1, static_cast<std::size_t>(f.width()) * f.height())));
      }
      const auto peak = static_cast<std::size_t>(std::max_element(signal.begin(), signal.end()) - signal.begin());
      const double low = *std::min_element(signal.begin(), signal.end());
      const double contrast = (signal[peak] - low) / std::max(low, 1.0);
      // A surface: a peak clearly above the sweep's floor, inside the sweep (not at its ends).
      if (contrast < 0.5 || peak == 0 || peak + 1 == signal.size()) {
        return fail(Errc::not_found, "focus_map: no sample surface found at tile {} ({:g}, {:g}) um: the reflection signal {} over the "
                    "sweep {:g} to {:g} um (peak {:.1f} at {:g} um, floor {:.1f}); widen focus_map.range_um or check the sample",
                    k, p[0], p[1], peak == 0 ? "falls from the first position" : peak + 1 == signal.size() ? "rises to the last position" : "has no clear peak",
                    fm.range_um[0], fm.range_um[1], signal[peak], fm.range_um[0] + fm.step_um * peak, low);
      }
      // The surface: where the rising flank before the peak crosses half the height above the floor
      // (linear between the sweep's positions). For a reflection peak of axial FWHM w that is w / 2 above
      // the peak, the same at every point: the plane's tilt is unbiased, its offset off by w / 2 at most.
      const double half = low + 0.5 * (signal[peak] - low);
      std::size_t rise = peak;
      while (rise > 0 && signal[rise - 1] >= half) --rise;
      double z_peak = fm.range_um[0] + fm.step_um * static_cast<double>(rise);
      if (rise > 0) {
        const double below = signal[rise - 1], above = signal[rise];
        z_peak -= fm.step_um * (above - half) / std::max(above - below, 1e-12);
      }
      surface.push_back({p[0], p[1], z_peak});
      points.push_back({{"tile", k}, {"x_um", p[0]}, {"y_um", p[1]}, {"surface_z_um", z_peak}, {"peak_signal", signal[peak]},
                        {"contrast", contrast}, {"sweep", signal}});
      log->info("focus map: surface at {:.1f} um under tile {} ({:.0f}, {:.0f}) um", z_peak, k, p[0], p[1]);
    }
    // Least squares z = a + b x + c y (normal equations, Cramer's rule); a level plane when degenerate.
    double sx = 0, sy = 0, sz = 0, sxx = 0, sxy = 0, syy = 0, sxz = 0, syz = 0;
    const double m = static_cast<double>(surface.size());
    for (const auto& q : surface) {
      sx += q[0], sy += q[1], sz += q[2], sxx += q[0] * q[0], sxy += q[0] * q[1], syy += q[1] * q[1];
      sxz += q[0] * q[2], syz += q[1] * q[2];
    }
    auto det3 = [](double a, double b, double c, double d, double e, double f, double g, double h, double i) {
      return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
    };
    const double d = det3(m, sx, sy, sx, sxx, sxy, sy, sxy, syy);
    std::array<double, 3> plane{sz / m, 0.0, 0.0};
    if (surface.size() >= 3 && std::fabs(d) > 1e-6 * std::max(1.0, sxx * syy)) {
      plane = {det3(sz, sx, sy, sxz, sxx, sxy, syz, sxy, syy) / d, det3(m, sz, sy, sx, sxz, sxy, sy, syz, syy) / d,
               det3(m, sx, sz, sx, sxx, sxz, sy, sxy, syz) / d};
    }
    focus_plane_ = plane;
    nlohmann::json offsets = nlohmann::json::array();
    for (std::uint32_t i = 0; i < tiles_; ++i) offsets.push_back({{"tile", i}, {"z_offset_um", z_offset(i)}});
    focus_report_ = {{"method", fm.method}, {"plane", plane}, {"plane_form", "z_um = plane[0] + plane[1] * x_um + plane[2] * y_um"},
                     {"points", std::move(points)}, {"tiles", std::move(offsets)}};
    if (auto r = write_file_atomic(file, focus_report_.dump(2) + "\n"); !r) log->warn("{}", r.error().describe());
    log->info("focus map: z = {:.2f} + {:.5f} x + {:.5f} y um ({} points)", plane[0], plane[1], plane[2], surface.size());
    return check_focus_ranges();
  }

  // Every tile's shifted z range inside the focus travel.
  Result<void> check_focus_ranges() const {
    const ZStackPlan& plan = validated_.plan;
    const auto& focus = microscope_.focus();
    for (std::uint32_t i = 0; i < tiles_; ++i) {
      const double lo = plan.start_um + z_offset(i), hi = plan.last_z() + z_offset(i);
      if (lo < focus.min_um() || hi > focus.max_um()) {
        return fail(Errc::invalid_argument, "focus_map: the fitted surface puts tile {}'s z range ({:g} to {:g} um) outside the focus "
                    "travel (position_um limits: {:g} to {:g} um)", i, lo, hi, focus.min_um(), focus.max_um());
      }
    }
    return {};
  }

  [[nodiscard]] std::uint32_t planned_units() const { return validated_.plan.stacks() * validated_.plan.slices; }
  [[nodiscard]] std::string stack_name(std::uint32_t stack) const {
    return fmt::format("time point {}, tile {}", stack / tiles_, stack % tiles_);
  }
  void add_counters(const formats::WriterCounters& c) {
    written_.slices += c.slices;
    written_.bytes += c.bytes;
    written_.write_seconds += c.write_seconds;
    written_.sync_seconds += c.sync_seconds;
  }

  // The folder tiles/ (created, or read back when resuming: each stack's complete slices, the torn tail
  // of the one a kill interrupted dropped). The run continues at the first slice not stored.
  Result<void> open_stacks(detail::RunContext& run) {
    const ZStackPlan& plan = validated_.plan;
    std::error_code ec;
    fs::create_directories(stack_path_, ec);
    if (ec) return fail(Errc::io_error, "{}: cannot create the folder: {}", stack_path_.string(), ec.message());
    first_ = 0;
    if (run.resume) {
      bool gap = false;
      for (std::uint32_t s = 0; s < plan.stacks(); ++s) {
        const fs::path file = run.folder / stack_file(s, tiles_);
        if (!fs::exists(file, ec)) {
          gap = true;
          continue;
        }
        if (gap) return fail(Errc::corrupted_data, "{}: exists after a stack that is missing; the folder is not this run's", file.string());
        auto w = formats::OmeTiffWriter::open_existing(file, options_.fsync);
        if (!w) return fail(w.error());
        const auto& m = w->metadata();
        const auto meta = stack_metadata(validated_, run.folder, options_.profile_name, run.started_wall);
        if (m.width != meta.width || m.height != meta.height || m.pixel_type != meta.pixel_type || m.channels.size() != meta.channels.size()) {
          return fail(Errc::invalid_argument, "{}: the stored stack ({}x{}, {} channels) does not match the plan ({}x{}, {} channels)",
                      file.string(), m.width, m.height, m.channels.size(), meta.width, meta.height, meta.channels.size());
        }
        const std::uint32_t n = std::min(w->slices(), plan.slices);
        (void)w->close();
        if (first_ != s * plan.slices) {
          return fail(Errc::corrupted_data, "{}: a stack after an incomplete one; the folder is not this run's", file.string());
        }
        first_ = s * plan.slices + n;
      }
      // The stage truth of the first session(s), kept and continued.
      if (auto text = read_file(run.folder / "truth.json")) {
        auto j = nlohmann::json::parse(*text, nullptr, false);
        if (!j.is_discarded() && j.value("format", "") == "lithoscan-stage-truth" && j.contains("tiles")) truth_tiles_ = j["tiles"];
      }
    }
    const hal::ValidatedSettings& vs = validated_.settings;
    summary_.planned = planned_units();
    summary_.first_slice = first_;
    summary_.warnings = vs.warnings;
    summary_.files.push_back(stack_path_);
    engine_.planned_ = planned_units();
    engine_.stored_ = first_;
    engine_.acquired_ = first_;
    engine_.tiles_ = tiles_;
    engine_.time_points_ = plan.time_points();
    if (microscope_.stage() != nullptr) stage_truth_ = dynamic_cast<const hal::StageTruthSource*>(microscope_.stage());
    if (stage_truth_ == nullptr && dynamic_cast<const hal::GroundTruthSource*>(&microscope_.scan_head()) != nullptr && plan.tiles) {
      summary_.warnings.push_back("ground truth: the stage is not simulated, so truth.json holds no true tile positions");
    }
    return {};
  }

  void describe_stacks(nlohmann::json& report) const {
    const ZStackPlan& plan = validated_.plan;
    const hal::ValidatedSettings& vs = validated_.settings;
    nlohmann::json stacks{{"count", plan.stacks()},
                          {"slices_per_stack", plan.slices},
                          {"tiles", tiles_},
                          {"time_points", plan.time_points()},
                          {"file_pattern", "tiles/t{time_point:03}_tile{tile:03}.ome.tif"},
                          {"field_um", {vs.pixel_size_um * vs.settings.format_x, vs.pixel_size_y_um * vs.settings.format_y}},
                          {"estimated_time_point_s", validated_.stack_estimate_s}};
    if (plan.timelapse) stacks["every_s"] = plan.timelapse->every_s;
    nlohmann::json tiles = nlohmann::json::array();
    for (std::uint32_t i = 0; i < tiles_; ++i) {
      nlohmann::json t{{"tile", i}};
      if (!validated_.tile_positions.empty()) {
        t["nominal_um"] = validated_.tile_positions[i];
        t["stage_um"] = validated_.stage_positions[i];
        if (plan.tiles && plan.tiles->positions.empty()) {
          const std::uint32_t row = i / plan.tiles->columns, j = i % plan.tiles->columns;
          t["row"] = row;
          t["column"] = plan.tiles->snake && row % 2 == 1 ? plan.tiles->columns - 1 - j : j;
        }
      }
      tiles.push_back(std::move(t));
    }
    stacks["tiles_list"] = std::move(tiles);
    report["stacks"] = std::move(stacks);
    report["files"] = {"tiles/"};
  }

  // Before stack `stack`'s first slice (or the slice a resumed run continues at): the time series'
  // schedule, then the stage to the tile, settled; its reported and (simulated) true position recorded.
  Result<void> begin_stack(detail::RunContext& run, std::uint32_t stack, std::optional<std::pair<double, double>>& xy) {
    auto log = log::get("acquisition");
    const ZStackPlan& plan = validated_.plan;
    const std::uint32_t t = stack / tiles_, tile = stack % tiles_;
    engine_.tile_ = tile;
    engine_.time_point_ = t;
    if (plan.timelapse && stack % tiles_ == 0 && stack != first_ / plan.slices) {
      // Time point t starts every_s after time point t - 1 began (scaled like the simulator's timing).
      const double scale = plan.time_scale.value_or(1.0);
      const auto due = time_point_start_ + std::chrono::duration_cast<Clock::duration>(
                                               std::chrono::duration<double>(plan.timelapse->every_s * scale));
      const auto wait = std::chrono::duration_cast<std::chrono::milliseconds>(due - Clock::now());
      if (wait.count() > 0) {
        log->info("time point {} of {} starts in {:.1f} s", t, plan.time_points(), wait.count() / 1000.0);
        if (!run.control.wait_for(wait)) return fail(Errc::aborted, "aborted while waiting for time point {}", t);
      }
    }
    if (stack % tiles_ == 0 || stack == first_ / plan.slices) time_point_start_ = Clock::now();
    hal::XyStage* stage = microscope_.stage();
    if (!plan.tiles || stage == nullptr) {
      if (stage != nullptr) {
        const auto p = stage->position_um();
        const auto f = stage->calibration().value_or(hal::StageCalibration{}).to_image(p.first, p.second);
        xy = std::pair<double, double>{f[0], f[1]};
      }
      return {};
    }
    if (plan.tiles->home && !stage->homed()) {
      log->info("{}: homing", stage->name());
      if (auto r = stage->home(); !r) return fail(r.error().with_context("homing the stage before the tiles"));
    }
    if (plan.focus_map && !focus_plane_) LITHOSCAN_TRY(focus_map(run));
    const auto& target = validated_.stage_positions[tile];
    const auto t0 = Clock::now();
    std::uint32_t attempts = 1;
    auto moved = detail::acquire_with_retry(
        run.control, options_.retry, [&] { return stage->move_to(target[0], target[1]); },
        [&](const Error& e, std::uint32_t attempt, std::chrono::milliseconds backoff) {
          log->warn("{}: stage move: {} (attempt {} of {}; trying again in {} ms)", stack_name(stack), e.describe(), attempt,
                    options_.retry.attempts, backoff.count());
          ++engine_.retries_;
          ++run.outcome.retries;
        },
        attempts);
    if (!moved) return fail(moved.error().with_context(fmt::format("{}: moving the stage to ({:g}, {:g}) um", stack_name(stack), target[0], target[1])));
    move_times_.push_back(seconds_since(t0));
    const auto reported = stage->position_um();
    // The planes' PositionX/Y: where the field is in sample coordinates (what stitching lays out).
    const auto field = validated_.stage_calibration.to_image(reported.first, reported.second);
    xy = std::pair<double, double>{field[0], field[1]};
    log->info("{} of {} tiles, time point {} of {}: stage at ({:.2f}, {:.2f}) um", tile + 1, tiles_, t + 1, plan.time_points(),
              reported.first, reported.second);
    nlohmann::json entry{{"stack", stack},
                         {"time_point", t},
                         {"tile", tile},
                         {"first_slice", stack == first_ / plan.slices ? first_ % plan.slices : 0},
                         {"file", stack_file(stack, tiles_)},
                         {"nominal_um", validated_.tile_positions[tile]},
                         {"stage_um", target},
                         {"reported_um", {reported.first, reported.second}},
                         {"field_um", field}};
    if (stage_truth_ != nullptr) {
      const auto truth = stage_truth_->true_position_um();
      const auto true_field = stage_truth_->true_field_um();
      entry["true_um"] = {truth.first, truth.second};
      entry["error_um"] = {truth.first - reported.first, truth.second - reported.second};
      entry["true_field_um"] = {true_field.first, true_field.second};
      entry["field_error_um"] = {true_field.first - field[0], true_field.second - field[1]};
    }
    moves_.push_back(entry);
    if (stage_truth_ != nullptr) {
      // Written at each tile (atomically): a run killed mid-mosaic keeps the truth of what it stored.
      truth_tiles_.push_back(std::move(entry));
      nlohmann::json model = nlohmann::json::object();
      for (const auto& [k, v] : stage_truth_->error_model()) model[k] = v;
      nlohmann::json truth{{"format", "lithoscan-stage-truth"},
                           {"version", 1},
                           {"description", "true stage positions of a simulated tile scan: true_um is where the stage really "
                                           "was while the stack was scanned (reported_um plus the error model's error); true_field_um is where the field "
                                           "really was over the sample (true_um through the stage's true to_image transform), "
                                           "field_um where the plan's stage calibration put it"},
                           {"stage", stage->name()},
                           {"error_model", std::move(model)},
                           {"tiles", truth_tiles_}};
      if (auto r = write_file_atomic(run.folder / "truth.json", truth.dump(2) + "\n"); !r) log->warn("{}", r.error().describe());
    }
    return {};
  }

  // The writer thread: stack by stack, each its own OME-TIFF (created at its first slice; reopened when
  // a resumed run continues it), every plane with the stage position.
  Result<void> store_stacked(SliceItem& item, detail::RunContext& run) {
    const auto t0 = Clock::now();
    const std::string name = stack_file(item.stack, tiles_);
    if (!writer_ || writer_stack_ != item.stack) {
      if (writer_) {
        add_counters(writer_->counters());
        if (auto r = writer_->close(); !r) return r;
        writer_.reset();
      }
      const fs::path file = run.folder / name;
      std::error_code ec;
      Result<formats::OmeTiffWriter> opened = fail(Errc::internal, "unopened");
      if (fs::exists(file, ec)) {
        opened = formats::OmeTiffWriter::open_existing(file, options_.fsync);
      } else {
        auto meta = stack_metadata(validated_, run.folder, options_.profile_name, run.started_wall);
        meta.image_name = fmt::format("{} t{:03} tile{:03}", meta.image_name, item.stack / tiles_, item.stack % tiles_);
        meta.plane_positions_xy = item.xy_um.has_value();
        meta.annotations.emplace_back("time_point", std::to_string(item.stack / tiles_));
        meta.annotations.emplace_back("tile", std::to_string(item.stack % tiles_));
        if (!validated_.tile_positions.empty()) {
          const auto& p = validated_.tile_positions[item.stack % tiles_];
          meta.annotations.emplace_back("tile_nominal_x_um", fmt::format("{:g}", p[0]));
          meta.annotations.emplace_back("tile_nominal_y_um", fmt::format("{:g}", p[1]));
        }
        opened = formats::OmeTiffWriter::create(file, meta, validated_.plan.slices, formats::TiffFlavour::automatic, options_.fsync);
      }
      if (!opened) return fail(opened.error().with_context(fmt::format("storing {}", stack_name(item.stack))));
      writer_.emplace(std::move(*opened));
      writer_stack_ = item.stack;
      if (writer_->slices() != item.z_index) {
        return fail(Errc::internal, "{}: holds {} slices, the next to store is slice {}", name, writer_->slices(), item.z_index);
      }
    }
    if (auto r = writer_->append_slice(*item.frames, item.z_um, item.delta_t_s, item.xy_um); !r) {
      return fail(r.error().with_context(fmt::format("storing {}, slice {}", stack_name(item.stack), item.z_index)));
    }
    const double write_s = seconds_since(t0);
    engine_.stored_ = item.index + 1;
    const auto now = std::chrono::system_clock::now();
    auto e = slice_event(item, planned_units(), write_s, name, validated_.settings.settings.channels, now);
    e.data.update({{"stack", item.stack},
                   {"tile", item.stack % tiles_},
                   {"time_point", item.stack / tiles_},
                   {"z_index", item.z_index},
                   {"x_um", item.xy_um ? nlohmann::json(item.xy_um->first) : nlohmann::json()},
                   {"y_um", item.xy_um ? nlohmann::json(item.xy_um->second) : nlohmann::json()},
                   {"tiles_planned", tiles_},
                   {"time_points_planned", validated_.plan.time_points()}});
    for (auto& [channel, ref] : e.external.items()) ref["file"] = name;
    // The frames with the event: the processing steps of a tile scan (stitch) take the tiles' slices.
    run.publish_event(item.index + 1, std::move(e.data), now, e.external, item.frames);
    return {};
  }

  void conclude_stacks(nlohmann::json& report, nlohmann::json& stop, const detail::RunContext& run) {
    const ZStackPlan& plan = validated_.plan;
    const std::uint32_t stored = summary_.stored;
    report["counters"] = {{"slices_planned", planned_units()},
                          {"slices_acquired", engine_.acquired_.load()},
                          {"slices_stored", stored},
                          {"first_slice", first_},
                          {"stacks_planned", plan.stacks()},
                          {"stacks_complete", stored / plan.slices},
                          {"frames_dropped", run.outcome.queue.dropped},
                          {"bytes_written", written_.bytes},
                          {"write_s", written_.write_seconds},
                          {"sync_s", written_.sync_seconds}};
    nlohmann::json stacks = nlohmann::json::array();
    for (std::uint32_t s = 0; s < plan.stacks() && s * plan.slices < stored; ++s) {
      stacks.push_back({{"stack", s},
                        {"time_point", s / tiles_},
                        {"tile", s % tiles_},
                        {"file", stack_file(s, tiles_)},
                        {"slices", std::min(plan.slices, stored - s * plan.slices)}});
    }
    report["stacks"]["stored"] = std::move(stacks);
    report["stacks"]["moves"] = moves_;  // this session's stage moves: nominal and reported positions
    if (focus_plane_) report["focus_map"] = focus_report_;
    std::error_code ec;
    report["files"] = fs::exists(run.folder / "truth.json", ec) ? nlohmann::json{"tiles/", "truth.json"} : nlohmann::json{"tiles/"};
    if (fs::exists(run.folder / "truth.json", ec)) summary_.files.push_back(run.folder / "truth.json");
    if (fs::exists(run.folder / "focus_map.json", ec)) summary_.files.push_back(run.folder / "focus_map.json");
    stop["slices_stored"] = stored;
    stop["slices_planned"] = planned_units();
    stop["stacks_complete"] = stored / plan.slices;
    stop["stacks_planned"] = plan.stacks();
    stop["num_events"] = {{"primary", stored}};
  }

  // Every channel's frame of slice k has the plan's format and pixel type; each is labelled with its
  // slice, z and channel.
  Result<void> check_frames(FrameSet& frames, std::uint32_t k, double z) const {
    const auto& s = validated_.settings.settings;
    const PixelType type = validated_.settings.pixel_type;
    if (frames.size() != s.channels.size()) {
      return fail(Errc::corrupted_data, "slice {}: the scan head returned {} frames for {} channels", k, frames.size(), s.channels.size());
    }
    for (std::size_t c = 0; c < frames.size(); ++c) {
      auto& f = frames[c];
      if (auto r = f.validate(); !r) return fail(r.error().with_context(fmt::format("slice {}", k)));
      if (f.width() != s.format_x || f.height() != s.format_y || f.pixel_type() != type) {
        return fail(Errc::corrupted_data, "slice {}: frame of channel '{}' is {}x{} {}, expected {}x{} {}", k, f.channel, f.width(),
                    f.height(), pixel_type_name(f.pixel_type()), s.format_x, s.format_y, pixel_type_name(type));
      }
      f.z_index = static_cast<std::int32_t>(k);
      f.z_um = z;
      f.channel = s.channels[c];
      f.channel_index = static_cast<std::int32_t>(c);
    }
    return {};
  }

  AcquisitionEngine& engine_;
  hal::ConfocalMicroscope& microscope_;
  const EngineOptions& options_;
  const ZStackPlan& plan_in_;
  RunSummary& summary_;
  ValidatedPlan validated_;
  fs::path stack_path_;
  std::optional<formats::OmeTiffWriter> writer_;
  fs::path zarr_path_;
  bool with_zarr_ = false;
  std::optional<formats::OmeZarrWriter> zarr_;
  std::uint32_t first_ = 0;
  std::vector<double> acquire_times_;
  // Tile scans and time series.
  bool multi_ = false;
  std::uint32_t tiles_ = 1;
  std::uint32_t writer_stack_ = 0;
  formats::WriterCounters written_;  // of the stacks closed so far
  const hal::StageTruthSource* stage_truth_ = nullptr;
  nlohmann::json truth_tiles_ = nlohmann::json::array();
  nlohmann::json moves_ = nlohmann::json::array();
  std::vector<double> move_times_;
  Clock::time_point time_point_start_{};
  std::optional<std::array<double, 3>> focus_plane_;
  nlohmann::json focus_report_;
};

AcquisitionEngine::AcquisitionEngine(hal::ConfocalMicroscope& microscope, EngineOptions options)
    : microscope_(microscope), options_(std::move(options)) {}

AcquisitionEngine::~AcquisitionEngine() = default;

Progress AcquisitionEngine::progress() const {
  return Progress{planned_.load(), acquired_.load(), stored_.load(), retries_.load(), state_.load(), queue(),
                  tile_.load(),    tiles_.load(),    time_point_.load(), time_points_.load()};
}

Result<ValidatedPlan> AcquisitionEngine::validate(const ZStackPlan& plan) const {
  if (!(plan.step_um > 0.0) || plan.slices == 0) {
    return fail(Errc::invalid_argument, "zstack: step_um must be positive and slices at least 1");
  }
  auto v = microscope_.validate(plan.settings, plan.start_um, plan.last_z(), plan.step_um);
  if (!v) return fail(plan.locate(v.error()));
  if (plan.time_scale) {
    auto spec = microscope_.scan_head().spec("time_scale");
    if (!spec) {
      return fail(plan.locate(Error{Errc::invalid_argument, "time_scale: applies only to simulated instruments (the scan "
                                                             "head has no time_scale property)"}));
    }
    auto ok = spec->validate(*plan.time_scale, microscope_.scan_head().name());
    if (!ok) return fail(plan.locate(ok.error().with_context("time_scale")));
  }
  ValidatedPlan out;
  out.plan = plan;
  out.plan.settings = v->settings;
  out.settings = *v;
  out.planned_bytes = std::uint64_t{v->settings.format_x} * v->settings.format_y * bytes_per_pixel(v->pixel_type) *
                      v->settings.channels.size() * plan.slices * plan.stacks();
  if (plan.multi_stack()) {
    if (auto r = validate_stacks(out.plan, microscope_, out); !r) return fail(plan.locate(r.error()));
  }
  return out;
}

Result<RunSummary> AcquisitionEngine::run(const ZStackPlan& plan, const fs::path& folder, const DocumentCallback& on_document,
                                          RunOptions run_options) {
  RunSummary summary;
  Slices slices(*this, plan, summary);
  if (auto r = detail::run_units(core(), slices, options_, folder, on_document, run_options, summary); !r) return fail(r.error());
  return summary;
}

}  // namespace lithoscan::acquisition
