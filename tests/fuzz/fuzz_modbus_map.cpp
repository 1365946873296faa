// SPDX-License-Identifier: GPL-3.0-or-later
// The Modbus register-map description (YAML, protocols/modbus): parse and check, then encode and decode
// a few values on every register it accepted.
#include <array>

#include "fuzz_support.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/protocols/modbus/register_map.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::drivers::modbus;
  auto doc = lithoscan::parse_config(lithoscan::fuzz::as_text(data, size), "fuzz.yaml");
  if (!doc) return 0;
  auto map = parse_register_map(*doc);
  if (!map) return 0;
  for (auto t : {Table::holding, Table::input, Table::coil, Table::discrete}) (void)map->extent(t);
  for (const auto& dev : map->devices) {
    for (const auto& [name, spec] : dev.registers) {
      (void)spec.where();
      (void)spec.code_text(3);
      for (double v : {0.0, 1.0, -1.5, 1e9}) {
        auto raw = encode(spec, v, map->word_order);
        if (raw) (void)decode(spec, *raw, map->word_order);
      }
      const std::array<std::uint16_t, 4> raw{0xffff, 0x8000, 0x0001, 0x7fff};
      if (spec.width() <= raw.size()) (void)decode(spec, {raw.data(), spec.width()}, map->word_order);
    }
  }
  return 0;
}
