// SPDX-License-Identifier: GPL-3.0-or-later
// The sim-confocal devices. They share one SimWorld (the BackendContext state): the phantom, the time
// scale, the fault plan and pointers to the sibling devices, so the scan head can image with the laser
// line, objective, focus and detector settings of the moment.
#include "lithoscan/simulators/confocal/backend.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <optional>
#include <thread>
#include <tuple>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/hal/ground_truth.hpp"
#include "lithoscan/hal/optics.hpp"
#include "lithoscan/hal/roles.hpp"
#include "lithoscan/hal/stage_calibration.hpp"
#include "lithoscan/simulators/confocal/imaging.hpp"
#include "lithoscan/simulators/confocal/phantom.hpp"

namespace lithoscan::backends {
namespace {

using namespace lithoscan::hal;
using Clock = std::chrono::steady_clock;
constexpr const char* kBackend = "sim-confocal";

struct Faults {
  std::optional<std::int64_t> scan_timeout_at_slice;
  std::optional<std::int64_t> scan_timeout_repeats;  // how often that timeout fires (unset: every time)
  std::optional<std::int64_t> disconnect_at_slice;
  std::optional<std::int64_t> stuck_focus_at_move;
  std::optional<std::int64_t> corrupt_frame_at_slice;
  double extra_scan_ms = 0.0;  // added to every frame (slow instrument, for back-pressure tests)
};

class SimScanHead;
class SimFocus;
class SimStage;

// The stage's error model (docs/configuration.md, `stage:`): where the stage really goes when it is
// commanded to (x, y). Per move and axis: backlash (the true position lags the commanded one by half
// the backlash against the direction of the last move), a normal repeatability error (sigma) and a
// uniform random error (up to +-random_error_um); over time a slow drift along a seeded direction.
// Random numbers are counter based (seed, move, axis), so a run is reproducible.
struct StageModel {
  double x_min_um = -1200.0, x_max_um = 1200.0, y_min_um = -1200.0, y_max_um = 1200.0;
  double repeatability_um = 0.0;  // sigma of a normal error per move
  double backlash_um = 0.0;
  double drift_um_per_h = 0.0;
  double random_error_um = 0.0;   // uniform in [-r, r] per move and axis
  // The sample's polished surface in focus coordinates at stage position (x, y) (a mounted sample is
  // never quite level): offset + tilt_x x / 1000 + tilt_y y / 1000 um (tilts in um per mm).
  double surface_offset_um = 0.0;
  double surface_tilt_x = 0.0, surface_tilt_y = 0.0;
  bool configured = false;        // the profile gave a `stage:` section
  // The true stage-to-image transform (`stage.to_image: {rotation_deg, flip_x, flip_y, scale}`): the
  // field moves over the sample by to_image * (stage move). Identity by default.
  hal::StageCalibration to_image;
  [[nodiscard]] double surface_um(double x_um, double y_um) const {
    return surface_offset_um + surface_tilt_x * x_um / 1000.0 + surface_tilt_y * y_um / 1000.0;
  }
};

struct SimWorld {
  std::uint64_t seed = 20240607;
  std::atomic<double> time_scale{1.0};
  sim::PhantomParams phantom_params;
  sim::ImagingParams imaging;
  Faults faults;
  double focus_min_um = -100.0;
  double focus_max_um = 800.0;
  StageModel stage_model;

  std::mutex phantom_mutex;
  std::shared_ptr<sim::RockPhantom> phantom;  // built on first use (profiles can be listed without it)

  std::mutex devices_mutex;
  LaserSource* laser = nullptr;
  ObjectiveTurret* turret = nullptr;
  SimFocus* focus = nullptr;
  SimStage* stage = nullptr;
  std::map<std::string, Detector*> detectors;

  std::atomic<bool> disconnected{false};
  std::string disconnect_reason;
  std::atomic<std::int64_t> moves{0};
  std::atomic<std::int64_t> timeouts_fired{0};

