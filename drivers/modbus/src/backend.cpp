// SPDX-License-Identifier: GPL-3.0-or-later
// The "modbus" back end: focus drive, objective turret, laser source and generic (auxiliary) devices
// of a register-mapped controller. Profile:
//
//   devices:
//     - {name: focus, role: focus_drive, backend: modbus, map: focus}
//     - {name: heater, role: auxiliary, backend: modbus, map: stage_heater}
//   backends:
//     modbus: {description: modbus/lc-200.yaml, transport: tcp, host: 127.0.0.1, port: 502, unit_id: 1,
//              timeout_ms: 200, retries: 2}
//
// A device entry may carry its own `description` and `connection: {...}` (a second controller).
// Devices on the same connection share one ModbusLink.
#include "lithoscan/drivers/modbus/backend.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <mutex>
#include <set>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/drivers/modbus/link.hpp"
#include "lithoscan/hal/roles.hpp"

namespace lithoscan::backends {
namespace {

using namespace lithoscan::hal;
using namespace lithoscan::drivers::modbus;
using Clock = std::chrono::steady_clock;
constexpr const char* kBackend = "modbus";

auto logger() { return log::get("drivers.modbus"); }

const std::vector<std::string>& link_keys() {
  static const std::vector<std::string> keys{"transport", "host", "port", "device", "baud", "parity", "data_bits",
                                             "stop_bits", "unit_id", "timeout_ms", "retries"};
  return keys;
}

// Reads the connection keys present in `node` over `base`.
Result<LinkSettings> parse_link(const ConfigNode& node, LinkSettings base) {
  if (!node.defined()) return base;
  auto get_int = [&](std::string_view key, int& target, int lo, int hi) -> Result<void> {
    auto c = node.optional_child(key);
    if (!c) return {};
    auto v = c->as<int>();
    if (!v) return fail(v.error());
    if (*v < lo || *v > hi) return fail(c->error(Errc::invalid_argument, fmt::format("{} is out of range ({} to {})", *v, lo, hi)));
    target = *v;
    return {};
  };
  if (auto t = node.optional_child("transport")) {
    auto v = t->as<std::string>();
    if (!v) return fail(v.error());
    if (*v != "tcp" && *v != "rtu") return fail(t->error(Errc::invalid_argument, "allowed: tcp, rtu"));
    base.transport = *v;
  }
  if (auto h = node.get_or<std::string>("host", base.host); h) base.host = *h; else return fail(h.error());
  if (auto d = node.get_or<std::string>("device", base.device); d) base.device = *d; else return fail(d.error());
  LITHOSCAN_TRY(get_int("port", base.port, 0, 65535));
  LITHOSCAN_TRY(get_int("baud", base.baud, 50, 4000000));
  LITHOSCAN_TRY(get_int("data_bits", base.data_bits, 5, 8));
  LITHOSCAN_TRY(get_int("stop_bits", base.stop_bits, 1, 2));
  LITHOSCAN_TRY(get_int("unit_id", base.unit_id, 0, 255));
  LITHOSCAN_TRY(get_int("retries", base.retries, 0, 100));
  int timeout = static_cast<int>(base.timeout.count());
  LITHOSCAN_TRY(get_int("timeout_ms", timeout, 1, 600000));
  base.timeout = std::chrono::milliseconds(timeout);
  if (auto p = node.optional_child("parity")) {
    auto v = p->as<std::string>();
    if (!v) return fail(v.error());
    if (*v != "N" && *v != "E" && *v != "O") return fail(p->error(Errc::invalid_argument, "allowed: N, E, O"));
    base.parity = (*v)[0];
  }
  if (base.transport == "rtu" && base.device.empty()) return fail(node.error(Errc::invalid_argument, "an rtu connection needs `device`"));
  return base;
}

struct ModbusContext {
  std::mutex mutex;
  LinkSettings defaults;
  std::string default_description;
  std::map<std::string, std::shared_ptr<RegisterMap>> maps;   // by resolved path
  std::map<std::string, std::shared_ptr<ModbusLink>> links;   // by LinkSettings::key()
};

std::filesystem::path resolve(const ConfigNode& node, const std::string& file) {
  std::filesystem::path p(file);
  if (p.is_absolute()) return p;
  std::error_code ec;
  const std::filesystem::path source(node.source());
  if (std::filesystem::is_regular_file(source, ec)) return source.parent_path() / p;
  return p;
}

Result<std::shared_ptr<ModbusContext>> context_of(BackendContext& ctx) {
  if (ctx.state) return std::static_pointer_cast<ModbusContext>(ctx.state);
  auto c = std::make_shared<ModbusContext>();
  if (ctx.section.defined()) {
    std::vector<std::string> known = link_keys();
    known.emplace_back("description");
    LITHOSCAN_TRY(ctx.section.check_keys(known));
    auto settings = parse_link(ctx.section, c->defaults);
    if (!settings) return fail(settings.error());
    c->defaults = *settings;
    if (auto d = ctx.section.optional_child("description")) {
      auto text = d->as<std::string>();
      if (!text) return fail(text.error());
      c->default_description = resolve(*d, *text).string();
    }
  }
  ctx.state = c;
  return c;
}

struct Binding {
  std::shared_ptr<ModbusLink> link;
  std::shared_ptr<RegisterMap> map;
  const MappedDevice* device = nullptr;
};

Result<Binding> bind(const DeviceConfig& config, BackendContext& backend, std::string_view kind) {
  auto ctx = context_of(backend);
  if (!ctx) return fail(ctx.error());
  auto& c = **ctx;
  std::lock_guard lock(c.mutex);
  std::string description = c.default_description;
  if (auto d = config.node.optional_child("description")) {
    auto text = d->as<std::string>();
    if (!text) return fail(text.error());
    description = resolve(*d, *text).string();
  }
  if (description.empty()) {
    return fail(config.node.error(Errc::parse_error, "no Modbus device description: set backends.modbus.description or `description`"));
  }
  Binding b;
  auto& map = c.maps[description];
  if (!map) {
    auto loaded = load_register_map(description);
    if (!loaded) return fail(loaded.error().with_context(fmt::format("{}: device description", config.name)));
    map = std::make_shared<RegisterMap>(std::move(*loaded));
  }
  b.map = map;
  auto key = config.node.get_or<std::string>("map", config.name);
  if (!key) return fail(key.error());
  b.device = map->find(*key);
  if (b.device == nullptr) {
    std::string names;
    for (const auto& d : map->devices) names += (names.empty() ? "" : ", ") + d.key;
    return fail(config.node.error(Errc::invalid_argument,
                                  fmt::format("{} describes no device '{}' (devices: {})", description, *key, names)));
  }
  if (b.device->kind != kind) {
    return fail(config.node.error(Errc::invalid_argument, fmt::format("device '{}' of {} is a {}, not a {}", *key, description,
                                                                      b.device->kind, kind)));
  }
  LinkSettings settings = c.defaults;
  if (auto conn = config.node.optional_child("connection")) {
    LITHOSCAN_TRY(conn->check_keys(link_keys()));
    auto s = parse_link(*conn, settings);
    if (!s) return fail(s.error());
    settings = *s;
  }
  auto& link = c.links[settings.key()];
  if (!link) link = std::make_shared<ModbusLink>(settings);
  b.link = link;
  return b;
}

void add_link_counters(std::vector<DeviceCounter>& out, const ModbusLink& link) {
  const auto c = link.counters();
  out.push_back({"modbus_requests", c.requests, "Modbus requests answered (the whole link)"});
  out.push_back({"modbus_retries", c.retries, "Extra attempts after no reply, a garbled reply or a lost connection"});
  out.push_back({"modbus_timeouts", c.timeouts, "Attempts without a reply within the timeout"});
  out.push_back({"modbus_garbled", c.garbled, "Replies that failed validation (CRC, transaction, unit)"});
  out.push_back({"modbus_exceptions", c.exceptions, "Modbus exception replies"});
  out.push_back({"modbus_reconnects", c.reconnects, "Connections (re)established"});
  out.push_back({"modbus_failures", c.failures, "Requests that failed after every attempt"});
}

// Status polling shared by the moving devices: busy bit, fault code, host-side settling.
class StatusPoller {
 public:
  StatusPoller(const Binding& b) : binding_(b) {}

