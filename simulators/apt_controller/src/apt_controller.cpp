// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/simulators/apt_controller/apt_controller.hpp"

#include <fcntl.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <mutex>
#include <thread>

#include "lithoscan/protocols/apt/apt_protocol.hpp"

namespace lithoscan::sim {

using namespace lithoscan::drivers::apt;
using Clock = std::chrono::steady_clock;

struct AptControllerSim::Impl {
  AptControllerOptions options;
  int master = -1, slave = -1;
  std::string path;
  std::thread thread;
  std::atomic<bool> running{true};
  mutable std::mutex mutex;
  AptFaults faults;
  double position = 0.0;  // counts
  double target = 0.0;
  double velocity_counts_s = 1000.0 * 34.55496;
  std::int32_t max_velocity = 0;
  bool moving = false, homing = false, stalled = false, at_limit = false;
  Clock::time_point last_step = Clock::now();
  std::atomic<std::uint64_t> received{0};
  MessageReader reader;

  ~Impl() { shutdown(); }

  void shutdown() {
    if (running.exchange(false) && thread.joinable()) thread.join();
    if (master >= 0) ::close(master);
    if (slave >= 0) ::close(slave);
    master = slave = -1;
  }

  void reply(const Message& m) {
    const auto bytes = encode(m);
    [[maybe_unused]] auto n = ::write(master, bytes.data(), bytes.size());
  }

  std::uint32_t bits() const {
    std::uint32_t b = status::enabled | status::homed;
    if (moving) b |= target >= position ? status::moving_forward : status::moving_reverse;
    if (homing) b |= status::homing;
    if (stalled) b |= status::position_error;
    if (at_limit) b |= target >= position ? status::forward_limit : status::reverse_limit;
    return b;
  }

  Message status_message(std::uint16_t id) const {
    StatusUpdate s;
    s.channel = kChannel;
    s.position = static_cast<std::int32_t>(std::llround(position));
    s.bits = bits();
    return long_message(id, status_data(s), kHost, kController);
  }

  void handle(const Message& m, const AptFaults& f) {
    switch (m.id) {
      case hw_req_info: {
        HardwareInfo info;
        info.serial = options.serial_number;
        info.model = options.model;
        info.type = 16;
        info.channels = 1;
        reply(long_message(hw_get_info, hardware_info_data(info), kHost, kController));
        break;
      }
      case mot_set_vel_params:
        if (m.data.size() == 14) {
          max_velocity = static_cast<std::int32_t>(m.data[10] | (m.data[11] << 8) | (m.data[12] << 16) | (m.data[13] << 24));
          velocity_counts_s = std::max(1.0, max_velocity / options.velocity_per_um_s * options.counts_per_um);
        }
        break;
      case mot_move_absolute: {
        if (f.reject_moves) {
          std::vector<std::uint8_t> d(68, 0);
          d[0] = static_cast<std::uint8_t>(mot_move_absolute & 0xFF);
          d[1] = static_cast<std::uint8_t>(mot_move_absolute >> 8);
          d[2] = 42;
          const char* text = "Move out of range";
          std::memcpy(d.data() + 4, text, std::strlen(text));
          reply(long_message(hw_rich_response, d, kHost, kController));
          break;
        }
        target = static_cast<double>(static_cast<std::int32_t>(m.data[2] | (m.data[3] << 8) | (m.data[4] << 16) | (m.data[5] << 24)));
        moving = true;
        stalled = at_limit = false;
        last_step = Clock::now();
        break;
      }
      case mot_move_home:
        target = 0.0;
        moving = homing = true;
        last_step = Clock::now();
        break;
      case mot_move_stop:
        moving = homing = false;
        reply(status_message(mot_move_stopped));
        break;
      case mot_req_pos_counter: {
        std::vector<std::uint8_t> d(6, 0);
        d[0] = kChannel;
        const auto p = static_cast<std::uint32_t>(static_cast<std::int32_t>(std::llround(position)));
        for (int i = 0; i < 4; ++i) d[2 + i] = static_cast<std::uint8_t>((p >> (8 * i)) & 0xFF);
        reply(long_message(mot_get_pos_counter, d, kHost, kController));
        break;
      }
      case mot_req_dc_status_update: reply(status_message(mot_get_dc_status_update)); break;
      default: break;  // HW_NO_FLASH_PROGRAMMING, enable state, ACK: no answer
    }
  }