  std::shared_ptr<const sim::RockPhantom> get_phantom() {
    std::lock_guard lock(phantom_mutex);
    if (!phantom) {
      const auto t0 = Clock::now();
      phantom = std::make_shared<sim::RockPhantom>(phantom_params);
      phantom->index_for_imaging(sim::kImagingPadding);
      log::get("sim.confocal")
          ->debug("phantom built: {} pores and fractures in {:.0f} ms", phantom->pores().ellipsoids.size(),
                  std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    }
    return phantom;
  }

  Result<void> check(std::string_view device) const {
    if (disconnected.load()) return fail(Errc::disconnected, "{}: device disconnected ({})", device, disconnect_reason);
    return {};
  }

  // Sleeps `d` scaled by the time scale.
  void pace(std::chrono::duration<double> d) const {
    const double s = time_scale.load();
    if (s > 0.0 && d.count() > 0.0) std::this_thread::sleep_for(std::chrono::duration<double>(d.count() * s));
  }
};

// Attaches a device to its slot in the shared world for the device's lifetime, so the scan head can
// reach its siblings (and never a destroyed one).
template <class T>
class Attached {
 public:
  Attached(SimWorld& world, T* SimWorld::*slot, T* self) : world_(world), slot_(slot) {
    std::lock_guard lock(world_.devices_mutex);
    world_.*slot_ = self;
  }
  ~Attached() {
    std::lock_guard lock(world_.devices_mutex);
    world_.*slot_ = nullptr;
  }
  Attached(const Attached&) = delete;
  Attached& operator=(const Attached&) = delete;