  // True while moving (or settling); an error when the link fails or the controller reports a fault.
  Result<bool> poll(double settle_ms) const {
    LITHOSCAN_TRY(check_error());
    const RegisterSpec* status = binding_.device->find("status");
    if (status == nullptr) return false;
    auto raw = binding_.link->read_registers(status->table, status->address, 1, fmt::format("read {}", status->where()));
    if (!raw) return fail(raw.error());
    const bool moving = (((*raw)[0] >> binding_.device->busy_bit) & 1u) != 0;
    std::lock_guard lock(mutex_);
    if (moving) {
      settling_ = false;
      return true;
    }
    if (!settling_) {
      settling_ = true;
      settled_at_ = Clock::now() + std::chrono::microseconds(static_cast<std::int64_t>(settle_ms * 1000.0));
    }
    return Clock::now() < settled_at_;
  }

  void command_sent() const {
    std::lock_guard lock(mutex_);
    settling_ = false;
  }

  Result<void> check_error() const {
    const RegisterSpec* error = binding_.device->find("error");
    if (error == nullptr) return {};
    auto code = binding_.link->read_value(*error, binding_.map->word_order);
    if (!code) return fail(code.error());
    if (*code != 0.0) {
      return fail(Errc::hardware_fault, "the controller reports {} ({})", error->code_text(static_cast<std::int64_t>(*code)),
                  error->where());
    }
    return {};
  }

