// SPDX-License-Identifier: GPL-3.0-or-later
// The register map of a Modbus controller, read from a YAML device description (docs/hardware.md,
// "Modbus device descriptions"). The driver (drivers/modbus) and the simulator
// (simulators/modbus_controller) read the same file, so they always agree on addresses and scaling.
// Pure data and conversions: no I/O, no libmodbus; any thread.
//
//   format: lithoscan-modbus-device
//   name: Example controller
//   word_order: big                  # 32-bit values: high word first (big) or low word first (little)
//   devices:
//     focus:
//       kind: focus_drive            # focus_drive | objective_turret | laser_source | xy_stage | generic
//       busy_bit: 0                  # bit of `status` that is 1 while moving
//       registers:
//         target:   {table: holding, address: 0, type: s32, scale: 0.01, unit: um, min: -100, max: 800}
//         position: {table: input, address: 0, type: s32, scale: 0.01, unit: um}
//         status:   {table: input, address: 2, type: u16}
//         error:    {table: input, address: 3, type: u16, codes: {1: lower limit switch}}
//
// Engineering value = raw x scale + offset; min/max are engineering limits (inclusive).
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan::drivers::modbus {

enum class Table : std::uint8_t { coil, discrete, input, holding };
enum class ValueType : std::uint8_t { u16, s16, u32, s32, f32, boolean };
enum class WordOrder : std::uint8_t { big, little };

std::string_view table_name(Table t) noexcept;          // "holding register", "coil", ...
std::string_view value_type_name(ValueType t) noexcept;  // "u16", ...

struct RegisterSpec {
  std::string name;                  // key in the description ("target")
  Table table = Table::holding;
  std::uint16_t address = 0;         // 0-based protocol address
  ValueType type = ValueType::u16;
  std::optional<int> bit;            // boolean packed in bit n of a 16-bit input/holding register
  double scale = 1.0;
  double offset = 0.0;
  std::string unit;
  std::optional<double> min, max;    // engineering limits
  bool writable = false;             // holding registers and coils, unless access: r
  std::string description;
  std::map<std::int64_t, std::string> codes;  // for error registers: code -> meaning

  // Registers (or bits) the value occupies: 2 for 32-bit types, else 1.
  [[nodiscard]] std::uint16_t width() const noexcept;
  [[nodiscard]] bool is_bit_table() const noexcept { return table == Table::coil || table == Table::discrete; }
  [[nodiscard]] bool is_boolean() const noexcept { return type == ValueType::boolean; }
  // "holding register 100 (target)"
  [[nodiscard]] std::string where() const;
  // The meaning of an error code, or "code N" when the description does not list it.
  [[nodiscard]] std::string code_text(std::int64_t code) const;
};

struct MappedDevice {
  std::string key;                                  // its name in the description ("focus")
  std::string kind;                                 // focus_drive, objective_turret, laser_source, xy_stage, generic
  std::map<std::string, RegisterSpec> registers;    // by name
  ConfigNode node;                                  // the whole entry (lists, busy_bit, simulation ...)
  int busy_bit = 0;

  [[nodiscard]] const RegisterSpec* find(std::string_view name) const;
};

struct RegisterMap {
  std::string name;
  std::string source;  // file it came from
  WordOrder word_order = WordOrder::big;
  std::vector<MappedDevice> devices;

  [[nodiscard]] const MappedDevice* find(std::string_view key) const;
  // Highest address + width per table (the size a server's mapping needs).
  [[nodiscard]] std::uint32_t extent(Table table) const;
};

// Parses and checks a description: tables, types, overlapping registers, the registers each kind
// needs. Errors name the file, line and key.
Result<RegisterMap> parse_register_map(const ConfigNode& root);
Result<RegisterMap> load_register_map(const std::filesystem::path& file);

// Engineering value -> raw registers (with range checks against the limits and the raw type).
Result<std::vector<std::uint16_t>> encode(const RegisterSpec& spec, double value, WordOrder order);
// Raw registers -> engineering value. `raw` must hold width() registers.
Result<double> decode(const RegisterSpec& spec, std::span<const std::uint16_t> raw, WordOrder order);

}  // namespace lithoscan::drivers::modbus
