// SPDX-License-Identifier: GPL-3.0-or-later
// The simulated controller: a libmodbus server loop (select over the listener and every client, 1 ms
// ticks for the dynamics) over a modbus_mapping_t laid out by the register map.
#include "lithoscan/simulators/modbus_controller/controller.hpp"

#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <mutex>
#include <set>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <modbus.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::sim {

using namespace lithoscan::drivers::modbus;
using Clock = std::chrono::steady_clock;

namespace {

auto logger() { return log::get("sim.modbus"); }

struct DeviceState {
  const MappedDevice* device = nullptr;
  // focus
  double speed_um_s = 1000.0;
  double settle_ms = 2.0;
  double position = 0.0;
  double target = 0.0;
  bool moving = false;
  bool settling = false;
  Clock::time_point settle_until{};
  // xy stage: two axes moving together at speed_um_s each
  double axis_position[2] = {0.0, 0.0};
  double axis_target[2] = {0.0, 0.0};
  bool homing = false;
  // turret
  double move_ms = 300.0;
  Clock::time_point done_at{};
  std::set<std::int64_t> valid_positions;
  // every kind
  Clock::time_point last_step = Clock::now();
};

RegisterSpec unlimited(RegisterSpec s) {
  s.min.reset();
  s.max.reset();
  return s;
}

}  // namespace

Result<ModbusFaults> parse_faults(const ConfigNode& node) {
  ModbusFaults f;
  if (!node.defined()) return f;
  LITHOSCAN_TRY(node.check_keys({"no_reply", "no_reply_after", "exception_code", "exception_address", "delay_ms", "stuck_busy", "garbage", "after_requests"}));
  auto b = [&](const char* key, bool& target) -> Result<void> {
    auto v = node.get_or<bool>(key, target);
    if (!v) return fail(v.error());
    target = *v;
    return {};
  };
  LITHOSCAN_TRY(b("no_reply", f.no_reply));
  LITHOSCAN_TRY(b("stuck_busy", f.stuck_busy));
  LITHOSCAN_TRY(b("garbage", f.garbage));
  if (auto c = node.optional_child("no_reply_after")) {
    auto v = c->as<std::int64_t>();
    if (!v) return fail(v.error());
    f.no_reply_after = static_cast<std::uint64_t>(std::max<std::int64_t>(0, *v));
  }
  if (auto c = node.optional_child("after_requests")) {
    auto v = c->as<std::int64_t>();
    if (!v) return fail(v.error());
    f.after_requests = static_cast<std::uint64_t>(std::max<std::int64_t>(0, *v));
  }
  auto code = node.get_or<int>("exception_code", 0);
  if (!code) return fail(code.error());
  if (*code < 0 || *code > 11) return fail(node.child("exception_code")->error(Errc::invalid_argument, "must be 1 to 11 (0 = none)"));
  f.exception_code = *code;
  if (auto c = node.optional_child("exception_address")) {
    auto v = c->as<int>();
    if (!v) return fail(v.error());
    f.exception_address = static_cast<std::uint16_t>(*v);
  }
  auto delay = node.get_or<int>("delay_ms", 0);
  if (!delay) return fail(delay.error());
  f.delay_ms = std::max(0, *delay);
  return f;
}

struct ModbusControllerSim::Impl {
  RegisterMap map;
  ControllerOptions options;
  modbus_t* ctx = nullptr;
  modbus_mapping_t* mapping = nullptr;
  int listen_fd = -1;
  int pty_master = -1;
  int pty_slave = -1;  // held open so the master never sees a hang-up between clients
  std::string pty_path;
  int port = 0;
  int wake[2] = {-1, -1};
  std::vector<int> clients;
  std::vector<DeviceState> states;
  mutable std::mutex mutex;  // mapping, states, faults, clients
  ModbusFaults faults;
  std::atomic<std::uint64_t> requests{0};
  // The faults (but no_reply_after) apply once more than after_requests requests came (mutex held).
  bool faults_armed() const { return !faults.after_requests || requests.load() > *faults.after_requests; }
  std::atomic<bool> running{false};
  std::atomic<bool> drop{false};
  std::thread thread;