 private:
  Binding binding_;
  mutable std::mutex mutex_;
  mutable bool settling_ = false;
  mutable Clock::time_point settled_at_{};
};

// ---------------------------------------------------------------------------------------------------

// What the moving devices on the controller share (the focus drive, the xy stage): the binding, status
// polling (busy bit, fault code, settling), the link's counters, the optional speed register and stop
// coil. Role is FocusDrive or XyStage.
template <class Role>
class ModbusMover : public Role {
 public:
  template <class... RoleArgs>
  ModbusMover(const Binding& b, double default_speed, double max_speed, std::string_view speed_help, RoleArgs&&... role_args)
      : Role(std::forward<RoleArgs>(role_args)...), b_(b), poller_(b_) {
    if (const auto* speed = b_.device->find("speed")) {
      this->add_property(real_property("speed_um_s", "um/s", std::clamp(default_speed, speed->min.value_or(1.0), speed->max.value_or(max_speed)),
                                       speed->min.value_or(1.0), speed->max.value_or(max_speed), std::string(speed_help)));
    }
  }

  [[nodiscard]] bool busy() const override {
    auto b = poll_busy();
    return !b || *b;
  }
  [[nodiscard]] Result<bool> poll_busy() const override { return poller_.poll(this->settle_ms()); }
  [[nodiscard]] std::vector<DeviceCounter> counters() const override {
    auto out = Role::counters();
    add_link_counters(out, *b_.link);
    return out;
  }

 protected:
  // Connects, checks the fault code and writes the speed where the controller has the register.
  Result<void> open_link() {
    LITHOSCAN_TRY(b_.link->connect());
    LITHOSCAN_TRY(poller_.check_error());
    if (const auto* speed = b_.device->find("speed")) LITHOSCAN_TRY(b_.link->write_value(*speed, this->speed_um_s(), b_.map->word_order));
    return {};
  }
  Result<double> read_register(const char* key) const { return b_.link->read_value(*b_.device->find(key), b_.map->word_order); }
  Result<void> command(const char* key, double value) {
    poller_.command_sent();
    return b_.link->write_value(*b_.device->find(key), value, b_.map->word_order);
  }