 private:
  SimWorld& world_;
  T* SimWorld::*slot_;
};

Result<std::optional<std::int64_t>> optional_int(const ConfigNode& node, std::string_view key) {
  auto c = node.optional_child(key);
  if (!c) return std::optional<std::int64_t>{};
  auto v = c->as<std::int64_t>();
  if (!v) return fail(v.error());
  return std::optional<std::int64_t>{*v};
}

Result<std::shared_ptr<SimWorld>> world_of(BackendContext& ctx) {
  if (ctx.state) return std::static_pointer_cast<SimWorld>(ctx.state);
  auto w = std::make_shared<SimWorld>();
  const ConfigNode& s = ctx.section;
  if (s.defined()) {
    LITHOSCAN_TRY(s.check_keys({"seed", "time_scale", "phantom", "imaging", "faults", "focus_range_um", "stage"}));
    auto seed = s.get_or<std::int64_t>("seed", static_cast<std::int64_t>(w->seed));
    if (!seed) return fail(seed.error());
    w->seed = static_cast<std::uint64_t>(*seed);
    auto scale = s.get_or<double>("time_scale", 1.0);
    if (!scale) return fail(scale.error());
    if (*scale < 0.0 || *scale > 1.0) {
      return fail(s.child("time_scale")->error(Errc::invalid_argument,
                                               fmt::format("{:g} is out of range (limits: 0 to 1)", *scale)));
    }
    w->time_scale = *scale;
    if (auto r = s.optional_child("focus_range_um")) {
      auto v = r->as_list<double>();
      if (!v) return fail(v.error());
      if (v->size() != 2 || (*v)[0] >= (*v)[1]) {
        return fail(r->error(Errc::invalid_argument, "expected [min, max] with min < max"));
      }
      w->focus_min_um = (*v)[0];
      w->focus_max_um = (*v)[1];
    }
    if (auto st = s.optional_child("stage")) {
      LITHOSCAN_TRY(st->check_keys({"range_x_um", "range_y_um", "repeatability_um", "backlash_um", "drift_um_per_h",
                                    "random_error_um", "surface_offset_um", "surface_tilt_um_per_mm", "to_image"}));
      auto& m = w->stage_model;
      m.configured = true;
      if (auto ti = st->optional_child("to_image")) {
        LITHOSCAN_TRY(ti->check_keys({"rotation_deg", "flip_x", "flip_y", "scale"}));
        double rotation = 0.0, to_scale = 1.0;
        LITHOSCAN_TRY(read_ranged(*ti, {{"rotation_deg", &rotation, -180.0, 180.0}, {"scale", &to_scale, 0.5, 2.0}}));
        auto fx = ti->get_or<bool>("flip_x", false);
        if (!fx) return fail(fx.error());
        auto fy = ti->get_or<bool>("flip_y", false);
        if (!fy) return fail(fy.error());
        m.to_image = hal::compose(rotation, *fx, *fy, to_scale);
        m.to_image.source = ti->where();
      }
      for (const auto& [key, lo, hi] : {std::tuple{"range_x_um", &m.x_min_um, &m.x_max_um}, std::tuple{"range_y_um", &m.y_min_um, &m.y_max_um}}) {
        auto r = st->optional_child(key);
        if (!r) continue;
        auto v = r->as_list<double>();
        if (!v) return fail(v.error());
        if (v->size() != 2 || (*v)[0] >= (*v)[1]) return fail(r->error(Errc::invalid_argument, "expected [min, max] with min < max"));
        *lo = (*v)[0];
        *hi = (*v)[1];
      }
      struct Key {
        const char* name;
        double* target;
        double hi;
      };
      if (auto t = st->optional_child("surface_tilt_um_per_mm")) {
        auto v = t->as_list<double>();
        if (!v) return fail(v.error());
        if (v->size() != 2 || std::fabs((*v)[0]) > 200.0 || std::fabs((*v)[1]) > 200.0) {
          return fail(t->error(Errc::invalid_argument, "expected [x, y] um per mm, each -200 to 200"));
        }
        m.surface_tilt_x = (*v)[0];
        m.surface_tilt_y = (*v)[1];
      }
      if (auto o = st->optional_child("surface_offset_um")) {
        auto v = o->as<double>();
        if (!v) return fail(v.error());
        if (std::fabs(*v) > 500.0) return fail(o->error(Errc::invalid_argument, fmt::format("{:g} is out of range (limits: -500 to 500)", *v)));
        m.surface_offset_um = *v;
      }
      const Key keys[] = {{"repeatability_um", &m.repeatability_um, 100.0},
                          {"backlash_um", &m.backlash_um, 100.0},
                          {"drift_um_per_h", &m.drift_um_per_h, 1000.0},
                          {"random_error_um", &m.random_error_um, 100.0}};
      for (const auto& k : keys) {
        auto c = st->optional_child(k.name);
        if (!c) continue;
        auto v = c->as<double>();
        if (!v) return fail(v.error());
        if (*v < 0.0 || *v > k.hi) {
          return fail(c->error(Errc::invalid_argument, fmt::format("{:g} is out of range (limits: 0 to {:g})", *v, k.hi)));
        }
        *k.target = *v;
      }
    }
    if (auto im = s.optional_child("imaging")) {
      LITHOSCAN_TRY(im->check_keys({"photons_pore", "photons_matrix", "photons_reflection", "photons_transmission",
                                    "attenuation_length_um", "bleach_per_slice", "vignetting", "read_noise_photons",
                                    "pedestal_fraction", "noise"}));
      struct Key {
        const char* name;
        double* target;
        double lo, hi;
      };
      auto& ip = w->imaging;
      const Key keys[] = {{"photons_pore", &ip.photons_pore, 0, 1e6},
                          {"photons_matrix", &ip.photons_matrix, 0, 1e6},
                          {"photons_reflection", &ip.photons_reflection, 0, 1e6},
                          {"photons_transmission", &ip.photons_transmission, 0, 1e6},
                          {"attenuation_length_um", &ip.attenuation_length_um, 1, 1e9},
                          {"bleach_per_slice", &ip.bleach_per_slice, 0, 1},
                          {"vignetting", &ip.vignetting, 0, 0.9},
                          {"read_noise_photons", &ip.read_noise_photons, 0, 1000},
                          {"pedestal_fraction", &ip.pedestal_fraction, 0, 0.5}};
      for (const auto& k : keys) {
        auto c = im->optional_child(k.name);
        if (!c) continue;
        auto v = c->as<double>();
        if (!v) return fail(v.error());
        if (*v < k.lo || *v > k.hi) {
          return fail(c->error(Errc::invalid_argument, fmt::format("{} is out of range ({} to {})", *v, k.lo, k.hi)));
        }
        *k.target = *v;
      }
      auto noise = im->get_or<bool>("noise", true);
      if (!noise) return fail(noise.error());
      ip.noise = *noise;
    }
    if (auto f = s.optional_child("faults")) {
      LITHOSCAN_TRY(f->check_keys({"scan_timeout_at_slice", "disconnect_at_slice", "stuck_focus_at_move",
                                   "corrupt_frame_at_slice", "extra_scan_ms", "scan_timeout_repeats"}));
      auto a = optional_int(*f, "scan_timeout_at_slice");
      if (!a) return fail(a.error());
      w->faults.scan_timeout_at_slice = *a;
      auto rep = optional_int(*f, "scan_timeout_repeats");
      if (!rep) return fail(rep.error());
      w->faults.scan_timeout_repeats = *rep;
      auto b = optional_int(*f, "disconnect_at_slice");
      if (!b) return fail(b.error());
      w->faults.disconnect_at_slice = *b;
      auto c = optional_int(*f, "stuck_focus_at_move");
      if (!c) return fail(c.error());
      w->faults.stuck_focus_at_move = *c;
      auto d = optional_int(*f, "corrupt_frame_at_slice");
      if (!d) return fail(d.error());
      w->faults.corrupt_frame_at_slice = *d;
      auto e = f->get_or<double>("extra_scan_ms", 0.0);
      if (!e) return fail(e.error());
      w->faults.extra_scan_ms = std::max(0.0, *e);
    }
  }
  auto phantom = sim::PhantomParams::from_config(s.defined() ? s.optional_child("phantom").value_or(ConfigNode{}) : ConfigNode{},
                                                 w->seed);
  if (!phantom) return fail(phantom.error());
  w->phantom_params = *phantom;
  w->imaging.seed = w->seed;
  ctx.state = w;
  return w;
}

// ---------------------------------------------------------------------------------------------------

class SimLaser final : public LaserSource {
 public:
  SimLaser(std::string name, std::shared_ptr<SimWorld> world)
      : LaserSource(std::move(name), kBackend, sp5_laser_lines()), world_(std::move(world)) {}