  ~Impl() {
    shutdown();
    if (mapping) modbus_mapping_free(mapping);
    if (ctx) modbus_free(ctx);
  }

  void shutdown() {
    if (running.exchange(false)) {
      const char c = 'x';
      [[maybe_unused]] auto w = ::write(wake[1], &c, 1);
      if (thread.joinable()) thread.join();
    }
    std::lock_guard lock(mutex);
    for (int fd : clients) ::close(fd);
    clients.clear();
    if (listen_fd >= 0) ::close(listen_fd);
    listen_fd = -1;
    if (pty_master >= 0) ::close(pty_master);
    if (pty_slave >= 0) ::close(pty_slave);
    pty_master = pty_slave = -1;
    for (int& w : wake) {
      if (w >= 0) ::close(w);
      w = -1;
    }
  }

  std::uint16_t* table(Table t) {
    switch (t) {
      case Table::input: return mapping->tab_input_registers;
      case Table::holding: return mapping->tab_registers;
      default: return nullptr;
    }
  }

  double get(const RegisterSpec& r) {
    if (r.table == Table::coil) return mapping->tab_bits[r.address] ? 1.0 : 0.0;
    if (r.table == Table::discrete) return mapping->tab_input_bits[r.address] ? 1.0 : 0.0;
    auto v = decode(r, std::span<const std::uint16_t>(table(r.table) + r.address, r.width()), map.word_order);
    return v ? *v : 0.0;
  }

  void put(const RegisterSpec& r, double v) {
    if (r.table == Table::coil) {
      mapping->tab_bits[r.address] = v != 0.0 ? 1 : 0;
      return;
    }
    if (r.table == Table::discrete) {
      mapping->tab_input_bits[r.address] = v != 0.0 ? 1 : 0;
      return;
    }
    std::uint16_t* t = table(r.table);
    if (r.bit) {
      const auto mask = static_cast<std::uint16_t>(1u << *r.bit);
      t[r.address] = v != 0.0 ? static_cast<std::uint16_t>(t[r.address] | mask) : static_cast<std::uint16_t>(t[r.address] & ~mask);
      return;
    }
    auto raw = encode(unlimited(r), v, map.word_order);
    if (!raw) {
      logger()->warn("{}", raw.error().message);
      return;
    }
    std::copy(raw->begin(), raw->end(), t + r.address);
  }

  void set_busy(const DeviceState& s, bool busy) {
    const RegisterSpec* status = s.device->find("status");
    if (status == nullptr) return;
    std::uint16_t* t = table(status->table);
    if (t == nullptr) return;
    const auto mask = static_cast<std::uint16_t>(1u << s.device->busy_bit);
    t[status->address] = busy ? static_cast<std::uint16_t>(t[status->address] | mask) : static_cast<std::uint16_t>(t[status->address] & ~mask);
  }

  void set_error(const DeviceState& s, double code) {
    if (const RegisterSpec* e = s.device->find("error")) put(*e, code);
  }

  void init_states() {
    for (const auto& d : map.devices) {
      DeviceState s;
      s.device = &d;
      const ConfigNode sim = d.node.optional_child("simulation").value_or(ConfigNode{});
      s.speed_um_s = sim.get_or<double>("speed_um_s", 1000.0).value_or(1000.0);
      s.settle_ms = sim.get_or<double>("settle_ms", 2.0).value_or(2.0);
      s.move_ms = sim.get_or<double>("move_ms", 300.0).value_or(300.0);
      if (d.kind == "objective_turret" || d.kind == "laser_source") {
        const auto list = d.node.optional_child(d.kind == "objective_turret" ? "objectives" : "lines");
        if (list && list->is_sequence()) {
          for (std::size_t i = 0; i < list->size(); ++i) {
            const ConfigNode e = list->element(i);
            s.valid_positions.insert(e.is_map() ? e.get_or<std::int64_t>("position", static_cast<std::int64_t>(i)).value_or(0)
                                                : static_cast<std::int64_t>(i));
          }
        }
      }
      if (auto initial = sim.optional_child("initial")) {
        for (const auto& key : initial->keys()) {
          if (const RegisterSpec* r = d.find(key)) put(*r, initial->get<double>(key).value_or(0.0));
        }
      }
      if (d.kind == "focus_drive") {
        s.position = s.target = get(*d.find("position"));
        if (const RegisterSpec* speed = d.find("speed")) put(*speed, s.speed_um_s);
      }
      if (d.kind == "xy_stage") {
        s.axis_position[0] = s.axis_target[0] = get(*d.find("x_position"));
        s.axis_position[1] = s.axis_target[1] = get(*d.find("y_position"));
        if (const RegisterSpec* speed = d.find("speed")) put(*speed, s.speed_um_s);
      }
      states.push_back(s);
    }
  }

