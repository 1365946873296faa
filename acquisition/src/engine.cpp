// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/acquisition/engine.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "run_support.hpp"

namespace lithoscan::acquisition {
namespace {

using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

using detail::new_run_id;
using detail::seconds_since;

nlohmann::json stats(std::vector<double> v) { return detail::timing_stats(std::move(v)); }

nlohmann::json device_snapshot(const hal::ConfocalMicroscope& m) {
  nlohmann::json list = nlohmann::json::array();
  for (auto* d : m.all_devices()) list.push_back(detail::device_json(*d));
  return list;
}

struct SliceItem {
  std::uint32_t index = 0;
  double z_um = 0;
  double delta_t_s = 0;
  Clock::time_point acquired_at;
  std::shared_ptr<const FrameSet> frames;
};

}  // namespace

AcquisitionEngine::AcquisitionEngine(hal::ConfocalMicroscope& microscope, EngineOptions options)
    : microscope_(microscope), options_(std::move(options)) {}

AcquisitionEngine::~AcquisitionEngine() = default;

Progress AcquisitionEngine::progress() const {
  Progress p{planned_.load(), acquired_.load(), stored_.load(), retries_.load(), state_.load(), {}};
  std::lock_guard lock(queue_mutex_);
  if (queue_counters_) p.queue = queue_counters_();
  return p;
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

Result<RunSummary> AcquisitionEngine::run(const ZStackPlan& plan_in, const fs::path& folder,
                                          const DocumentCallback& on_document, RunOptions run_options) {
  auto log = log::get("acquisition");
  if (auto claimed = detail::claim_engine(state_, "engine"); !claimed) return fail(claimed.error());
  control_.reset();
  planned_ = acquired_ = stored_ = retries_ = 0;
  auto back_to_idle = [&](Error e) {
    state_ = RunState::idle;
    return fail(std::move(e));
  };

  // 1. Validate everything before anything moves or is written.
  auto validated = validate(plan_in);
  if (!validated) return back_to_idle(validated.error());
  const ZStackPlan& plan = validated->plan;
  const hal::ValidatedSettings& vs = validated->settings;
  const fs::path stack_path = folder / "stack.ome.tif";
  std::error_code ec;
  bool created_folder = false;
  if (run_options.resume && !fs::exists(stack_path, ec)) {
    return back_to_idle(Error{Errc::not_found, fmt::format("{}: nothing to resume (no stack.ome.tif)", folder.string())});
  }
  if (auto r = detail::check_run_folder(folder, run_options.resume); !r) return back_to_idle(r.error());
  auto free = free_disk_bytes(folder);
  if (free && static_cast<double>(*free) < static_cast<double>(validated->planned_bytes) * options_.disk_margin) {
    return back_to_idle(Error{Errc::resource_exhausted,
                              fmt::format("{}: the stack needs {:.1f} MB but only {:.1f} MB are free", folder.string(),
                                          validated->planned_bytes / 1e6 * options_.disk_margin, *free / 1e6)});
  }

  // 2. Set the instrument up.
  auto applied = microscope_.apply(plan.settings, plan.start_um, plan.last_z(), plan.step_um);
  if (!applied) return back_to_idle(plan.locate(applied.error()));
  if (plan.time_scale) {
    if (auto r = microscope_.scan_head().set("time_scale", *plan.time_scale); !r) return back_to_idle(r.error());
  }
  if (!fs::exists(folder, ec)) {
    fs::create_directories(folder, ec);
    if (ec) return back_to_idle(Error{Errc::io_error, fmt::format("{}: cannot create the folder: {}", folder.string(), ec.message())});
    created_folder = true;
  }
  // Held while the run writes: `lithoscan process` and a second engine on the same folder are refused.
  auto folder_lock = try_lock_file(folder / "run.lock");
  if (!folder_lock) return back_to_idle(folder_lock.error().with_context("the run folder is in use"));

  // 3. Open the stack.
  const auto started_wall = std::chrono::system_clock::now();
  const auto started = Clock::now();
  formats::OmeMetadata meta;
  meta.image_name = plan.name.empty() ? folder.filename().string() : plan.name;
  meta.width = vs.settings.format_x;
  meta.height = vs.settings.format_y;
  meta.pixel_type = vs.pixel_type;
  meta.significant_bits = static_cast<std::uint8_t>(vs.bit_depth);
  meta.voxel = VoxelSize{vs.pixel_size_um, vs.pixel_size_y_um, plan.step_um};
  for (const auto& ch : vs.settings.channels) {
    meta.channels.push_back({ch, ch == "transmission" ? std::optional<double>{} : std::optional<double>(static_cast<double>(vs.settings.laser_nm))});
  }
  meta.acquisition_date = started_wall;
  meta.microscope_model = options_.profile_name.empty() ? std::string("Lithoscan instrument") : options_.profile_name;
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

  Result<formats::OmeTiffWriter> opened = run_options.resume ? formats::OmeTiffWriter::open_existing(stack_path, options_.fsync)
                                                             : formats::OmeTiffWriter::create(stack_path, meta, plan.slices,
                                                                                              formats::TiffFlavour::automatic,
                                                                                              options_.fsync);
  if (!opened) {
    if (created_folder) fs::remove_all(folder, ec);
    return back_to_idle(opened.error());
  }
  formats::OmeTiffWriter writer = std::move(*opened);
  if (run_options.resume) {
    const auto& m = writer.metadata();
    if (m.width != meta.width || m.height != meta.height || m.pixel_type != meta.pixel_type ||
        m.channels.size() != meta.channels.size()) {
      return back_to_idle(Error{Errc::invalid_argument,
                                fmt::format("{}: the stored stack ({}x{}, {} channels) does not match the plan ({}x{}, {} "
                                            "channels)", stack_path.string(), m.width, m.height, m.channels.size(),
                                            meta.width, meta.height, meta.channels.size())});
    }
  }
  const std::uint32_t first = writer.slices();

  RunSummary summary;
  summary.run_id = options_.run_id.empty() ? new_run_id() : options_.run_id;
  summary.planned = plan.slices;
  summary.first_slice = first;
  summary.folder = folder;
  summary.warnings = vs.warnings;
  summary.files.push_back(stack_path);
  planned_ = plan.slices;
  stored_ = first;
  acquired_ = first;

  // Documents: sequence numbers continue across a resume (events.jsonl keeps every document).
  const fs::path events_path = folder / "events.jsonl";
  const std::uint64_t seq_start = run_options.resume ? detail::documents_in(events_path) : 0;
  detail::DocumentPublisher publisher(events_path, summary.run_id, on_document, seq_start);
  auto publish = [&](DocumentKind kind, nlohmann::json body, std::shared_ptr<const FrameSet> frames = nullptr) {
    publisher.publish(kind, std::move(body), std::move(frames));
  };

  // Ground truth, when the source knows it.
  hal::StackGeometry geometry{vs.settings.format_x, vs.settings.format_y, plan.slices, vs.pixel_size_um,
                              vs.pixel_size_y_um, plan.start_um, plan.step_um};
  if (const auto* truth = dynamic_cast<const hal::GroundTruthSource*>(&microscope_.scan_head())) {
    auto files = truth->export_ground_truth(geometry, folder);
    if (files) {
      summary.files.insert(summary.files.end(), files->begin(), files->end());
    } else {
      summary.warnings.push_back("ground truth not exported: " + files.error().message);
    }
  }

  nlohmann::json report;
  report["format"] = "lithoscan-run";
  report["version"] = 1;
  report["run_id"] = summary.run_id;
  report["software"] = {{"name", kProjectName}, {"version", kVersion}};
  report["plan"] = to_json(plan);
  report["profile"] = options_.profile_name;
  report["settings"] = {
      {"objective", vs.objective.name},     {"magnification", vs.objective.magnification},
      {"numerical_aperture", vs.objective.numerical_aperture}, {"immersion", vs.objective.immersion},
      {"laser_nm", vs.settings.laser_nm},   {"format", {vs.settings.format_x, vs.settings.format_y}},
      {"scan_hz", vs.settings.scan_hz},     {"zoom", vs.settings.zoom},
      {"bidirectional", vs.settings.bidirectional}, {"line_average", vs.settings.line_average},
      {"bit_depth", vs.bit_depth},          {"channels", vs.settings.channels}};
  report["derived"] = {{"pixel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um}},
                       {"voxel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um, plan.step_um}},
                       {"scan_field_um", vs.scan_field_um},
                       {"lateral_fwhm_um", vs.lateral_fwhm_um},
                       {"axial_fwhm_um", vs.axial_fwhm_um},
                       {"nyquist_z_step_um", vs.nyquist_z_step_um},
                       {"frame_time_s", std::chrono::duration<double>(vs.frame_time).count()},
                       {"planned_bytes", validated->planned_bytes}};
  report["warnings"] = summary.warnings;
  report["instrument"] = device_snapshot(microscope_);
  report["started"] = utc_timestamp(started_wall);
  report["state"] = "running";
  report["files"] = {"stack.ome.tif"};
  if (auto r = write_file_atomic(folder / "run.json", report.dump(2) + "\n"); !r) log->warn("{}", r.error().describe());

  microscope_.lock_for_run(true);
  publish(DocumentKind::start, {{"time", utc_timestamp(started_wall)},
                                {"plan", to_json(plan)},
                                {"slices_planned", plan.slices},
                                {"first_slice", first},
                                {"resumed", run_options.resume},
                                {"folder", folder.string()},
                                {"warnings", summary.warnings}});
  publish(DocumentKind::descriptor, {{"stream", "primary"},
                                     {"channels", vs.settings.channels},
                                     {"shape", {vs.settings.format_y, vs.settings.format_x}},
                                     {"dtype", pixel_type_name(vs.pixel_type)},
                                     {"voxel_size_um", {vs.pixel_size_um, vs.pixel_size_y_um, plan.step_um}},
                                     {"file", "stack.ome.tif"}});
  for (const auto& w : summary.warnings) log->warn("{}", w);
  state_ = RunState::running;

  // 4. The writer thread: store, make durable, then announce.
  std::vector<double> write_times, latency_times;
  detail::StorageThread<SliceItem> storage(options_.queue_capacity, [&](SliceItem& item) -> Result<void> {
    const auto t0 = Clock::now();
    if (auto r = writer.append_slice(*item.frames, item.z_um, item.delta_t_s); !r) {
      return fail(r.error().with_context(fmt::format("storing slice {}", item.index)));
    }
    const double write_s = seconds_since(t0);
    write_times.push_back(write_s);
    latency_times.push_back(seconds_since(item.acquired_at));
    stored_ = item.index + 1;
    publish(DocumentKind::event, {{"slice", item.index},
                                  {"z_um", item.z_um},
                                  {"slices_stored", item.index + 1},
                                  {"slices_planned", plan.slices},
                                  {"time", utc_timestamp(std::chrono::system_clock::now())},
                                  {"stored_unix_us", std::chrono::duration_cast<std::chrono::microseconds>(
                                                         std::chrono::system_clock::now().time_since_epoch()).count()},
                                  {"delta_t_s", item.delta_t_s},
                                  {"write_s", write_s},
                                  {"file", "stack.ome.tif"}},
            item.frames);
    return {};
  });
  {
    std::lock_guard lock(queue_mutex_);
    queue_counters_ = [&storage] { return storage.counters(); };
  }

  // 5. Acquire.
  std::optional<Error> acquire_error;
  bool aborted = false;
  std::vector<double> acquire_times, wait_times;
  for (std::uint32_t k = first; k < plan.slices; ++k) {
    if (!control_.wait_while_paused()) {
      aborted = true;
      break;
    }
    if (storage.failed()) break;
    const double z = plan.z_at(k);
    const auto t0 = Clock::now();
    std::uint32_t attempts = 1;
    auto frames = detail::acquire_with_retry(
        control_, options_.retry, [&] { return microscope_.acquire_slice(static_cast<std::int32_t>(k), z, vs.settings.channels); },
        [&](const Error& e, std::uint32_t attempt, std::chrono::milliseconds backoff) {
          log->warn("slice {}: {} (attempt {} of {}; trying again in {} ms)", k, e.describe(), attempt, options_.retry.attempts, backoff.count());
          ++retries_;
        },
        attempts);
    if (!frames && control_.aborted()) {
      aborted = true;
      break;
    }
    if (!frames) {
      acquire_error = frames.error().with_context(attempts > 1 ? fmt::format("slice {} at z = {:g} um (after {} attempts)", k, z, attempts)
                                                               : fmt::format("slice {} at z = {:g} um", k, z));
      break;
    }
    acquire_times.push_back(seconds_since(t0));
    if (frames->size() != vs.settings.channels.size()) {
      acquire_error = Error{Errc::corrupted_data, fmt::format("slice {}: the scan head returned {} frames for {} channels", k,
                                                              frames->size(), vs.settings.channels.size())};
      break;
    }
    bool bad = false;
    for (std::size_t c = 0; c < frames->size(); ++c) {
      auto& f = (*frames)[c];
      if (auto r = f.validate(); !r || f.width() != vs.settings.format_x || f.height() != vs.settings.format_y ||
                                 f.pixel_type() != vs.pixel_type) {
        acquire_error = r ? Error{Errc::corrupted_data, fmt::format("slice {}: frame of channel '{}' is {}x{} {}, expected {}x{} {}", k,
                                                                    f.channel, f.width(), f.height(), pixel_type_name(f.pixel_type()),
                                                                    vs.settings.format_x, vs.settings.format_y,
                                                                    pixel_type_name(vs.pixel_type))}
                          : r.error().with_context(fmt::format("slice {}", k));
        bad = true;
        break;
      }
      f.z_index = static_cast<std::int32_t>(k);
      f.z_um = z;
      f.channel = vs.settings.channels[c];
      f.channel_index = static_cast<std::int32_t>(c);
    }
    if (bad) break;
    acquired_ = k + 1;
    SliceItem item{k, z, seconds_since(started), Clock::now(), std::make_shared<const FrameSet>(std::move(*frames))};
    const auto w0 = Clock::now();
    const auto status = storage.push(std::move(item), options_.queue_timeout);
    wait_times.push_back(seconds_since(w0));
    if (status == QueueStatus::timeout) {
      acquire_error = Error{Errc::resource_exhausted,
                            fmt::format("slice {}: storage did not keep up: the queue of {} slices stayed full for {} ms",
                                        k, options_.queue_capacity, options_.queue_timeout.count())};
      break;
    }
    if (status == QueueStatus::closed) break;
  }

  // 6. Finishing: drain and store what was acquired, close, release the instrument.
  state_ = RunState::finishing;
  storage.finish();
  std::optional<Error> writer_error = storage.error();
  if (auto r = writer.close(); !r && !writer_error) writer_error = r.error();
  microscope_.lock_for_run(false);
  if (auto r = microscope_.laser().set("enabled", false); !r) log->warn("closing the laser shutter: {}", r.error().describe());

  summary.stored = stored_.load();
  summary.queue = storage.counters();
  {
    std::lock_guard lock(queue_mutex_);
    queue_counters_ = nullptr;
  }
  summary.wall_s = seconds_since(started);
  summary.retries = retries_.load();
  auto end = detail::end_of_run(writer_error, acquire_error, aborted, control_.interrupted(),
                                fmt::format("after {} of {} slices", summary.stored, plan.slices));
  summary.state = end.state;
  summary.error = std::move(end.error);

  const auto& wc = writer.counters();
  report["state"] = run_state_name(summary.state);
  report["exit_status"] = detail::exit_status(summary.state);
  if (summary.error) report["reason"] = {{"code", errc_name(summary.error->code)}, {"message", summary.error->message}};
  report["ended"] = utc_timestamp(std::chrono::system_clock::now());
  report["wall_s"] = summary.wall_s;
  report["counters"] = {{"slices_planned", plan.slices},
                        {"slices_acquired", acquired_.load()},
                        {"slices_stored", summary.stored},
                        {"first_slice", first},
                        {"frames_dropped", summary.queue.dropped},
                        {"queue_capacity", summary.queue.capacity},
                        {"queue_high_water", summary.queue.high_water},
                        {"queue_push_timeouts", summary.queue.push_timeouts},
                        {"retries", summary.retries},
                        {"bytes_written", wc.bytes},
                        {"write_s", wc.write_seconds},
                        {"sync_s", wc.sync_seconds}};
  // Device counters (frames, packets, retries ...) at the end of the run, for the run report.
  nlohmann::json device_counters = nlohmann::json::object();
  for (auto* d : microscope_.all_devices()) {
    nlohmann::json c = nlohmann::json::object();
    for (const auto& counter : d->counters()) c[counter.name] = counter.value;
    device_counters[d->name()] = std::move(c);
  }
  report["device_counters"] = std::move(device_counters);
  report["timings"] = {{"acquire_slice", stats(acquire_times)},
                       {"queue_wait", stats(wait_times)},
                       {"write_slice", stats(write_times)},
                       {"acquired_to_stored", stats(latency_times)}};
  if (!fs::exists(folder / "truth.json", ec)) report["files"] = {"stack.ome.tif"};
  else report["files"] = {"stack.ome.tif", "truth.json"};
  detail::conclude_run(summary, std::move(report), folder, events_path,
                       {{"slices_stored", summary.stored}, {"slices_planned", plan.slices}, {"wall_s", summary.wall_s}}, publisher, "run");
  state_ = summary.state;
  return summary;
}

}  // namespace lithoscan::acquisition