 protected:
  Result<void> on_set(const PropertySpec&, const PropertyValue&) override { return world_->check(name()); }

 private:
  std::shared_ptr<SimWorld> world_;
  Attached<LaserSource> attached_{*world_, &SimWorld::laser, this};
};

class SimTurret final : public ObjectiveTurret {
 public:
  SimTurret(std::string name, std::shared_ptr<SimWorld> world)
      : ObjectiveTurret(std::move(name), kBackend, sp5_objectives()), world_(std::move(world)) {}

 protected:
  Result<void> select_objective(const Objective& o) override {
    LITHOSCAN_TRY(world_->check(name()));
    if (o.name != current_.name) world_->pace(std::chrono::milliseconds(400));  // the turret rotates
    current_ = o;
    return {};
  }

 private:
  std::shared_ptr<SimWorld> world_;
  Attached<ObjectiveTurret> attached_{*world_, &SimWorld::turret, this};
  Objective current_;
};

class SimFocus final : public FocusDrive {
 public:
  SimFocus(std::string name, std::shared_ptr<SimWorld> world)
      : FocusDrive(std::move(name), kBackend, world->focus_min_um, world->focus_max_um), world_(std::move(world)) {}

  [[nodiscard]] bool busy() const override {
    std::lock_guard lock(mutex_);
    return stuck_ || Clock::now() < settled_at_;
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(world_->check(name()));
    std::lock_guard lock(mutex_);
    from_ = to_ = as_real(value("position_um"));
    return {};
  }

  Result<void> begin_move(double z_um) override {
    LITHOSCAN_TRY(world_->check(name()));
    const std::int64_t move = world_->moves.fetch_add(1);
    const double from = read_position();
    const double travel_s = std::fabs(z_um - from) / speed_um_s();
    const double total_s = (travel_s + settle_ms() / 1000.0) * world_->time_scale.load();
    std::lock_guard lock(mutex_);
    from_ = from;
    to_ = z_um;
    started_ = Clock::now();
    travel_ = std::chrono::duration<double>(travel_s * world_->time_scale.load());
    settled_at_ = started_ + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(total_s));
    if (world_->faults.stuck_focus_at_move && move == *world_->faults.stuck_focus_at_move) {
      stuck_ = true;
      log::get("sim.confocal")->warn("{}: fault injected: stuck at move {}", name(), move);
    }
    return {};
  }

  // Stops where it is: the move ends at the position reached now.
  Result<void> halt() override {
    const double here = read_position();
    std::lock_guard lock(mutex_);
    from_ = to_ = here;
    travel_ = std::chrono::duration<double>(0.0);
    settled_at_ = std::min(settled_at_, Clock::now());
    return {};
  }

  [[nodiscard]] double read_position() const override {
    std::lock_guard lock(mutex_);
    if (stuck_) return from_;
    const auto elapsed = std::chrono::duration<double>(Clock::now() - started_);
    if (travel_.count() <= 0.0 || elapsed >= travel_) return to_;
    return from_ + (to_ - from_) * (elapsed / travel_);
  }

 private:
  std::shared_ptr<SimWorld> world_;
  Attached<SimFocus> attached_{*world_, &SimWorld::focus, this};
  mutable std::mutex mutex_;
  double from_ = 0.0, to_ = 0.0;
  Clock::time_point started_{};
  Clock::time_point settled_at_{};
  std::chrono::duration<double> travel_{0.0};
  bool stuck_ = false;
};

// The simulated xy stage: travel time at the set speed plus settling, and the error model of
// StageModel deciding the true position the scan head images (the reported position stays the
// commanded one, as a stepper's step count does).
class SimStage final : public XyStage, public StageTruthSource {
 public:
  SimStage(std::string name, std::shared_ptr<SimWorld> world)
      : XyStage(std::move(name), kBackend, world->stage_model.x_min_um, world->stage_model.x_max_um, world->stage_model.y_min_um,
                world->stage_model.y_max_um),
        world_(std::move(world)) {}