  // A write landed on [address, address + count) of `t`: start what the device does.
  void on_write(Table t, std::uint16_t address, std::uint16_t count) {
    auto touched = [&](const RegisterSpec* r) {
      return r != nullptr && r->table == t && r->address < address + count && address < r->address + r->width();
    };
    const auto now = Clock::now();
    for (auto& s : states) {
      const auto& d = *s.device;
      if (d.kind == "focus_drive" && touched(d.find("target"))) {
        const RegisterSpec& target = *d.find("target");
        const double z = get(target);
        if (target.min && z < *target.min) {
          set_error(s, 1);  // lower limit switch
        } else if (target.max && z > *target.max) {
          set_error(s, 2);  // upper limit switch
        } else {
          s.target = z;
          s.moving = true;
          s.settling = false;
          s.last_step = now;
          set_busy(s, true);
        }
      }
      if (d.kind == "focus_drive" && touched(d.find("speed"))) s.speed_um_s = std::max(1e-3, get(*d.find("speed")));
      if (d.kind == "focus_drive" && touched(d.find("stop")) && get(*d.find("stop")) != 0.0) {
        // Stop where the drive is now: the target becomes the position; the coil reads back 0.
        s.target = s.position;
        put(*d.find("target"), s.target);
        put(*d.find("stop"), 0.0);
        if (s.moving) {
          s.moving = false;
          s.settling = true;
          s.settle_until = now + std::chrono::microseconds(static_cast<std::int64_t>(s.settle_ms * 1000.0 * options.time_scale));
        }
      }
      if (d.kind == "xy_stage") {
        for (int a = 0; a < 2; ++a) {
          const RegisterSpec* target = d.find(a == 0 ? "x_target" : "y_target");
          if (!touched(target)) continue;
          const double v = get(*target);
          if ((target->min && v < *target->min) || (target->max && v > *target->max)) {
            set_error(s, 1);  // limit switch
            continue;
          }
          s.axis_target[a] = v;
          s.moving = true;
          s.settling = false;
          s.last_step = now;
          set_busy(s, true);
        }
        if (touched(d.find("speed"))) s.speed_um_s = std::max(1e-3, get(*d.find("speed")));
        if (touched(d.find("home")) && get(*d.find("home")) != 0.0) {
          // The reference run: both axes to 0, the coil reads 1 until it is done.
          s.axis_target[0] = s.axis_target[1] = 0.0;
          put(*d.find("x_target"), 0.0);
          put(*d.find("y_target"), 0.0);
          s.homing = s.moving = true;
          s.settling = false;
          s.last_step = now;
          set_error(s, 0);
          set_busy(s, true);
        }
        if (touched(d.find("stop")) && get(*d.find("stop")) != 0.0) {
          for (int a = 0; a < 2; ++a) s.axis_target[a] = s.axis_position[a];
          put(*d.find("x_target"), s.axis_target[0]);
          put(*d.find("y_target"), s.axis_target[1]);
          put(*d.find("stop"), 0.0);
          if (s.moving) {
            s.moving = false;
            s.settling = true;
            s.settle_until = now + std::chrono::microseconds(static_cast<std::int64_t>(s.settle_ms * 1000.0 * options.time_scale));
          }
        }
      }
      if (d.kind == "objective_turret" && touched(d.find("position"))) {
        const auto p = static_cast<std::int64_t>(std::llround(get(*d.find("position"))));
        if (!s.valid_positions.contains(p)) {
          set_error(s, 1);  // no such position
        } else {
          set_error(s, 0);
          s.done_at = now + std::chrono::microseconds(static_cast<std::int64_t>(s.move_ms * 1000.0 * options.time_scale));
          s.moving = true;
          set_busy(s, true);
        }
      }
      if (d.kind == "laser_source" && touched(d.find("line"))) {
        const auto p = static_cast<std::int64_t>(std::llround(get(*d.find("line"))));
        set_error(s, s.valid_positions.contains(p) ? 0 : 1);  // 1: no such line
      }
    }
  }

