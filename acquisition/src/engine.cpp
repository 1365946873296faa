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

namespace lithoscan::acquisition {
namespace {

using detail::Clock;
namespace fs = std::filesystem;

struct SliceItem {
  std::uint32_t index = 0;
  double z_um = 0;
  double delta_t_s = 0;
  Clock::time_point acquired_at;
  std::shared_ptr<const FrameSet> frames;
};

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
    auto v = engine_.validate(plan_in_);
    if (!v) return fail(v.error());
    validated_ = std::move(*v);
    stack_path_ = folder / "stack.ome.tif";
    zarr_path_ = folder / "stack.ome.zarr";
    const auto& out = validated_.plan.output;
    with_zarr_ = std::find(out.begin(), out.end(), "ome-zarr") != out.end();
    std::error_code ec;
    if (resume && !fs::exists(stack_path_, ec)) return fail(Errc::not_found, "{}: nothing to resume (no stack.ome.tif)", folder.string());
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
  }

  nlohmann::json start_document() const override {
    return {{"plan_name", "zstack"},
            {"kind", "zstack"},
            {"plan", to_json(validated_.plan)},
            {"num_points", validated_.plan.slices},
            {"slices_planned", validated_.plan.slices},
            {"first_slice", first_},
            {"hints", {{"dimensions", nlohmann::json::array({nlohmann::json::array({nlohmann::json::array({"z_um"}), "primary"})})}}}};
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
    return {{"name", "primary"},
            {"data_keys", std::move(keys)},
            {"object_keys", {{head, vs.settings.channels}, {focus, {"z_um"}}}},
            {"hints", {{"fields", vs.settings.channels}}},
            {"channels", vs.settings.channels},
            {"shape", {vs.settings.format_y, vs.settings.format_x}},
            {"dtype", pixel_type_name(vs.pixel_type)},
            {"voxel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um, validated_.plan.step_um}},
            {"file", "stack.ome.tif"}};
  }
  nlohmann::json resource_document() const override {
    return {{"spec", "OMETIFF"},
            {"resource_path", "stack.ome.tif"},
            {"resource_kwargs", {{"channels", validated_.settings.settings.channels}, {"dimension_order", "XYCZT"}}}};
  }
  void lock_devices(bool locked) override { microscope_.lock_for_run(locked); }

  Result<void> store(SliceItem& item, detail::RunContext& run) override {
    const auto t0 = Clock::now();
    if (auto r = writer_->append_slice(*item.frames, item.z_um, item.delta_t_s); !r) {
      return fail(r.error().with_context(fmt::format("storing slice {}", item.index)));
    }
    if (zarr_) {
      if (auto r = zarr_->append_slice(*item.frames); !r) return fail(r.error().with_context(fmt::format("storing slice {} in the OME-Zarr", item.index)));
    }
    const double write_s = seconds_since(t0);
    engine_.stored_ = item.index + 1;
    const auto now = std::chrono::system_clock::now();
    const auto& channels = validated_.settings.settings.channels;
    nlohmann::json data{{"slice", item.index},
                        {"z_um", item.z_um},
                        {"slices_stored", item.index + 1},
                        {"slices_planned", validated_.plan.slices},
                        {"stored_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(now.time_since_epoch()).count()},
                        {"delta_t_s", item.delta_t_s},
                        {"write_s", write_s},
                        {"recovered", false},
                        {"file", "stack.ome.tif"}};
    nlohmann::json external = nlohmann::json::object();
    for (std::size_t c = 0; c < channels.size(); ++c) {
      external[channels[c]] = {{"page", c + channels.size() * item.index}, {"channel", channels[c]}, {"slice", item.index}};
    }
    run.publish_event(item.index + 1, std::move(data), now, external, item.frames);
    return {};
  }

  // Slice by slice from the first not stored: each acquired with the retry policy, checked, labelled
  // and handed to the writer.
  detail::AcquireEnd acquire(detail::RunContext& run, detail::UnitSink<SliceItem>& sink) override {
    auto log = log::get("acquisition");
    const ZStackPlan& plan = validated_.plan;
    const auto& channels = validated_.settings.settings.channels;
    for (std::uint32_t k = first_; k < plan.slices; ++k) {
      if (!run.control.wait_while_paused()) return {std::nullopt, true};
      if (sink.storage_failed()) return {};
      const double z = plan.z_at(k);
      const auto t0 = Clock::now();
      std::uint32_t attempts = 1;
      auto frames = detail::acquire_with_retry(
          run.control, options_.retry, [&] { return microscope_.acquire_slice(static_cast<std::int32_t>(k), z, channels); },
          [&](const Error& e, std::uint32_t attempt, std::chrono::milliseconds backoff) {
            log->warn("slice {}: {} (attempt {} of {}; trying again in {} ms)", k, e.describe(), attempt, options_.retry.attempts,
                      backoff.count());
            ++engine_.retries_;
            ++run.outcome.retries;
          },
          attempts);
      if (!frames && run.control.aborted()) return {std::nullopt, true};
      if (!frames) {
        return {frames.error().with_context(attempts > 1 ? fmt::format("slice {} at z = {:g} um (after {} attempts)", k, z, attempts)
                                                         : fmt::format("slice {} at z = {:g} um", k, z))};
      }
      acquire_times_.push_back(seconds_since(t0));
      if (auto r = check_frames(*frames, k, z); !r) return {r.error()};
      engine_.acquired_ = k + 1;
      SliceItem item{k, z, run.elapsed_s(), Clock::now(), std::make_shared<const FrameSet>(std::move(*frames))};
      if (auto r = sink.push(std::move(item), fmt::format("slice {}", k)); !r) {
        return {r.error()};
      }
    }
    return {};
  }

  Result<void> close(detail::RunContext&, bool) override {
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
  std::string counted() const override { return fmt::format("after {} of {} slices", engine_.stored_.load(), validated_.plan.slices); }

  void conclude(nlohmann::json& report, nlohmann::json& stop, const detail::RunContext& run) override {
    summary_.stored = engine_.stored_.load();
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
  nlohmann::json timings() const override { return {{"acquire_slice", detail::timing_stats(acquire_times_)}}; }

 private:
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
};

AcquisitionEngine::AcquisitionEngine(hal::ConfocalMicroscope& microscope, EngineOptions options)
    : microscope_(microscope), options_(std::move(options)) {}

AcquisitionEngine::~AcquisitionEngine() = default;

Progress AcquisitionEngine::progress() const {
  return Progress{planned_.load(), acquired_.load(), stored_.load(), retries_.load(), state_.load(), queue()};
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
                      v->settings.channels.size() * plan.slices;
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