  Result<void> on_set(const PropertySpec& spec, const PropertyValue& v) override {
    if (spec.name == "speed_um_s") {
      if (const auto* speed = b_.device->find("speed")) return b_.link->write_value(*speed, as_real(v), b_.map->word_order);
      return {};
    }
    return Role::on_set(spec, v);
  }
  // The controller's stop command where the description has one; otherwise the role's own halt.
  Result<void> halt() override {
    if (const auto* stop = b_.device->find("stop")) return b_.link->write_value(*stop, 1.0, b_.map->word_order);
    return Role::halt();
  }

  Binding b_;
  StatusPoller poller_;
};

class ModbusFocus final : public ModbusMover<FocusDrive> {
 public:
  ModbusFocus(std::string name, const Binding& b)
      : ModbusMover(b, 1000.0, 1e5, "Travel speed (controller register)", std::move(name), kBackend,
                    b.device->find("target")->min.value_or(-1e6), b.device->find("target")->max.value_or(1e6)) {}

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(open_link());
    auto z = read_register("position");
    if (!z) return fail(z.error());
    last_position_ = *z;
    update_value("position_um", std::clamp(*z, min_um(), max_um()));
    return {};
  }

  Result<void> begin_move(double z_um) override { return command("target", z_um); }

  // (Without a stop coil, FocusDrive::halt moves to the measured position, which lags a moving drive
  // by a round trip: the drive then comes back a few um.)

  [[nodiscard]] double read_position() const override {
    auto z = read_register("position");
    if (!z) {
      logger()->warn("{}: {}", name(), z.error().message);
      return last_position_.load();
    }
    last_position_ = *z;
    return *z;
  }

 private:
  mutable std::atomic<double> last_position_{0.0};
};

// An xy stage on the controller: x_target / y_target (holding, with min and max: the travel),
// x_position / y_position (measured), status (busy bit), optional speed, stop and home coils.
class ModbusStage final : public ModbusMover<XyStage> {
 public:
  ModbusStage(std::string name, const Binding& b)
      : ModbusMover(b, 5000.0, 1e6, "Travel speed of each axis (controller register)", std::move(name), kBackend,
                    b.device->find("x_target")->min.value_or(-1e6), b.device->find("x_target")->max.value_or(1e6),
                    b.device->find("y_target")->min.value_or(-1e6), b.device->find("y_target")->max.value_or(1e6)) {}

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(open_link());
    auto x = read_register("x_position");
    if (!x) return fail(x.error());
    auto y = read_register("y_position");
    if (!y) return fail(y.error());
    last_x_ = *x;
    last_y_ = *y;
    update_value("x_um", std::clamp(*x, x_min_um(), x_max_um()));
    update_value("y_um", std::clamp(*y, y_min_um(), y_max_um()));
    return {};
  }

  Result<void> begin_move(double x_um, double y_um) override {
    LITHOSCAN_TRY(command("x_target", x_um));
    return command("y_target", y_um);
  }

  Result<void> begin_home() override {
    if (b_.device->find("home") != nullptr) return command("home", 1.0);
    return XyStage::begin_home();
  }

  [[nodiscard]] std::pair<double, double> read_position() const override {
    auto x = read_register("x_position");
    auto y = read_register("y_position");
    if (!x || !y) {
      logger()->warn("{}: {}", name(), (!x ? x.error() : y.error()).message);
      return {last_x_.load(), last_y_.load()};
    }
    last_x_ = *x;
    last_y_ = *y;
    return {*x, *y};
  }

 private:
  mutable std::atomic<double> last_x_{0.0}, last_y_{0.0};
};