  void step() {
    const auto now = Clock::now();
    for (auto& s : states) {
      const auto& d = *s.device;
      if (d.kind == "focus_drive" && (s.moving || s.settling)) {
        if (s.moving) {
          const double dt = std::chrono::duration<double>(now - s.last_step).count();
          const double travel = options.time_scale <= 0.0 ? 1e300 : s.speed_um_s * dt / options.time_scale;
          const double left = s.target - s.position;
          if (std::fabs(left) <= travel) {
            s.position = s.target;
            s.moving = false;
            s.settling = true;
            s.settle_until = now + std::chrono::microseconds(static_cast<std::int64_t>(s.settle_ms * 1000.0 * options.time_scale));
          } else {
            s.position += std::copysign(travel, left);
          }
          put(*d.find("position"), s.position);
        }
        if (s.settling && now >= s.settle_until && !(faults.stuck_busy && faults_armed())) {
          s.settling = false;
          set_busy(s, false);
        }
      }
      if (d.kind == "xy_stage" && (s.moving || s.settling)) {
        if (s.moving) {
          const double dt = std::chrono::duration<double>(now - s.last_step).count();
          const double travel = options.time_scale <= 0.0 ? 1e300 : s.speed_um_s * dt / options.time_scale;
          bool arrived = true;
          for (int a = 0; a < 2; ++a) {
            const double left = s.axis_target[a] - s.axis_position[a];
            if (std::fabs(left) <= travel) {
              s.axis_position[a] = s.axis_target[a];
            } else {
              s.axis_position[a] += std::copysign(travel, left);
              arrived = false;
            }
          }
          put(*d.find("x_position"), s.axis_position[0]);
          put(*d.find("y_position"), s.axis_position[1]);
          if (arrived) {
            s.moving = false;
            s.settling = true;
            s.settle_until = now + std::chrono::microseconds(static_cast<std::int64_t>(s.settle_ms * 1000.0 * options.time_scale));
            if (s.homing) {
              s.homing = false;
              if (const RegisterSpec* home = d.find("home")) put(*home, 0.0);
            }
          }
        }
        if (s.settling && now >= s.settle_until && !(faults.stuck_busy && faults_armed())) {
          s.settling = false;
          set_busy(s, false);
        }
      }
      if (d.kind == "objective_turret" && s.moving && now >= s.done_at && !(faults.stuck_busy && faults_armed())) {
        s.moving = false;
        set_busy(s, false);
      }
      s.last_step = now;
    }
  }

