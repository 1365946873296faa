// SPDX-License-Identifier: GPL-3.0-or-later
// One axis of a Thorlabs APT stage: a single-channel motor controller (KDC101, TDC001, KBD101 ...) on
// its own serial port (the controller's FTDI chip: /dev/ttyUSBn, 115200 8N1, RTS/CTS; the transport of
// drivers/usb), spoken to in the APT protocol (protocols/apt, "Thorlabs Motion Controllers
// Host-Controller Communications Protocol"). The xy stage of drivers/apt drives two of them.
//
// connect() opens the line, sends HW_NO_FLASH_PROGRAMMING, identifies the controller (HW_REQ_INFO ->
// HW_GET_INFO) and refuses a wrong device (no motor controller, or not the serial number the profile
// expects), enables the channel and sets the velocity. A request whose reply does not come within
// reply_timeout is sent again (retries); every error names the axis and the port.
// Threads: every method locks the axis's line; one AptAxis per controller.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "lithoscan/core/error.hpp"
#include "lithoscan/drivers/usb/transport.hpp"
#include "lithoscan/protocols/apt/apt_protocol.hpp"

namespace lithoscan::drivers::apt {

struct AptAxisOptions {
  std::string axis = "x";             // for messages
  std::string port;                   // /dev/ttyUSB0 (or a pseudo-terminal)
  int baud = 115200;
  std::uint32_t serial = 0;           // the controller's serial number the profile expects (0: any)
  double counts_per_um = 34.55496;    // encoder counts per micrometre
  double velocity_per_um_s = 772.9813692;  // APT velocity units per um/s
  double accel_per_um_s2 = 0.2638443072;   // APT acceleration units per um/s^2
  std::chrono::milliseconds reply_timeout{300};
  int retries = 2;
};

// What a status request shows, and what arrived since the last one.
struct AptAxisStatus {
  double position_um = 0.0;
  std::uint32_t bits = 0;
  bool completed = false;  // MOVE_COMPLETED or MOVE_STOPPED arrived since the last move command
  bool homed_message = false;  // MOVE_HOMED arrived since the last home command
};

struct AptAxisCounters {
  std::uint64_t requests = 0, retries = 0, timeouts = 0, garbage_bytes = 0, controller_errors = 0;
};

class AptAxis {
 public:
  explicit AptAxis(AptAxisOptions options);
  ~AptAxis();
  AptAxis(const AptAxis&) = delete;
  AptAxis& operator=(const AptAxis&) = delete;

  // Opens and identifies the controller; returns its model and serial ("KDC101 serial 27000001").
  Result<HardwareInfo> connect();
  void disconnect();
  Result<void> set_velocity(double speed_um_s, double acceleration_um_s2);
  Result<void> move_absolute(double um);
  Result<void> home();
  Result<void> stop();
  // MOT_REQ_DCSTATUSUPDATE (and the "server alive" ACK at least once a second, as USB controllers
  // want). A controller error reported since the last call fails it.
  Result<AptAxisStatus> status();
  Result<double> position_um();
  [[nodiscard]] double last_position_um() const;
  [[nodiscard]] AptAxisCounters counters() const;
  [[nodiscard]] const AptAxisOptions& options() const noexcept { return options_; }
  [[nodiscard]] std::string where() const;  // "x axis (/dev/ttyUSB0)"

 private:
  Result<void> open_locked();
  Result<void> send_locked(const Message& m);
  Result<std::optional<Message>> pump_locked(std::optional<std::uint16_t> wanted, Deadline deadline);
  Result<Message> request_locked(const Message& m, std::uint16_t reply, std::string_view what);
  void handle_locked(const Message& m);

  const AptAxisOptions options_;
  mutable std::mutex mutex_;
  std::unique_ptr<ByteTransport> transport_;
  MessageReader reader_;
  AptAxisCounters counters_;
  std::optional<std::string> controller_error_;
  bool completed_ = false, homed_ = false;
  double last_position_um_ = 0.0;
  std::chrono::steady_clock::time_point last_ack_{};
};

// Published encoder and unit scaling of common stages on the KDC101/TDC001 (APT protocol document,
// "conversion between position, velocity and acceleration in real units and APT units": velocity =
// counts/mm x T x 65536, acceleration = counts/mm x T^2 x 65536 with T = 2048 / 6e6 s):
//   z825b, z812b, z806 (Z8 actuators):   34,554.96 counts per mm; travel 25, 12, 6 mm
//   mts25-z8, mts50-z8 (MTS stages):     34,304 counts per mm; travel 25, 50 mm
struct AptStagePreset {
  const char* name;
  double counts_per_mm;
  double travel_mm;
};
const AptStagePreset* find_apt_stage_preset(std::string_view name);
std::string apt_stage_preset_names();
// The KDC101/TDC001 velocity and acceleration scaling for a given count density.
double apt_velocity_per_um_s(double counts_per_um);
double apt_accel_per_um_s2(double counts_per_um);

}  // namespace lithoscan::drivers::apt