Result<std::vector<Objective>> parse_objectives(const ConfigNode& node, std::vector<std::int64_t>& positions) {
  auto list = node.elements();
  if (!list) return fail(list.error());
  std::vector<Objective> out;
  for (std::size_t i = 0; i < list->size(); ++i) {
    const auto& e = (*list)[i];
    Objective o;
    std::int64_t position = static_cast<std::int64_t>(i);
    if (e.is_scalar()) {
      auto n = e.as<std::string>();
      if (!n) return fail(n.error());
      const auto& known = sp5_objectives();
      auto it = std::find_if(known.begin(), known.end(), [&](const Objective& k) { return k.name == *n; });
      if (it == known.end()) return fail(e.error(Errc::invalid_argument, fmt::format("unknown objective '{}' (give its numbers)", *n)));
      o = *it;
    } else {
      LITHOSCAN_TRY(e.check_keys({"name", "magnification", "numerical_aperture", "field_number_mm", "immersion", "refractive_index",
                                  "working_distance_mm", "position"}));
      auto n = e.get<std::string>("name");
      if (!n) return fail(n.error());
      o.name = *n;
      struct Key {
        const char* key;
        double* target;
      } keys[] = {{"magnification", &o.magnification},         {"numerical_aperture", &o.numerical_aperture},
                  {"field_number_mm", &o.field_number_mm},     {"refractive_index", &o.refractive_index},
                  {"working_distance_mm", &o.working_distance_mm}};
      for (const auto& k : keys) {
        auto v = e.get_or<double>(k.key, *k.target);
        if (!v) return fail(v.error());
        *k.target = *v;
      }
      auto im = e.get_or<std::string>("immersion", o.immersion);
      if (!im) return fail(im.error());
      o.immersion = *im;
      auto pos = e.get_or<std::int64_t>("position", position);
      if (!pos) return fail(pos.error());
      position = *pos;
    }
    out.push_back(o);
    positions.push_back(position);
  }
  if (out.empty()) return fail(node.error(Errc::invalid_argument, "lists no objective"));
  return out;
}

class ModbusTurret final : public ObjectiveTurret {
 public:
  ModbusTurret(std::string name, Binding b, std::vector<Objective> objectives, std::vector<std::int64_t> positions)
      : ObjectiveTurret(std::move(name), kBackend, std::move(objectives)), b_(std::move(b)), poller_(b_),
        positions_(std::move(positions)) {}

  [[nodiscard]] bool busy() const override {
    auto b = poll_busy();
    return !b || *b;
  }
  [[nodiscard]] Result<bool> poll_busy() const override { return poller_.poll(0.0); }
  [[nodiscard]] std::vector<DeviceCounter> counters() const override {
    auto out = ObjectiveTurret::counters();
    add_link_counters(out, *b_.link);
    return out;
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(b_.link->connect());
    return ObjectiveTurret::on_initialize();
  }

  Result<void> select_objective(const Objective& o) override {
    std::int64_t position = 0;
    for (std::size_t i = 0; i < objectives().size(); ++i) {
      if (objectives()[i].name == o.name) position = positions_[i];
    }
    poller_.command_sent();
    LITHOSCAN_TRY(b_.link->write_value(*b_.device->find("position"), static_cast<double>(position), b_.map->word_order));
    return wait_until_ready(fmt::format("select objective {}", o.name));
  }

 private:
  Binding b_;
  StatusPoller poller_;
  std::vector<std::int64_t> positions_;
};

class ModbusLaser final : public LaserSource {
 public:
  ModbusLaser(std::string name, Binding b, std::vector<LaserLine> lines, std::vector<std::int64_t> positions)
      : LaserSource(std::move(name), kBackend, std::move(lines)), b_(std::move(b)), poller_(b_), positions_(std::move(positions)) {}

  [[nodiscard]] std::vector<DeviceCounter> counters() const override {
    auto out = LaserSource::counters();
    add_link_counters(out, *b_.link);
    return out;
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(b_.link->connect());
    LITHOSCAN_TRY(apply("wavelength_nm", value("wavelength_nm")));
    LITHOSCAN_TRY(apply("power_pct", value("power_pct")));
    return apply("enabled", value("enabled"));
  }

  Result<void> on_set(const PropertySpec& spec, const PropertyValue& v) override { return apply(spec.name, v); }