  void answer(int fd, const std::uint8_t* query, int length) {
    const auto n = requests.fetch_add(1) + 1;
    ModbusFaults f;
    {
      std::lock_guard lock(mutex);
      f = faults;
    }
    if (f.after_requests && n <= *f.after_requests) {  // not armed yet: only no_reply_after counts
      const auto silent_after = f.no_reply_after;
      f = ModbusFaults{};
      f.no_reply_after = silent_after;
    }
    if (f.no_reply || (f.no_reply_after && n > *f.no_reply_after)) return;
    if (f.delay_ms > 0) std::this_thread::sleep_for(std::chrono::milliseconds(f.delay_ms));
    const int hl = modbus_get_header_length(ctx);
    const std::uint8_t function = query[hl];
    const auto address = static_cast<std::uint16_t>((query[hl + 1] << 8) | query[hl + 2]);
    if (f.garbage) {
      std::vector<std::uint8_t> junk(static_cast<std::size_t>(length) + 3);
      for (std::size_t i = 0; i < junk.size(); ++i) junk[i] = static_cast<std::uint8_t>(0xA5 ^ (i * 37) ^ n);
      if (options.transport == "tcp" && junk.size() >= 7) {
        std::memcpy(junk.data(), query, 2);  // a matching transaction id, then nonsense
        junk[4] = 0;
        junk[5] = 3;
      }
      [[maybe_unused]] auto w = ::write(fd, junk.data(), junk.size());
      return;
    }
    std::lock_guard lock(mutex);
    if (f.exception_code != 0 && (!f.exception_address || *f.exception_address == address)) {
      modbus_reply_exception(ctx, query, static_cast<unsigned>(f.exception_code));
      return;
    }
    step();
    modbus_reply(ctx, query, length, mapping);
    switch (function) {
      case 0x05: on_write(Table::coil, address, 1); break;
      case 0x06: on_write(Table::holding, address, 1); break;
      case 0x0F: on_write(Table::coil, address, static_cast<std::uint16_t>((query[hl + 3] << 8) | query[hl + 4])); break;
      case 0x10: on_write(Table::holding, address, static_cast<std::uint16_t>((query[hl + 3] << 8) | query[hl + 4])); break;
      case 0x16: on_write(Table::holding, address, 1); break;
      default: break;
    }
  }

  void serve() {
    std::vector<std::uint8_t> query(MODBUS_MAX_ADU_LENGTH);
    while (running.load()) {
      if (drop.exchange(false)) {
        std::lock_guard lock(mutex);
        for (int fd : clients) ::close(fd);
        clients.clear();
      }
      fd_set set;
      FD_ZERO(&set);
      int top = wake[0];
      FD_SET(wake[0], &set);
      std::vector<int> fds;
      {
        std::lock_guard lock(mutex);
        fds = clients;
      }
      if (listen_fd >= 0) fds.push_back(listen_fd);
      if (pty_master >= 0) fds.push_back(pty_master);
      for (int fd : fds) {
        FD_SET(fd, &set);
        top = std::max(top, fd);
      }
      timeval tv{0, 1000};
      const int ready = ::select(top + 1, &set, nullptr, nullptr, &tv);
      {
        std::lock_guard lock(mutex);
        step();
      }
      if (ready <= 0) continue;
      if (FD_ISSET(wake[0], &set)) break;
      if (listen_fd >= 0 && FD_ISSET(listen_fd, &set)) {
        const int fd = ::accept(listen_fd, nullptr, nullptr);
        if (fd >= 0) {
          const int one = 1;
          ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
          std::lock_guard lock(mutex);
          clients.push_back(fd);
        }
      }
      for (int fd : fds) {
        if (fd == listen_fd || !FD_ISSET(fd, &set)) continue;
        modbus_set_socket(ctx, fd);
        const int rc = modbus_receive(ctx, query.data());
        if (rc > 0) {
          answer(fd, query.data(), rc);
        } else if (rc < 0 && fd != pty_master) {
          std::lock_guard lock(mutex);
          ::close(fd);
          clients.erase(std::remove(clients.begin(), clients.end(), fd), clients.end());
        } else if (rc < 0) {
          modbus_flush(ctx);  // a garbled request on the serial line: drop it
        }
      }
    }
  }
};