  void step(const AptFaults& f) {
    const auto now = Clock::now();
    const double dt = std::chrono::duration<double>(now - last_step).count();
    last_step = now;
    if (!moving) return;
    const double travel = options.time_scale <= 0 ? 1e300 : velocity_counts_s * dt / options.time_scale;
    const double left = target - position;
    if (f.limit_switch && std::fabs(left) > 1.0) {
      position += std::copysign(std::fabs(left) / 2.0, left);
      moving = false;
      at_limit = true;  // the switch stops the motor: the limit bit stays set, MOVE_STOPPED
      reply(status_message(mot_move_stopped));
      return;
    }
    if (f.stall && std::fabs(left) > 1.0) {
      position += std::copysign(std::min(travel, std::fabs(left) / 2.0), left);
      moving = false;
      stalled = true;  // stops short, never completes
      return;
    }
    if (std::fabs(left) <= travel) {
      position = target;
      moving = false;
      if (homing) {
        homing = false;
        reply(short_message(mot_move_homed, kChannel, 0, kHost, kController));
      } else {
        reply(status_message(mot_move_completed));
      }
    } else {
      position += std::copysign(travel, left);
    }
  }

  void run() {
    std::uint8_t buffer[512];
    while (running.load()) {
      pollfd p{master, POLLIN, 0};
      const int r = ::poll(&p, 1, 1);
      AptFaults f;
      {
        std::lock_guard lock(mutex);
        f = faults;
      }
      std::lock_guard lock(mutex);
      if (r > 0 && (p.revents & POLLIN)) {
        const auto n = ::read(master, buffer, sizeof buffer);
        if (n > 0) reader.feed(std::span<const std::uint8_t>(buffer, static_cast<std::size_t>(n)));
      }
      while (auto m = reader.next()) {
        received.fetch_add(1);
        if (f.no_reply) continue;
        if (f.garbage) {
          const std::uint8_t junk[] = {0x13, 0x37, 0xC0, 0xFF, 0xEE, 0x00, 0x42, 0x99, 0x01, 0x02, 0x7F, 0x80};
          [[maybe_unused]] auto w = ::write(master, junk, sizeof junk);
          continue;
        }
        handle(*m, f);
      }
      step(f);
    }
  }
};

Result<std::unique_ptr<AptControllerSim>> AptControllerSim::start(AptControllerOptions options) {
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->position = impl->target = options.start_counts;
  impl->velocity_counts_s = 1000.0 * options.counts_per_um;
  impl->master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (impl->master < 0 || ::grantpt(impl->master) != 0 || ::unlockpt(impl->master) != 0) {
    return fail(Errc::io_error, "APT simulator: cannot create a pseudo-terminal: {}", std::strerror(errno));
  }
  impl->path = ::ptsname(impl->master);
  impl->slave = ::open(impl->path.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);  // keeps the line up between clients
  termios t{};
  if (impl->slave < 0 || ::tcgetattr(impl->slave, &t) != 0) {
    return fail(Errc::io_error, "APT simulator: {}: {}", impl->path, std::strerror(errno));
  }
  ::cfmakeraw(&t);
  ::tcsetattr(impl->slave, TCSANOW, &t);
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] { raw->run(); });
  return std::unique_ptr<AptControllerSim>(new AptControllerSim(std::move(impl)));
}

AptControllerSim::AptControllerSim(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
AptControllerSim::~AptControllerSim() = default;

std::string AptControllerSim::serial_path() const { return impl_->path; }

void AptControllerSim::set_faults(const AptFaults& faults) {
  std::lock_guard lock(impl_->mutex);
  impl_->faults = faults;
}

std::int32_t AptControllerSim::position_counts() const {
  std::lock_guard lock(impl_->mutex);
  return static_cast<std::int32_t>(std::llround(impl_->position));
}

std::uint64_t AptControllerSim::messages_received() const { return impl_->received.load(); }

std::int32_t AptControllerSim::last_max_velocity(std::chrono::milliseconds wait) const {
  const auto deadline = std::chrono::steady_clock::now() + wait;
  for (;;) {
    {
      std::lock_guard lock(impl_->mutex);
      if (impl_->max_velocity != 0 || std::chrono::steady_clock::now() >= deadline) return impl_->max_velocity;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
}

void AptControllerSim::vanish() { impl_->shutdown(); }

}  // namespace lithoscan::sim