 private:
  Result<void> apply(std::string_view property, const PropertyValue& v) {
    const auto order = b_.map->word_order;
    if (property == "wavelength_nm") {
      std::int64_t position = 0;
      for (std::size_t i = 0; i < lines().size(); ++i) {
        if (lines()[i].wavelength_nm == as_integer(v)) position = positions_[i];
      }
      LITHOSCAN_TRY(b_.link->write_value(*b_.device->find("line"), static_cast<double>(position), order));
    } else if (property == "power_pct") {
      LITHOSCAN_TRY(b_.link->write_value(*b_.device->find("power"), as_real(v), order));
    } else if (property == "enabled") {
      LITHOSCAN_TRY(b_.link->write_value(*b_.device->find("shutter"), as_bool(v) ? 1.0 : 0.0, order));
    } else {
      return {};
    }
    return poller_.check_error();
  }

  Binding b_;
  StatusPoller poller_;
  std::vector<std::int64_t> positions_;
};

// Every register of a generic device is a property (read-only unless writable).
class ModbusGeneric final : public Device {
 public:
  ModbusGeneric(std::string name, Binding b, std::set<std::string> configured)
      : Device(std::move(name), Role::auxiliary, kBackend), b_(std::move(b)), configured_(std::move(configured)) {
    for (const auto& [key, r] : b_.device->registers) {
      PropertySpec s;
      const std::string description = r.description.empty() ? r.where() : fmt::format("{} ({})", r.description, r.where());
      if (r.is_boolean()) {
        s = bool_property(key, false, description);
      } else if (r.scale == 1.0 && r.offset == 0.0 && r.type != ValueType::f32) {
        s = integer_property(key, r.unit, static_cast<std::int64_t>(std::max(0.0, r.min.value_or(0.0))), r.min, r.max, description);
      } else {
        s = real_property(key, r.unit, std::max(0.0, r.min.value_or(0.0)), r.min, r.max, description);
      }
      s.read_only = !r.writable;
      add_property(std::move(s));
    }
  }

  [[nodiscard]] std::vector<DeviceCounter> counters() const override {
    auto out = Device::counters();
    add_link_counters(out, *b_.link);
    return out;
  }

 protected:
  Result<void> on_initialize() override {
    LITHOSCAN_TRY(b_.link->connect());
    for (const auto& [key, r] : b_.device->registers) {
      if (r.writable && configured_.contains(key)) {
        LITHOSCAN_TRY(b_.link->write_value(r, as_real_value(value(key)), b_.map->word_order));
      } else {
        auto v = b_.link->read_value(r, b_.map->word_order);
        if (!v) return fail(v.error());
        update_value(key, typed(key, *v));
      }
    }
    return {};
  }

  Result<void> on_set(const PropertySpec& spec, const PropertyValue& v) override {
    const auto* r = b_.device->find(spec.name);
    if (r == nullptr) return {};
    return b_.link->write_value(*r, as_real_value(v), b_.map->word_order);
  }

  PropertyValue on_get(const PropertySpec& spec, const PropertyValue& stored) const override {
    const auto* r = b_.device->find(spec.name);
    if (r == nullptr || !initialized()) return stored;
    auto v = b_.link->read_value(*r, b_.map->word_order);
    if (!v) {
      logger()->warn("{}: {}", name(), v.error().message);
      return stored;
    }
    return typed(spec.name, *v);
  }

 private:
  static double as_real_value(const PropertyValue& v) {
    if (std::holds_alternative<bool>(v)) return std::get<bool>(v) ? 1.0 : 0.0;
    return as_real(v);
  }

  PropertyValue typed(const std::string& key, double v) const {
    auto s = spec(key);
    if (!s) return v;
    if (s->type == PropertyType::boolean) return PropertyValue{v != 0.0};
    if (s->type == PropertyType::integer) return PropertyValue{static_cast<std::int64_t>(std::llround(v))};
    return PropertyValue{v};
  }

  Binding b_;
  std::set<std::string> configured_;
};

const std::vector<std::string>& device_keys() {
  static const std::vector<std::string> keys{"map", "description", "connection"};
  return keys;
}

Result<std::unique_ptr<Device>> make_focus(const DeviceConfig& config, BackendContext& ctx) {
  auto b = bind(config, ctx, "focus_drive");
  if (!b) return fail(b.error());
  const auto* target = b->device->find("target");
  if (!target->min || !target->max) {
    return fail(config.node.error(Errc::invalid_argument, fmt::format("the focus target register of {} needs min and max (the travel)",
                                                                      b->map->source)));
  }
  return std::unique_ptr<Device>(std::make_unique<ModbusFocus>(config.name, std::move(*b)));
}