ModbusControllerSim::ModbusControllerSim(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
ModbusControllerSim::~ModbusControllerSim() = default;

Result<std::unique_ptr<ModbusControllerSim>> ModbusControllerSim::start(RegisterMap map, ControllerOptions options) {
  auto impl = std::make_unique<Impl>();
  impl->map = std::move(map);
  impl->options = options;
  if (::pipe(impl->wake) != 0) return fail(Errc::io_error, "modbus simulator: pipe: {}", std::strerror(errno));
  if (options.transport == "rtu") {
    impl->pty_master = ::posix_openpt(O_RDWR | O_NOCTTY);
    if (impl->pty_master < 0 || ::grantpt(impl->pty_master) != 0 || ::unlockpt(impl->pty_master) != 0) {
      return fail(Errc::io_error, "modbus simulator: cannot create a pseudo-terminal: {}", std::strerror(errno));
    }
    impl->pty_path = ::ptsname(impl->pty_master);
    impl->pty_slave = ::open(impl->pty_path.c_str(), O_RDWR | O_NOCTTY);
    termios t{};
    if (impl->pty_slave < 0 || ::tcgetattr(impl->pty_slave, &t) != 0) {
      return fail(Errc::io_error, "modbus simulator: {}: {}", impl->pty_path, std::strerror(errno));
    }
    ::cfmakeraw(&t);
    ::tcsetattr(impl->pty_slave, TCSANOW, &t);
    impl->ctx = modbus_new_rtu(impl->pty_path.c_str(), 115200, 'N', 8, 1);
    if (impl->ctx == nullptr) return fail(Errc::io_error, "modbus simulator: {}", modbus_strerror(errno));
    modbus_set_socket(impl->ctx, impl->pty_master);
  } else {
    impl->ctx = modbus_new_tcp(options.bind.c_str(), options.port);
    if (impl->ctx == nullptr) return fail(Errc::io_error, "modbus simulator: {}", modbus_strerror(errno));
    impl->listen_fd = modbus_tcp_listen(impl->ctx, 16);
    if (impl->listen_fd < 0) {
      return fail(Errc::io_error, "modbus simulator: cannot listen on {}:{}: {}", options.bind, options.port, modbus_strerror(errno));
    }
    sockaddr_in addr{};
    socklen_t len = sizeof addr;
    ::getsockname(impl->listen_fd, reinterpret_cast<sockaddr*>(&addr), &len);
    impl->port = ntohs(addr.sin_port);
  }
  modbus_set_slave(impl->ctx, options.unit_id);
  const auto& m = impl->map;
  impl->mapping = modbus_mapping_new(static_cast<int>(std::max(1u, m.extent(Table::coil))), static_cast<int>(std::max(1u, m.extent(Table::discrete))),
                                     static_cast<int>(std::max(1u, m.extent(Table::holding))),
                                     static_cast<int>(std::max(1u, m.extent(Table::input))));
  if (impl->mapping == nullptr) return fail(Errc::resource_exhausted, "modbus simulator: {}", modbus_strerror(errno));
  impl->init_states();
  impl->running = true;
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] { raw->serve(); });
  logger()->info("{} serving {} on {}", raw->map.name, raw->options.transport,
                 raw->options.transport == "rtu" ? raw->pty_path : fmt::format("{}:{}", raw->options.bind, raw->port));
  return std::unique_ptr<ModbusControllerSim>(new ModbusControllerSim(std::move(impl)));
}

int ModbusControllerSim::port() const noexcept { return impl_->port; }
std::string ModbusControllerSim::serial_path() const { return impl_->pty_path; }
std::string ModbusControllerSim::endpoint() const {
  return impl_->options.transport == "rtu" ? impl_->pty_path : fmt::format("{}:{}", impl_->options.bind, impl_->port);
}

void ModbusControllerSim::set_faults(const ModbusFaults& faults) {
  std::lock_guard lock(impl_->mutex);
  impl_->faults = faults;
}

ModbusFaults ModbusControllerSim::faults() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->faults;
}

void ModbusControllerSim::drop_connections() { impl_->drop = true; }

std::uint64_t ModbusControllerSim::requests() const noexcept { return impl_->requests.load(); }

Result<double> ModbusControllerSim::value(std::string_view device, std::string_view reg) const {
  std::lock_guard lock(impl_->mutex);
  const auto* d = impl_->map.find(device);
  const RegisterSpec* r = d ? d->find(reg) : nullptr;
  if (r == nullptr) return fail(Errc::not_found, "modbus simulator: no register {}.{}", device, reg);
  return impl_->get(*r);
}

Result<void> ModbusControllerSim::set_value(std::string_view device, std::string_view reg, double v) {
  std::lock_guard lock(impl_->mutex);
  const auto* d = impl_->map.find(device);
  const RegisterSpec* r = d ? d->find(reg) : nullptr;
  if (r == nullptr) return fail(Errc::not_found, "modbus simulator: no register {}.{}", device, reg);
  impl_->put(*r, v);
  return {};
}

void ModbusControllerSim::stop() { impl_->shutdown(); }

}  // namespace lithoscan::sim