  [[nodiscard]] bool busy() const override {
    std::lock_guard lock(mutex_);
    return Clock::now() < settled_at_;
  }

  [[nodiscard]] std::pair<double, double> true_position_um() const override {
    std::lock_guard lock(mutex_);
    const auto& m = world_->stage_model;
    const double hours = std::chrono::duration<double>(Clock::now() - powered_).count() / 3600.0;
    const double drift = m.drift_um_per_h * hours;
    return {true_x_ + drift * std::cos(drift_angle_), true_y_ + drift * std::sin(drift_angle_)};
  }

  [[nodiscard]] std::pair<double, double> true_field_um() const override {
    const auto [x, y] = true_position_um();
    const auto f = world_->stage_model.to_image.to_image(x, y);
    return {f[0], f[1]};
  }

  // The simulator knows its axes: a tile plan takes it as calibrated (the identity) when the profile
  // gives no calibration, so a `to_image` transform then shows what an uncalibrated stage does.
  [[nodiscard]] bool needs_calibration() const override { return false; }

  [[nodiscard]] std::vector<std::pair<std::string, double>> error_model() const override {
    const auto& m = world_->stage_model;
    const auto t = hal::decompose(m.to_image);
    return {{"repeatability_um", m.repeatability_um}, {"backlash_um", m.backlash_um}, {"drift_um_per_h", m.drift_um_per_h},
            {"drift_direction_rad", drift_angle_},    {"random_error_um", m.random_error_um}, {"seed", static_cast<double>(world_->seed)},
            {"surface_offset_um", m.surface_offset_um}, {"surface_tilt_x_um_per_mm", m.surface_tilt_x},
            {"surface_tilt_y_um_per_mm", m.surface_tilt_y}, {"to_image_m00", m.to_image.m[0]},
            {"to_image_m01", m.to_image.m[1]}, {"to_image_m10", m.to_image.m[2]}, {"to_image_m11", m.to_image.m[3]},
            {"to_image_rotation_deg", t.rotation_deg}, {"to_image_flip", t.flip ? 1.0 : 0.0}, {"to_image_scale", t.scale}};
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(world_->check(name()));
    std::lock_guard lock(mutex_);
    x_ = true_x_ = as_real(value("x_um"));
    y_ = true_y_ = as_real(value("y_um"));
    powered_ = Clock::now();
    drift_angle_ = 2.0 * 3.14159265358979323846 * unit(sim::splitmix64(world_->seed ^ 0x57A6E0D1F7ULL));
    return {};
  }

  Result<void> begin_move(double x_um, double y_um) override { return move(x_um, y_um, false); }
  Result<void> begin_home() override { return move(0.0, 0.0, true); }

  Result<void> halt() override {
    std::lock_guard lock(mutex_);
    settled_at_ = std::min(settled_at_, Clock::now());
    return {};
  }

  [[nodiscard]] std::pair<double, double> read_position() const override {
    std::lock_guard lock(mutex_);
    return {x_, y_};
  }

 private:
  static double unit(std::uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }

  // The true position of one axis after a move from `from` to `to` (commanded), move number `n`.
  double true_axis(double from, double to, int& direction, std::uint64_t n, std::uint64_t axis) const {
    const auto& m = world_->stage_model;
    if (to > from) direction = 1;
    else if (to < from) direction = -1;
    const std::uint64_t key = sim::splitmix64(world_->seed ^ sim::splitmix64((n << 2) | axis));
    const double u1 = std::max(unit(key), 1e-300), u2 = unit(sim::splitmix64(key ^ 1)), u3 = unit(sim::splitmix64(key ^ 2));
    const double normal = std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * 3.14159265358979323846 * u2);  // Box-Muller
    return to - 0.5 * m.backlash_um * direction + m.repeatability_um * normal + m.random_error_um * (2.0 * u3 - 1.0);
  }