Result<std::unique_ptr<Device>> make_stage(const DeviceConfig& config, BackendContext& ctx) {
  auto b = bind(config, ctx, "xy_stage");
  if (!b) return fail(b.error());
  for (const char* axis : {"x_target", "y_target"}) {
    const auto* target = b->device->find(axis);
    if (!target->min || !target->max) {
      return fail(config.node.error(Errc::invalid_argument, fmt::format("the {} register of {} needs min and max (the travel)", axis,
                                                                        b->map->source)));
    }
  }
  return std::unique_ptr<Device>(std::make_unique<ModbusStage>(config.name, std::move(*b)));
}

Result<std::unique_ptr<Device>> make_turret(const DeviceConfig& config, BackendContext& ctx) {
  auto b = bind(config, ctx, "objective_turret");
  if (!b) return fail(b.error());
  std::vector<std::int64_t> positions;
  auto objectives = parse_objectives(*b->device->node.child("objectives"), positions);
  if (!objectives) return fail(objectives.error());
  return std::unique_ptr<Device>(std::make_unique<ModbusTurret>(config.name, std::move(*b), std::move(*objectives), std::move(positions)));
}

Result<std::unique_ptr<Device>> make_laser(const DeviceConfig& config, BackendContext& ctx) {
  auto b = bind(config, ctx, "laser_source");
  if (!b) return fail(b.error());
  auto list = b->device->node.child("lines")->elements();
  if (!list) return fail(list.error());
  std::vector<LaserLine> lines;
  std::vector<std::int64_t> positions;
  for (std::size_t i = 0; i < list->size(); ++i) {
    const auto& e = (*list)[i];
    LITHOSCAN_TRY(e.check_keys({"wavelength_nm", "source", "position"}));
    auto nm = e.get<std::int64_t>("wavelength_nm");
    if (!nm) return fail(nm.error());
    auto source = e.get_or<std::string>("source", fmt::format("{} nm", *nm));
    if (!source) return fail(source.error());
    auto pos = e.get_or<std::int64_t>("position", static_cast<std::int64_t>(i));
    if (!pos) return fail(pos.error());
    lines.push_back({*nm, *source});
    positions.push_back(*pos);
  }
  if (lines.empty()) return fail(b->device->node.error(Errc::invalid_argument, "a laser_source lists no line"));
  return std::unique_ptr<Device>(std::make_unique<ModbusLaser>(config.name, std::move(*b), std::move(lines), std::move(positions)));
}

Result<std::unique_ptr<Device>> make_generic(const DeviceConfig& config, BackendContext& ctx) {
  auto b = bind(config, ctx, "generic");
  if (!b) return fail(b.error());
  std::set<std::string> configured;
  if (config.settings.defined()) {
    for (const auto& k : config.settings.keys()) configured.insert(k);
  }
  return std::unique_ptr<Device>(std::make_unique<ModbusGeneric>(config.name, std::move(*b), std::move(configured)));
}

}  // namespace

void register_modbus(Registry& registry) {
  registry.add({kBackend, Role::focus_drive, "Focus drive on a Modbus TCP/RTU controller (keys: map, description, connection)",
                device_keys()},
               make_focus);
  registry.add({kBackend, Role::objective_turret, "Objective turret on a Modbus controller (keys: map, description, connection)",
                device_keys()},
               make_turret);
  registry.add({kBackend, Role::laser_source,
                "Laser combiner on a Modbus controller: line, power, shutter (keys: map, description, connection)", device_keys()},
               make_laser);
  registry.add({kBackend, Role::xy_stage, "XY stage on a Modbus controller: x/y target and position (keys: map, description, connection)",
                device_keys()},
               make_stage);
  registry.add({kBackend, Role::auxiliary, "Any register-mapped Modbus device: every register is a property", device_keys()},
               make_generic);
}

}  // namespace lithoscan::backends
