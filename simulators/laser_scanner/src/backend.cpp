// SPDX-License-Identifier: GPL-3.0-or-later
// The sim-laser-scanner device. A sweep is columns of azimuth (h_step_deg apart over h_fov_deg) times
// rows of elevation (v_step_deg apart from v_min_deg to v_max_deg); a sector is `sector_deg` of columns.
// next_sector() traces the next sector on the calling thread (columns in parallel; every ray's noise and
// dropout come from a hash of its indices, so a scan is bit-identical whatever the thread count) and
// returns when the instrument would have finished it: at points_per_second x time_scale.
#include "lithoscan/simulators/laser_scanner/backend.hpp"

#include <atomic>
#include <cmath>
#include <condition_variable>
#include <mutex>
#include <numbers>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "lithoscan/hal/laser_scanner.hpp"
#include "lithoscan/simulators/laser_scanner/scene.hpp"
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"

namespace lithoscan::backends {
namespace {

using namespace lithoscan::hal;
using Clock = std::chrono::steady_clock;
constexpr const char* kBackend = "sim-laser-scanner";
constexpr double kDeg = std::numbers::pi / 180.0;

struct Faults {
  std::optional<std::int64_t> timeout_at_sector;
  std::optional<std::int64_t> disconnect_at_sector;
  double extra_sector_ms = 0.0;
};

struct Dropout {
  double base = 0.001;          // probability of losing any return
  double min_strength = 0.003;  // returns weaker than this are lost; up to twice this, some are
  double range_half_m = 40.0;   // range at which the return strength halves
};

struct ScannerWorld {
  std::uint64_t seed = 1;
  double time_scale = 1.0;
  Dropout dropout;
  Faults faults;
  std::shared_ptr<const sim::ScanScene> scene;
  std::atomic<bool> disconnected{false};
};

template <class T>
Result<void> read_optional(const ConfigNode& node, std::string_view key, T& target) {
  auto c = node.optional_child(key);
  if (!c) return {};
  auto v = c->as<T>();
  if (!v) return fail(v.error());
  target = *v;
  return {};
}

Result<std::shared_ptr<ScannerWorld>> world_of(BackendContext& ctx) {
  if (ctx.state) return std::static_pointer_cast<ScannerWorld>(ctx.state);
  auto w = std::make_shared<ScannerWorld>();
  const ConfigNode& s = ctx.section;
  if (!s.defined()) {
    return fail(Errc::parse_error, "the profile needs a 'backends: {}:' section with a 'scene' (see docs/hardware.md)", kBackend);
  }
  LITHOSCAN_TRY(s.check_keys({"seed", "time_scale", "scene", "dropout", "faults"}));
  std::int64_t seed = static_cast<std::int64_t>(w->seed);
  LITHOSCAN_TRY(read_optional(s, "seed", seed));
  w->seed = static_cast<std::uint64_t>(seed);
  LITHOSCAN_TRY(read_optional(s, "time_scale", w->time_scale));
  if (w->time_scale < 0.0 || w->time_scale > 100.0) {
    return fail(s.child("time_scale")->error(Errc::invalid_argument, "must be between 0 and 100"));
  }
  if (auto d = s.optional_child("dropout")) {
    LITHOSCAN_TRY(d->check_keys({"base", "min_strength", "range_half_m"}));
    LITHOSCAN_TRY(read_optional(*d, "base", w->dropout.base));
    LITHOSCAN_TRY(read_optional(*d, "min_strength", w->dropout.min_strength));
    LITHOSCAN_TRY(read_optional(*d, "range_half_m", w->dropout.range_half_m));
    if (w->dropout.base < 0 || w->dropout.base >= 1 || w->dropout.min_strength < 0 || !(w->dropout.range_half_m > 0)) {
      return fail(d->error(Errc::invalid_argument, "base must be in [0, 1), min_strength >= 0, range_half_m > 0"));
    }
  }
  if (auto f = s.optional_child("faults")) {
    LITHOSCAN_TRY(f->check_keys({"timeout_at_sector", "disconnect_at_sector", "extra_sector_ms"}));
    std::int64_t v = -1;
    if (f->has("timeout_at_sector")) {
      LITHOSCAN_TRY(read_optional(*f, "timeout_at_sector", v));
      w->faults.timeout_at_sector = v;
    }
    if (f->has("disconnect_at_sector")) {
      LITHOSCAN_TRY(read_optional(*f, "disconnect_at_sector", v));
      w->faults.disconnect_at_sector = v;
    }
    LITHOSCAN_TRY(read_optional(*f, "extra_sector_ms", w->faults.extra_sector_ms));
  }
  auto scene_node = s.child("scene");
  if (!scene_node) return fail(scene_node.error());
  const auto t0 = Clock::now();
  auto scene = sim::make_scene(*scene_node, w->seed);
  if (!scene) return fail(scene.error());
  w->scene = std::shared_ptr<const sim::ScanScene>(std::move(*scene));
  log::get("sim.laser_scanner")
      ->debug("{} scene built in {:.0f} ms", w->scene->kind(), std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  ctx.state = w;
  return w;
}

// Everything a sweep needs, fixed when it starts.
struct Sweep {
  Eigen::Vector3d station = Eigen::Vector3d::Zero();
  double heading_deg = 0, h_step = 0.1, v_step = 0.1, h_fov = 360, v_min = -60, v_max = 90, noise = 0.002;
  double pps = 1e6, max_range = 120, min_range = 0.6;
  std::uint32_t columns = 0, rows = 0, per_sector = 1, sectors = 0, next = 0;
  std::uint64_t id = 0;
  Clock::time_point started{};
  std::chrono::system_clock::time_point started_wall{};
};

struct ColumnOut {
  std::vector<Eigen::Vector3d> points;
  std::vector<Rgb> colors;
  std::vector<float> intensity, time, label, deviation, dx, dy, dz, thickness;
  std::uint64_t dropped = 0;
};

class SimLaserScanner final : public LaserScanner, public ScanTruthSource {
 public:
  SimLaserScanner(std::string name, std::shared_ptr<ScannerWorld> world) : LaserScanner(std::move(name), kBackend), world_(std::move(world)) {
    add_property(real_property("time_scale", "", world_->time_scale, 0.0, 100.0,
                               "Simulator only: 1 = real instrument timing, 0 = as fast as possible"));
    add_property(real_property("points_per_second", "1/s", 488000.0, 1000.0, 2.0e6, "Measurement rate (real timing)"));
    add_property(real_property("sector_deg", "deg", 10.0, 0.1, 360.0, "Azimuth covered by one delivered sector"));
    add_property(real_property("max_range_m", "m", 120.0, 1.0, 2000.0, "Longest range with a return"));
    add_property(real_property("min_range_m", "m", 0.6, 0.0, 50.0, "Shortest range with a return"));
    auto seed = integer_property("seed", "", static_cast<std::int64_t>(world_->seed), {}, {}, "Simulator only: scene and noise seed");
    seed.read_only = true;
    add_property(std::move(seed));
  }

  [[nodiscard]] bool busy() const override {
    std::lock_guard lock(mutex_);
    return running_;
  }

  Result<void> start_scan() override {
    if (!initialized()) return fail(Errc::not_initialized, "{}: initialise the scanner before scanning", name());
    if (world_->disconnected) return fail(Errc::disconnected, "{}: device disconnected (fault injected)", name());
    if (!emission()) return fail(Errc::invalid_argument, "{}: emission is off (the safe state); set emission = true to sweep", name());
    std::lock_guard lock(mutex_);
    if (running_) return fail(Errc::busy, "{}: a sweep is already running", name());
    Sweep s;
    s.station = Eigen::Vector3d(as_real(value("station_x_m")), as_real(value("station_y_m")), as_real(value("station_z_m")));
    s.heading_deg = as_real(value("heading_deg"));
    s.h_step = h_step_deg();
    s.v_step = v_step_deg();
    s.h_fov = h_fov_deg();
    s.v_min = v_min_deg();
    s.v_max = v_max_deg();
    s.noise = range_noise_m();
    s.pps = as_real(value("points_per_second"));
    s.max_range = as_real(value("max_range_m"));
    s.min_range = as_real(value("min_range_m"));
    if (!(s.v_max > s.v_min)) {
      return fail(Errc::invalid_argument, "{}: v_max_deg ({}) must be above v_min_deg ({})", name(), s.v_max, s.v_min);
    }
    if (!(s.max_range > s.min_range)) {
      return fail(Errc::invalid_argument, "{}: max_range_m ({}) must exceed min_range_m ({})", name(), s.max_range, s.min_range);
    }
    s.columns = static_cast<std::uint32_t>(std::max(1.0, std::round(s.h_fov / s.h_step)));
    s.rows = static_cast<std::uint32_t>(std::floor((s.v_max - s.v_min) / s.v_step + 1e-9)) + 1;
    s.per_sector = static_cast<std::uint32_t>(std::max(1.0, std::round(as_real(value("sector_deg")) / s.h_step)));
    s.sectors = (s.columns + s.per_sector - 1) / s.per_sector;
    s.id = ++sweeps_;
    s.started = Clock::now();
    s.started_wall = std::chrono::system_clock::now();
    sweep_ = s;
    running_ = true;
    log::get("sim.laser_scanner")
        ->debug("{}: sweep {} from ({:.3f}, {:.3f}, {:.3f}): {} x {} rays in {} sectors", name(), s.id, s.station.x(), s.station.y(),
                s.station.z(), s.columns, s.rows, s.sectors);
    return {};
  }

  Result<std::optional<PointSector>> next_sector(Clock::time_point deadline) override {
    Sweep s;
    {
      std::lock_guard lock(mutex_);
      if (!running_) return fail(Errc::invalid_argument, "{}: no sweep is running (call start_scan first)", name());
      if (sweep_.next >= sweep_.sectors) {
        running_ = false;
        return std::optional<PointSector>{};
      }
      s = sweep_;
    }
    const std::uint32_t k = s.next;
    if (world_->disconnected) return fail(Errc::disconnected, "{}: device disconnected (fault injected)", name());
    const auto& faults = world_->faults;
    if (faults.disconnect_at_sector && static_cast<std::int64_t>(k) == *faults.disconnect_at_sector) {
      world_->disconnected = true;
      note_error();
      stop();
      return fail(Errc::disconnected, "{}: device disconnected during sector {} (fault injected)", name(), k);
    }
    if (faults.timeout_at_sector && static_cast<std::int64_t>(k) == *faults.timeout_at_sector) {
      std::this_thread::sleep_until(deadline);
      note_error();
      return fail(Errc::timeout, "{}: sector {} did not arrive before its deadline (fault injected)", name(), k);
    }
    PointSector sector = trace(s, k);
    // Pace to the instrument: the sector is complete when its last ray has been measured.
    const std::uint32_t c1 = std::min(s.columns, (k + 1) * s.per_sector);
    const double scale = as_real(value("time_scale"));
    const double due_s = static_cast<double>(c1) * s.rows / s.pps * scale + faults.extra_sector_ms / 1000.0 * (k + 1);
    const auto due = s.started + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(due_s));
    sector.timestamp = std::chrono::system_clock::now();
    {
      std::unique_lock lock(mutex_);
      // The safe state (stop_scan from another thread) ends the wait at once.
      stopped_.wait_until(lock, std::min(due, deadline), [&] { return !running_ || sweep_.id != s.id; });
      if (running_ && sweep_.id == s.id && due > deadline) {
        note_error();
        return fail(Errc::timeout, "{}: sector {} of sweep {} was not complete before its deadline", name(), k, s.id);
      }
      sector.timestamp = std::chrono::system_clock::now();
      if (!running_ || sweep_.id != s.id) return fail(Errc::aborted, "{}: the sweep was stopped", name());
      sweep_.next = k + 1;
    }
    return std::optional<PointSector>(std::move(sector));
  }

  Result<void> stop_scan() override {
    stop();
    return {};
  }

  [[nodiscard]] std::vector<std::string> truth_labels() const override { return world_->scene->label_names(); }
  Result<std::vector<std::filesystem::path>> export_scan_truth(const std::filesystem::path& dir) const override {
    return world_->scene->export_truth(dir);
  }

 protected:
  Result<void> on_initialize() override {
    if (world_->disconnected) return fail(Errc::disconnected, "{}: device disconnected", name());
    return {};
  }
  Result<void> on_set(const PropertySpec&, const PropertyValue&) override {
    if (world_->disconnected) return fail(Errc::disconnected, "{}: device disconnected", name());
    return {};
  }

 private:
  void stop() {
    {
      std::lock_guard lock(mutex_);
      running_ = false;
    }
    stopped_.notify_all();
  }

  [[nodiscard]] PointSector trace(const Sweep& s, std::uint32_t k) const {
    const std::uint32_t c0 = k * s.per_sector;
    const std::uint32_t c1 = std::min(s.columns, c0 + s.per_sector);
    std::vector<ColumnOut> cols(c1 - c0);
    const auto& scene = *world_->scene;
    const bool lined = scene.has_thickness_truth();
    const Dropout& drop = world_->dropout;
    const std::uint64_t station_key = sim::hash64(std::bit_cast<std::uint64_t>(s.station.x()) ^
                                                  sim::hash64(std::bit_cast<std::uint64_t>(s.station.y()) ^
                                                              sim::hash64(std::bit_cast<std::uint64_t>(s.station.z()))));
    const double az0 = s.h_fov >= 360.0 ? 0.0 : -0.5 * s.h_fov;
    parallel_for(c0, c1, [&](std::size_t c) {
      ColumnOut& out = cols[c - c0];
      const double az = (s.heading_deg + az0 + static_cast<double>(c) * s.h_step) * kDeg;
      const double ca = std::cos(az), sa = std::sin(az);
      for (std::uint32_t r = 0; r < s.rows; ++r) {
        const double el = (s.v_min + r * s.v_step) * kDeg;
        const Eigen::Vector3d dir(std::cos(el) * ca, std::cos(el) * sa, std::sin(el));
        const std::uint64_t key = sim::hash64(world_->seed ^ station_key ^ sim::hash64((static_cast<std::uint64_t>(c) << 32) | r));
        const auto hit = scene.cast(s.station, dir, s.max_range);
        if (!hit || hit->range_m < s.min_range) {
          ++out.dropped;
          continue;
        }
        const double range = hit->range_m;
        const double cos_inc = std::fabs(dir.dot(hit->normal));
        const double falloff = range / drop.range_half_m;
        const double strength = static_cast<double>(hit->reflectance) * cos_inc / (1.0 + falloff * falloff);
        const double p_drop =
            drop.base + (1.0 - drop.base) * std::clamp((2.0 * drop.min_strength - strength) / std::max(drop.min_strength, 1e-12), 0.0, 1.0);
        if (sim::hash_uniform(key) < p_drop) {
          ++out.dropped;
          continue;
        }
        const double u1 = std::max(sim::hash_uniform(key ^ 0xA5A5A5A5ULL), 1e-300);
        const double u2 = sim::hash_uniform(key ^ 0x5A5A5A5AULL);
        const double gauss = std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
        const double measured = range + s.noise * gauss;
        const Eigen::Vector3d p = s.station + measured * dir;
        const Eigen::Vector3d to_true = (range - measured) * dir;
        out.points.push_back(p);
        out.colors.push_back(hit->color);
        out.intensity.push_back(static_cast<float>(std::clamp(std::sqrt(strength) * (1.0 + 0.03 * gauss), 0.0, 1.0)));
        out.time.push_back(static_cast<float>((static_cast<double>(c) * s.rows + r) / s.pps));
        out.label.push_back(static_cast<float>(hit->label));
        out.deviation.push_back(hit->truth);
        if (lined) out.thickness.push_back(hit->thickness);
        out.dx.push_back(static_cast<float>(to_true.x()));
        out.dy.push_back(static_cast<float>(to_true.y()));
        out.dz.push_back(static_cast<float>(to_true.z()));
      }
    });
    PointSector sector;
    sector.index = k;
    sector.sectors_total = s.sectors;
    sector.azimuth_start_deg = s.heading_deg + az0 + c0 * s.h_step;
    sector.azimuth_end_deg = s.heading_deg + az0 + c1 * s.h_step;
    std::size_t total = 0;
    for (const auto& c : cols) {
      total += c.points.size();
      sector.dropped_returns += c.dropped;
    }
    auto& pc = sector.points;
    pc.unit = "m";
    pc.points.reserve(total);
    pc.colors.reserve(total);
    pc.intensity.reserve(total);
    auto& time = pc.scalars["time_s"];
    auto& label = pc.scalars["truth_label"];
    auto& dev = pc.scalars["truth_deviation"];
    auto& dx = pc.scalars["truth_dx"];
    auto& dy = pc.scalars["truth_dy"];
    auto& dz = pc.scalars["truth_dz"];
    for (const auto& c : cols) {
      pc.points.insert(pc.points.end(), c.points.begin(), c.points.end());
      pc.colors.insert(pc.colors.end(), c.colors.begin(), c.colors.end());
      pc.intensity.insert(pc.intensity.end(), c.intensity.begin(), c.intensity.end());
      time.insert(time.end(), c.time.begin(), c.time.end());
      label.insert(label.end(), c.label.begin(), c.label.end());
      dev.insert(dev.end(), c.deviation.begin(), c.deviation.end());
      dx.insert(dx.end(), c.dx.begin(), c.dx.end());
      dy.insert(dy.end(), c.dy.begin(), c.dy.end());
      dz.insert(dz.end(), c.dz.begin(), c.dz.end());
    }
    if (lined) {
      auto& th = pc.scalars["truth_thickness"];
      th.reserve(total);
      for (const auto& c : cols) th.insert(th.end(), c.thickness.begin(), c.thickness.end());
    }
    return sector;
  }

  std::shared_ptr<ScannerWorld> world_;
  mutable std::mutex mutex_;
  std::condition_variable stopped_;
  bool running_ = false;
  Sweep sweep_{};
  std::uint64_t sweeps_ = 0;
};

}  // namespace

void register_sim_laser_scanner(Registry& registry) {
  registry.add({kBackend, Role::laser_scanner,
                "Simulated terrestrial laser scanner: rays into a seeded scene (tunnel) with noise, dropouts and truth", {}},
               [](const DeviceConfig& config, BackendContext& ctx) -> Result<std::unique_ptr<Device>> {
                 auto world = world_of(ctx);
                 if (!world) return fail(world.error());
                 return std::unique_ptr<Device>(std::make_unique<SimLaserScanner>(config.name, *world));
               });
}

}  // namespace lithoscan::backends
