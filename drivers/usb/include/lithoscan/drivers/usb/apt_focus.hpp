// SPDX-License-Identifier: GPL-3.0-or-later
// The "apt" back end: a focus drive on a Thorlabs single-channel DC servo controller (KDC101, TDC001
// with a Z8 actuator) speaking the APT protocol (apt_protocol.hpp) over the FTDI bulk interface
// (libusb) or over a serial port. Encoder counts convert to micrometres with counts_per_um; velocity
// and acceleration to APT units with the controller's scaling factors (defaults: KDC101 with a Z8
// actuator, from the protocol document's table of scaling factors: 34,554.96 counts/mm, velocity
// 772,981.3692 per mm/s, acceleration 263.8443 per mm/s^2).
//
// A move: MOT_MOVE_ABSOLUTE, then the drive is busy until the controller's status bits show no motion
// and MOT_MOVE_COMPLETED has arrived, plus settle_ms. A reply that does not come within reply_timeout_ms
// is asked for again (retries); bytes that are no APT message are skipped and reported when no valid
// reply follows; a controller error (HW_RICHRESPONSE), a position error or a limit switch fails the
// move with its meaning. Threads: as every Device; requests on the line are serialised.
#pragma once

#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "lithoscan/drivers/usb/transport.hpp"
#include "lithoscan/hal/registry.hpp"
#include "lithoscan/hal/roles.hpp"
#include "lithoscan/protocols/apt/apt_protocol.hpp"

namespace lithoscan::drivers::apt {

struct AptOptions {
  std::string transport = "serial";    // serial | usb
  std::string port;                    // serial: /dev/ttyUSB0
  int baud = 115200;
  UsbSelector usb;                     // usb: vendor, product, serial
  double counts_per_um = 34.55496;     // encoder counts per micrometre
  double velocity_per_um_s = 772.9813692;   // APT velocity units per um/s
  double accel_per_um_s2 = 0.2638443072;    // APT acceleration units per um/s^2
  double acceleration_um_s2 = 1500.0;
  double min_um = 0.0, max_um = 25000.0;    // travel (Z825B: 25 mm)
  bool home_on_init = false;
  std::chrono::milliseconds reply_timeout{300};
  int retries = 2;
};

struct AptCounters {
  std::uint64_t requests = 0, retries = 0, timeouts = 0, garbage_bytes = 0, controller_errors = 0, reconnects = 0;
};

class AptFocus final : public hal::FocusDrive {
 public:
  AptFocus(std::string name, AptOptions options);
  ~AptFocus() override;

  [[nodiscard]] bool busy() const override;
  [[nodiscard]] Result<bool> poll_busy() const override;
  [[nodiscard]] std::vector<hal::DeviceCounter> counters() const override;
  [[nodiscard]] AptCounters apt_counters() const;
  // Homes the stage (MOT_MOVE_HOME) and waits for MOT_MOVE_HOMED.
  Result<void> home();

 protected:
  Result<void> on_initialize() override;
  Result<void> on_shutdown() override;
  Result<void> on_set(const hal::PropertySpec& spec, const hal::PropertyValue& value) override;
  Result<void> begin_move(double z_um) override;
  [[nodiscard]] double read_position() const override;

 private:
  Result<void> open_locked() const;
  Result<void> send_locked(const Message& m, Deadline deadline) const;
  // Sends `m` and waits for a message `reply` (retrying); other messages are handled on the way.
  Result<Message> request_locked(const Message& m, std::uint16_t reply, std::string_view what) const;
  // Reads what arrived until `deadline` or until a `wanted` message; handles the others.
  Result<std::optional<Message>> pump_locked(std::optional<std::uint16_t> wanted, Deadline deadline) const;
  void handle_locked(const Message& m) const;
  Result<void> set_velocity_locked(double speed_um_s) const;

  const AptOptions options_;
  mutable std::mutex mutex_;  // the line: transport, reader, state below
  mutable std::unique_ptr<ByteTransport> transport_;
  mutable MessageReader reader_;
  mutable AptCounters counters_;
  mutable std::optional<Error> controller_error_;
  mutable bool moving_ = false, completed_ = false, homed_ = false, settling_ = false;
  mutable std::chrono::steady_clock::time_point settled_at_{}, last_ack_{};
  mutable std::atomic<double> last_position_{0.0};
};

}  // namespace lithoscan::drivers::apt

namespace lithoscan::backends {
// Registers backend "apt" (role focus_drive).
void register_apt(hal::Registry& registry);
}  // namespace lithoscan::backends