  Result<void> move(double x_um, double y_um, bool homing) {
    LITHOSCAN_TRY(world_->check(name()));
    const double seconds = homing ? (std::max(x_max_um() - x_min_um(), y_max_um() - y_min_um()) / speed_um_s() + settle_ms() / 1000.0)
                                  : move_seconds(x_um, y_um);
    std::lock_guard lock(mutex_);
    const bool moves = homing || x_um != x_ || y_um != y_;
    if (moves) {
      const std::uint64_t n = moves_++;
      if (homing) dir_x_ = dir_y_ = 0;  // the reference switch takes the backlash out
      true_x_ = homing ? 0.0 : true_axis(x_, x_um, dir_x_, n, 0);
      true_y_ = homing ? 0.0 : true_axis(y_, y_um, dir_y_, n, 1);
    }
    x_ = x_um;
    y_ = y_um;
    settled_at_ = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds * world_->time_scale.load()));
    return {};
  }

  std::shared_ptr<SimWorld> world_;
  Attached<SimStage> attached_{*world_, &SimWorld::stage, this};
  mutable std::mutex mutex_;
  double x_ = 0.0, y_ = 0.0;            // commanded (reported)
  double true_x_ = 0.0, true_y_ = 0.0;  // where the stage really is (before drift)
  int dir_x_ = 0, dir_y_ = 0;           // direction of the last move per axis (backlash side)
  std::uint64_t moves_ = 0;
  double drift_angle_ = 0.0;
  Clock::time_point powered_ = Clock::now();
  Clock::time_point settled_at_{};
};

class SimDetector final : public Detector {
 public:
  SimDetector(std::string name, std::string channel, std::shared_ptr<SimWorld> world)
      : Detector(std::move(name), kBackend, std::move(channel)), world_(std::move(world)) {
    std::lock_guard lock(world_->devices_mutex);
    world_->detectors[this->channel()] = this;
  }
  ~SimDetector() override {
    std::lock_guard lock(world_->devices_mutex);
    world_->detectors.erase(channel());
  }

 protected:
  Result<void> on_set(const PropertySpec&, const PropertyValue&) override { return world_->check(name()); }

 private:
  std::shared_ptr<SimWorld> world_;
};

class SimScanHead final : public ScanHead, public GroundTruthSource {
 public:
  SimScanHead(std::string name, std::shared_ptr<SimWorld> world) : ScanHead(std::move(name), kBackend), world_(std::move(world)) {
    const auto& size = world_->phantom_params.size_um;
    // At most 1: slower than the real instrument would overrun the deadlines that real timing implies
    // (use faults.extra_scan_ms to slow frames down on purpose).
    add_property(real_property("time_scale", "", world_->time_scale.load(), 0.0, 1.0,
                               "Simulator only: 1 = real instrument timing, 0 = as fast as possible"));
    add_property(real_property("stage_x_um", "um", size[0] / 2, 0.0, size[0], "Simulator only: field centre x in the phantom"));
    add_property(real_property("stage_y_um", "um", size[1] / 2, 0.0, size[1], "Simulator only: field centre y in the phantom"));
    auto seed = integer_property("seed", "", static_cast<std::int64_t>(world_->seed), {}, {}, "Simulator only: phantom and noise seed");
    seed.read_only = true;
    add_property(std::move(seed));
    auto scanning = bool_property("scanning", false, "Simulator only: a frame is being scanned (the safe state ends it)");
    scanning.read_only = true;
    add_property(std::move(scanning));
  }

