// SPDX-License-Identifier: GPL-3.0-or-later
// A simulated Modbus controller: a real libmodbus server (TCP on 127.0.0.1, or RTU on a
// pseudo-terminal) serving the register map of a YAML device description (the file the driver reads),
// with device dynamics (a focus drive that travels at its speed and settles, a turret that rotates, a
// laser combiner that checks its line) and fault injection (no reply, exception codes, slow replies,
// garbage, a stuck busy bit, dropped connections). Used by the hil tests, the benchmarks, and by hand
// through lithoscan-modbus-sim.
//
// Threads: one server thread answers every client and steps the dynamics every millisecond; the
// public methods may be called from any thread.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/error.hpp"
#include "lithoscan/protocols/modbus/register_map.hpp"

namespace lithoscan::sim {

struct ModbusFaults {
  bool no_reply = false;                           // read every request, never answer
  std::optional<std::uint64_t> no_reply_after;     // answer this many requests, then no more
  int exception_code = 0;                          // answer matching requests with this exception (1-11)
  std::optional<std::uint16_t> exception_address;  // only requests that start at this address
  int delay_ms = 0;                                // wait before every answer
  bool stuck_busy = false;                         // busy bits stay set once a move starts
  bool garbage = false;                            // answer with bytes that are no valid reply
  std::optional<std::uint64_t> after_requests;     // the faults above but no_reply_after start after this many requests
};

// Reads a `faults:` map (keys as the fields above); unknown keys are errors.
Result<ModbusFaults> parse_faults(const ConfigNode& node);

struct ControllerOptions {
  std::string transport = "tcp";   // tcp | rtu
  std::string bind = "127.0.0.1";  // tcp
  int port = 0;                    // tcp: 0 = an ephemeral port
  int unit_id = 1;
  double time_scale = 1.0;         // 1 = the description's timing, 0 = moves complete at once
};

class ModbusControllerSim {
 public:
  static Result<std::unique_ptr<ModbusControllerSim>> start(drivers::modbus::RegisterMap map, ControllerOptions options);
  ~ModbusControllerSim();
  ModbusControllerSim(const ModbusControllerSim&) = delete;
  ModbusControllerSim& operator=(const ModbusControllerSim&) = delete;

  [[nodiscard]] int port() const noexcept;             // tcp
  [[nodiscard]] std::string serial_path() const;       // rtu: the pseudo-terminal the client opens
  [[nodiscard]] std::string endpoint() const;          // "127.0.0.1:40123" or the serial path

  void set_faults(const ModbusFaults& faults);
  [[nodiscard]] ModbusFaults faults() const;
  // Closes every client connection now (the listener stays): a cable pulled and plugged back.
  void drop_connections();

  [[nodiscard]] std::uint64_t requests() const noexcept;  // requests received, answered or not
  // Engineering value of a register of a described device (what the driver wrote, what it reads).
  [[nodiscard]] Result<double> value(std::string_view device, std::string_view reg) const;
  // Sets a register as the device would (an error code, a measured value).
  Result<void> set_value(std::string_view device, std::string_view reg, double v);

  // Stops the server (the device vanishes): connections close, new ones are refused.
  void stop();

 private:
  struct Impl;
  explicit ModbusControllerSim(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace lithoscan::sim
