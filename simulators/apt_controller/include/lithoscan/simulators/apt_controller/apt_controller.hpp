// SPDX-License-Identifier: GPL-3.0-or-later
// A simulated Thorlabs APT DC servo controller (a KDC101 with a Z8 actuator) on a pseudo-terminal: the
// apt focus drive opens serial_path() like any serial port and talks APT to it through the kernel's
// tty layer (real serial I/O). It answers the messages of apt_protocol.hpp, moves the stage at the
// velocity it was given and reports MOVE_COMPLETED on arrival; faults: no reply, garbage instead of
// replies, a stall (position error bit, no completion), a limit switch (the move stops half way with the
// limit bit and MOVE_STOPPED), an error reply (HW_RICHRESPONSE) to moves, and vanishing (the
// pseudo-terminal closes); `model` makes it another device (a KPZ101 piezo unit: the wrong device). Threads: one controller thread; public methods any thread.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>

#include "lithoscan/core/error.hpp"

namespace lithoscan::sim {

struct AptFaults {
  bool no_reply = false;      // read everything, answer nothing
  bool garbage = false;       // answer every request with bytes that are no APT message
  bool stall = false;         // the next move stops half way with the position error bit
  bool reject_moves = false;  // answer moves with HW_RICHRESPONSE code 42 "move out of range"
  bool limit_switch = false;  // the next move runs into the limit switch half way: stops there with the limit bit, MOVE_STOPPED
};

struct AptControllerOptions {
  double counts_per_um = 34.55496;
  double velocity_per_um_s = 772.9813692;
  double time_scale = 1.0;              // 0: moves complete at once
  std::uint32_t serial_number = 27000001;
  std::int32_t start_counts = 0;
  std::string model = "KDC101";         // HW_GET_INFO model ("KPZ101": a piezo controller, the wrong device for a stage)
};

class AptControllerSim {
 public:
  static Result<std::unique_ptr<AptControllerSim>> start(AptControllerOptions options = {});
  ~AptControllerSim();
  AptControllerSim(const AptControllerSim&) = delete;
  AptControllerSim& operator=(const AptControllerSim&) = delete;

  [[nodiscard]] std::string serial_path() const;
  void set_faults(const AptFaults& faults);
  [[nodiscard]] std::int32_t position_counts() const;
  [[nodiscard]] std::uint64_t messages_received() const;
  // The maximum velocity of the last MOT_SET_VELPARAMS, 0 before one. That message has no reply, so the
  // host's write returns before this controller has read it: a test waits up to `wait` for it to arrive.
  [[nodiscard]] std::int32_t last_max_velocity(std::chrono::milliseconds wait = std::chrono::milliseconds(0)) const;
  // Closes the pseudo-terminal: the controller is unplugged.
  void vanish();

 private:
  struct Impl;
  explicit AptControllerSim(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace lithoscan::sim