  Result<FrameSet> scan(const ScanRequest& request) override {
    const auto started = Clock::now();
    LITHOSCAN_TRY(world_->check(name()));
    std::uint64_t generation = 0;
    {
      std::lock_guard lock(stop_mutex_);
      generation = stop_generation_;
    }
    update_value("scanning", true);
    struct Done {
      SimScanHead* head;
      ~Done() { head->update_value("scanning", false); }
    } done{this};
    const auto& faults = world_->faults;
    if (faults.disconnect_at_slice && request.z_index == *faults.disconnect_at_slice) {
      world_->disconnect_reason = fmt::format("fault injected at slice {}", request.z_index);
      world_->disconnected = true;
      note_error();
      return fail(Errc::disconnected, "{}: device disconnected during slice {} (fault injected)", name(), request.z_index);
    }
    if (faults.scan_timeout_at_slice && request.z_index == *faults.scan_timeout_at_slice &&
        (!faults.scan_timeout_repeats || world_->timeouts_fired.fetch_add(1) < *faults.scan_timeout_repeats)) {
      std::this_thread::sleep_until(request.deadline);
      note_error();
      return fail(Errc::timeout, "{}: frame of slice {} did not arrive before its deadline (fault injected)", name(),
                  request.z_index);
    }

    sim::ImagingParams prm = world_->imaging;
    std::vector<sim::ChannelImaging> channels;
    std::pair<double, double> stage{0.0, 0.0};
    {
      std::lock_guard lock(world_->devices_mutex);
      if (!world_->laser || !world_->turret || !world_->focus) {
        return fail(Errc::not_found, "{}: the profile lacks a sim-confocal laser, turret or focus drive", name());
      }
      const Objective obj = world_->turret->current();
      const double wavelength = static_cast<double>(world_->laser->wavelength_nm());
      prm.width = format_x();
      prm.height = format_y();
      const double field = scan_field_um(obj, zoom());
      prm.pixel_x_um = field / prm.width;
      prm.pixel_y_um = field / prm.height;
      prm.lateral_sigma_um = fwhm_to_sigma(lateral_fwhm_um(wavelength, obj.numerical_aperture));
      prm.axial_sigma_um = fwhm_to_sigma(axial_fwhm_um(wavelength, obj.numerical_aperture, obj.refractive_index));
      prm.laser_power_factor = world_->laser->enabled() ? world_->laser->power_pct() / 20.0 : 0.0;
      prm.z_um = world_->focus->position_um();
      stage = stage_offset();
      prm.z_um -= world_->stage_model.surface_um(stage.first, stage.second);  // depth below the surface
      for (std::size_t i = 0; i < request.channels.size(); ++i) {
        const auto it = world_->detectors.find(request.channels[i]);
        if (it == world_->detectors.end()) {
          return fail(Errc::invalid_argument, "{}: no detector for channel '{}'", name(), request.channels[i]);
        }
        sim::ChannelImaging c;
        c.name = request.channels[i];
        c.index = static_cast<std::int32_t>(i);
        c.kind = c.name == "reflection"     ? sim::ChannelKind::reflection
                 : c.name == "transmission" ? sim::ChannelKind::transmission
                                            : sim::ChannelKind::fluorescence;
        c.gain = it->second->gain();
        c.offset = it->second->offset();
        channels.push_back(c);
      }
    }
    prm.bit_depth = bit_depth();
    prm.slice_index = request.z_index;
    prm.origin_um = Eigen::Vector3d(as_real(value("stage_x_um")) + stage.first - 0.5 * (prm.width - 1) * prm.pixel_x_um,
                                    as_real(value("stage_y_um")) + stage.second - 0.5 * (prm.height - 1) * prm.pixel_y_um, 0.0);
    auto phantom = world_->get_phantom();
    FrameSet frames = sim::render_slice(*phantom, prm, channels);
    const auto now = std::chrono::system_clock::now();
    for (auto& f : frames) {
      f.timestamp = now;
      f.sequence = sequence_;
    }
    ++sequence_;
    if (faults.corrupt_frame_at_slice && request.z_index == *faults.corrupt_frame_at_slice && !frames.empty()) {
      frames.front().truncate(frames.front().bytes() / 2);  // a short transfer
      log::get("sim.confocal")->warn("{}: fault injected: truncated frame at slice {}", name(), request.z_index);
    }
    // Pace to the instrument's frame time.
    const double scale = world_->time_scale.load();
    const auto frame = std::chrono::duration<double>(frame_time()) * scale +
                       std::chrono::duration<double, std::milli>(faults.extra_scan_ms);
    const auto until = started + std::chrono::duration_cast<Clock::duration>(frame);
    if (until > request.deadline) {
      std::this_thread::sleep_until(request.deadline);
      note_error();
      return fail(Errc::timeout, "{}: frame of slice {} took longer than its deadline", name(), request.z_index);
    }
    {
      std::unique_lock lock(stop_mutex_);
      if (stopped_.wait_until(lock, until, [&] { return stop_generation_ != generation; })) {
        return fail(Errc::aborted, "{}: the frame of slice {} was stopped (safe state)", name(), request.z_index);
      }
    }
    return frames;
  }

