// SPDX-License-Identifier: GPL-3.0-or-later
// ModbusLink: one connection to a Modbus controller (TCP, or RTU on a serial line) through libmodbus,
// with a response timeout, retries and reconnection. Every request either returns within
// (retries + 1) x (timeout + reconnect) or fails with an error that names the operation, the register
// and the endpoint. Shared by the devices of one controller; thread-safe (requests are serialised).
//
// What is retried: no reply (timeout), a broken connection (reconnect first) and a garbled reply (CRC,
// wrong transaction, wrong unit); "server busy" exceptions after a short pause. Other Modbus exceptions
// (illegal address, illegal value, server failure) are the device's answer and fail at once.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/protocols/modbus/register_map.hpp"

typedef struct _modbus modbus_t;

namespace lithoscan::drivers::modbus {

struct LinkSettings {
  std::string transport = "tcp";     // tcp | rtu
  std::string host = "127.0.0.1";    // tcp
  int port = 502;                    // tcp
  std::string device;                // rtu: /dev/ttyUSB0
  int baud = 19200;                  // rtu
  char parity = 'E';                 // rtu: N, E, O
  int data_bits = 8;                 // rtu
  int stop_bits = 1;                 // rtu
  int unit_id = 1;                   // slave / unit identifier
  std::chrono::milliseconds timeout{200};  // per request
  int retries = 2;                   // extra attempts after the first
  std::chrono::milliseconds retry_pause{20};

  // "127.0.0.1:502 unit 1" or "/dev/ttyUSB0 19200 8E1 unit 1"
  [[nodiscard]] std::string endpoint() const;
  // The same physical connection (devices sharing it share one link).
  [[nodiscard]] std::string key() const;
};

struct LinkCounters {
  std::uint64_t requests = 0;      // requests that got a valid answer
  std::uint64_t retries = 0;       // extra attempts
  std::uint64_t timeouts = 0;      // attempts without a reply
  std::uint64_t garbled = 0;       // replies that failed validation
  std::uint64_t exceptions = 0;    // Modbus exception replies
  std::uint64_t reconnects = 0;    // connections re-established
  std::uint64_t failures = 0;      // requests that failed after every attempt
};

class ModbusLink {
 public:
  explicit ModbusLink(LinkSettings settings);
  ~ModbusLink();
  ModbusLink(const ModbusLink&) = delete;
  ModbusLink& operator=(const ModbusLink&) = delete;

  // Connects (idempotent). Requests connect on demand too.
  Result<void> connect();
  void close();

  // Registers of the input or holding table.
  Result<std::vector<std::uint16_t>> read_registers(Table table, std::uint16_t address, std::uint16_t count, std::string_view what);
  // Bits of the coil or discrete table.
  Result<std::vector<bool>> read_bits(Table table, std::uint16_t address, std::uint16_t count, std::string_view what);
  Result<void> write_registers(std::uint16_t address, std::span<const std::uint16_t> values, std::string_view what);
  Result<void> write_bit(std::uint16_t address, bool value, std::string_view what);

  // Typed access through a register description (engineering units; bits in registers are
  // read-modify-write).
  Result<double> read_value(const RegisterSpec& spec, WordOrder order);
  Result<void> write_value(const RegisterSpec& spec, double value, WordOrder order);

  [[nodiscard]] const LinkSettings& settings() const noexcept { return settings_; }
  [[nodiscard]] LinkCounters counters() const;

 private:
  template <class Fn>
  Result<void> transact(std::string_view what, Fn&& request);
  Result<void> connect_locked();
  void close_locked();

  const LinkSettings settings_;
  mutable std::mutex mutex_;
  modbus_t* ctx_ = nullptr;
  bool connected_ = false;
  LinkCounters counters_;
};

}  // namespace lithoscan::drivers::modbus