  Result<std::vector<std::filesystem::path>> export_ground_truth(const StackGeometry& g,
                                                                 const std::filesystem::path& dir) const override {
    auto phantom = world_->get_phantom();
    std::pair<double, double> stage{0.0, 0.0};
    {
      std::lock_guard lock(world_->devices_mutex);
      stage = stage_offset();
    }
    const Eigen::Vector3d origin(as_real(value("stage_x_um")) + stage.first - 0.5 * (g.width - 1) * g.pixel_x_um,
                                 as_real(value("stage_y_um")) + stage.second - 0.5 * (g.height - 1) * g.pixel_y_um,
                                 g.z_first_um - world_->stage_model.surface_um(stage.first, stage.second));
    const Eigen::Vector3d extent((g.width - 1) * g.pixel_x_um, (g.height - 1) * g.pixel_y_um,
                                 (g.slices > 0 ? g.slices - 1 : 0) * g.z_step_um);
    const double spacing = std::clamp(std::min(g.pixel_x_um, g.z_step_um), 0.5, 2.0);  // volume sampling
    PoreModel truth = phantom->truth_in_box(origin, origin + extent, origin, spacing);
    const auto& pp = phantom->params();
    truth.description = fmt::format(
        "sim-confocal RockPhantom seed {}, block {}x{}x{} um, target porosity {}; stack origin at phantom ({:.3f}, "
        "{:.3f}, {:.3f}) um",
        pp.seed, pp.size_um[0], pp.size_um[1], pp.size_um[2], pp.porosity, origin.x(), origin.y(), origin.z());
    const auto file = dir / "truth.json";
    LITHOSCAN_TRY(truth.save_json(file));
    return std::vector<std::filesystem::path>{file};
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(world_->check(name()));
    // Build the phantom now, not during the first slice, and index it for the widest PSF it can meet.
    auto phantom = world_->get_phantom();
    (void)phantom;
    return {};
  }

  Result<void> on_set(const PropertySpec& spec, const PropertyValue& v) override {
    LITHOSCAN_TRY(world_->check(name()));
    if (spec.name == "time_scale") world_->time_scale = as_real(v);
    return {};
  }

  Result<void> stop_scanning() override {
    {
      std::lock_guard lock(stop_mutex_);
      ++stop_generation_;
    }
    update_value("scanning", false);  // the mirrors stop now; scan() returns Errc::aborted when it wakes
    stopped_.notify_all();
    return {};
  }

 private:
  // The true position of the xy stage (0, 0 without one): the field centre is (stage_x_um, stage_y_um)
  // in the phantom plus it. Called with world_->devices_mutex held.
  std::pair<double, double> stage_offset() const {
    return world_->stage != nullptr ? static_cast<const StageTruthSource*>(world_->stage)->true_field_um()
                                    : std::pair<double, double>{0.0, 0.0};
  }

  std::shared_ptr<SimWorld> world_;
  std::mutex stop_mutex_;
  std::condition_variable stopped_;
  std::uint64_t stop_generation_ = 0;  // bumped by the safe state: a frame in progress ends
  std::uint64_t sequence_ = 0;
};

template <class T, class... Extra>
DeviceFactory factory(Extra... extra) {
  return [extra...](const DeviceConfig& config, BackendContext& ctx) -> Result<std::unique_ptr<Device>> {
    auto world = world_of(ctx);
    if (!world) return fail(world.error());
    return std::unique_ptr<Device>(std::make_unique<T>(config.name, *world));
  };
}

}  // namespace

void register_sim_confocal(Registry& registry) {
  registry.add({kBackend, Role::laser_source, "Simulated laser: the SP5 lines of paper 000, Table 1", {}},
               factory<SimLaser>());
  registry.add({kBackend, Role::objective_turret, "Simulated turret: 10x/0.3, 20x/0.5, 40x/0.85 (Table 2)", {}},
               factory<SimTurret>());
  registry.add({kBackend, Role::focus_drive, "Simulated focus drive with travel time and settling", {}},
               factory<SimFocus>());
  registry.add({kBackend, Role::xy_stage,
                "Simulated xy stage with travel time, settling and an error model (backends.sim-confocal.stage)", {}},
               factory<SimStage>());
  registry.add({kBackend, Role::scan_head, "Simulated scan head imaging the rock phantom", {}}, factory<SimScanHead>());
  registry.add({kBackend, Role::detector, "Simulated detector channel (key: channel)", {"channel"}},
               [](const DeviceConfig& config, BackendContext& ctx) -> Result<std::unique_ptr<Device>> {
                 auto world = world_of(ctx);
                 if (!world) return fail(world.error());
                 auto channel = config.node.get<std::string>("channel");
                 if (!channel) return fail(channel.error());
                 const std::string c = canonical_channel(*channel);
                 const auto& known = known_channels();
                 if (std::find(known.begin(), known.end(), c) == known.end()) {
                   return fail(config.node.child("channel")->error(
                       Errc::invalid_argument,
                       fmt::format("unknown channel '{}' (allowed: fluorescence, reflection, transmission)", *channel)));
                 }
                 return std::unique_ptr<Device>(std::make_unique<SimDetector>(config.name, c, *world));
               });
}

}  // namespace lithoscan::backends
