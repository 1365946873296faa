// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/protocols/modbus/register_map.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <set>

#include <fmt/format.h>

namespace lithoscan::drivers::modbus {
namespace {

struct KindRules {
  std::string_view kind;
  std::vector<std::string_view> required;  // registers that must exist
  std::vector<std::string_view> writable;  // of those, the ones that must be writable
  std::vector<std::string_view> optional;  // known optional registers (others are an error)
};

const std::vector<KindRules>& kind_rules() {
  static const std::vector<KindRules> rules{
      {"focus_drive", {"target", "position", "status"}, {"target"}, {"speed", "error", "stop"}},
      {"objective_turret", {"position"}, {"position"}, {"status", "error"}},
      {"laser_source", {"line", "power", "shutter"}, {"line", "power", "shutter"}, {"status", "error"}},
      {"xy_stage", {"x_target", "y_target", "x_position", "y_position", "status"}, {"x_target", "y_target"},
       {"speed", "error", "stop", "home"}},
      {"generic", {}, {}, {}},
  };
  return rules;
}

Result<Table> parse_table(const ConfigNode& node) {
  auto t = node.as<std::string>();
  if (!t) return fail(t.error());
  if (*t == "coil") return Table::coil;
  if (*t == "discrete") return Table::discrete;
  if (*t == "input") return Table::input;
  if (*t == "holding") return Table::holding;
  return fail(node.error(Errc::parse_error, fmt::format("unknown table '{}' (allowed: coil, discrete, input, holding)", *t)));
}

Result<ValueType> parse_type(const ConfigNode& node) {
  auto t = node.as<std::string>();
  if (!t) return fail(t.error());
  static const std::pair<std::string_view, ValueType> types[] = {{"u16", ValueType::u16}, {"s16", ValueType::s16},
                                                                 {"u32", ValueType::u32}, {"s32", ValueType::s32},
                                                                 {"f32", ValueType::f32}, {"bool", ValueType::boolean}};
  for (const auto& [name, type] : types) {
    if (*t == name) return type;
  }
  return fail(node.error(Errc::parse_error, fmt::format("unknown type '{}' (allowed: u16, s16, u32, s32, f32, bool)", *t)));
}

Result<RegisterSpec> parse_register(const std::string& name, const ConfigNode& node) {
  LITHOSCAN_TRY(node.check_keys({"table", "address", "type", "bit", "scale", "offset", "unit", "min", "max", "access",
                                 "description", "codes"}));
  RegisterSpec r;
  r.name = name;
  auto table = node.child("table");
  if (!table) return fail(table.error());
  auto t = parse_table(*table);
  if (!t) return fail(t.error());
  r.table = *t;
  auto address = node.get<std::int64_t>("address");
  if (!address) return fail(address.error());
  if (*address < 0 || *address > 65535) return fail(node.child("address")->error(Errc::parse_error, "must be 0 to 65535"));
  r.address = static_cast<std::uint16_t>(*address);
  r.type = r.is_bit_table() ? ValueType::boolean : ValueType::u16;
  if (auto type = node.optional_child("type")) {
    auto v = parse_type(*type);
    if (!v) return fail(v.error());
    r.type = *v;
  }
  if (r.is_bit_table() && r.type != ValueType::boolean) {
    return fail(node.error(Errc::parse_error, fmt::format("{}s hold one bit: the type must be bool", table_name(r.table))));
  }
  if (auto bit = node.optional_child("bit")) {
    auto b = bit->as<int>();
    if (!b) return fail(b.error());
    if (*b < 0 || *b > 15 || r.is_bit_table()) return fail(bit->error(Errc::parse_error, "a bit (0 to 15) of an input or holding register"));
    r.bit = *b;
    r.type = ValueType::boolean;
  } else if (r.type == ValueType::boolean && !r.is_bit_table()) {
    return fail(node.error(Errc::parse_error, "a bool in an input or holding register needs `bit`"));
  }
  auto scale = node.get_or<double>("scale", 1.0);
  if (!scale) return fail(scale.error());
  if (*scale == 0.0) return fail(node.child("scale")->error(Errc::parse_error, "must not be 0"));
  r.scale = *scale;
  auto offset = node.get_or<double>("offset", 0.0);
  if (!offset) return fail(offset.error());
  r.offset = *offset;
  auto unit = node.get_or<std::string>("unit", "");
  if (!unit) return fail(unit.error());
  r.unit = *unit;
  for (const char* limit : {"min", "max"}) {
    if (auto c = node.optional_child(limit)) {
      auto v = c->as<double>();
      if (!v) return fail(v.error());
      (std::string_view(limit) == "min" ? r.min : r.max) = *v;
    }
  }
  if (r.min && r.max && *r.min > *r.max) return fail(node.error(Errc::parse_error, "min is above max"));
  r.writable = r.table == Table::holding || r.table == Table::coil;
  if (auto access = node.optional_child("access")) {
    auto a = access->as<std::string>();
    if (!a) return fail(a.error());
    if (*a == "r") {
      r.writable = false;
    } else if (*a != "rw") {
      return fail(access->error(Errc::parse_error, "allowed: r, rw"));
    } else if (!r.writable) {
      return fail(access->error(Errc::parse_error, fmt::format("{}s are read-only", table_name(r.table))));
    }
  }
  auto description = node.get_or<std::string>("description", "");
  if (!description) return fail(description.error());
  r.description = *description;
  if (auto codes = node.optional_child("codes")) {
    for (const auto& key : codes->keys()) {
      auto text = codes->get<std::string>(key);
      if (!text) return fail(text.error());
      try {
        r.codes[std::stoll(key)] = *text;
      } catch (const std::exception&) {
        return fail(codes->error(Errc::parse_error, fmt::format("code '{}' is not a whole number", key)));
      }
    }
  }
  return r;
}

std::int64_t raw_min(ValueType t) {
  switch (t) {
    case ValueType::s16: return std::numeric_limits<std::int16_t>::min();
    case ValueType::s32: return std::numeric_limits<std::int32_t>::min();
    default: return 0;
  }
}

std::int64_t raw_max(ValueType t) {
  switch (t) {
    case ValueType::u16: return 65535;
    case ValueType::s16: return std::numeric_limits<std::int16_t>::max();
    case ValueType::u32: return std::numeric_limits<std::uint32_t>::max();
    case ValueType::s32: return std::numeric_limits<std::int32_t>::max();
    default: return 1;
  }
}

std::string format_value(double v) { return fmt::format("{:g}", v); }

}  // namespace

std::string_view table_name(Table t) noexcept {
  switch (t) {
    case Table::coil: return "coil";
    case Table::discrete: return "discrete input";
    case Table::input: return "input register";
    case Table::holding: return "holding register";
  }
  return "?";
}

std::string_view value_type_name(ValueType t) noexcept {
  switch (t) {
    case ValueType::u16: return "u16";
    case ValueType::s16: return "s16";
    case ValueType::u32: return "u32";
    case ValueType::s32: return "s32";
    case ValueType::f32: return "f32";
    case ValueType::boolean: return "bool";
  }
  return "?";
}

std::uint16_t RegisterSpec::width() const noexcept {
  return (type == ValueType::u32 || type == ValueType::s32 || type == ValueType::f32) ? 2 : 1;
}

std::string RegisterSpec::where() const {
  if (bit) return fmt::format("bit {} of {} {} ({})", *bit, table_name(table), address, name);
  return fmt::format("{} {} ({})", table_name(table), address, name);
}

std::string RegisterSpec::code_text(std::int64_t code) const {
  auto it = codes.find(code);
  if (it == codes.end()) return fmt::format("code {}", code);
  return fmt::format("code {}: {}", code, it->second);
}

const RegisterSpec* MappedDevice::find(std::string_view n) const {
  auto it = registers.find(std::string(n));
  return it == registers.end() ? nullptr : &it->second;
}

const MappedDevice* RegisterMap::find(std::string_view key) const {
  for (const auto& d : devices) {
    if (d.key == key) return &d;
  }
  return nullptr;
}

std::uint32_t RegisterMap::extent(Table table) const {
  std::uint32_t top = 0;
  for (const auto& d : devices) {
    for (const auto& [n, r] : d.registers) {
      if (r.table == table) top = std::max<std::uint32_t>(top, std::uint32_t{r.address} + r.width());
    }
  }
  return top;
}

Result<RegisterMap> parse_register_map(const ConfigNode& root) {
  LITHOSCAN_TRY(root.check_keys({"format", "name", "description", "word_order", "devices"}));
  RegisterMap map;
  map.source = root.source();
  auto format = root.get<std::string>("format");
  if (!format) return fail(format.error());
  if (*format != "lithoscan-modbus-device") {
    return fail(root.child("format")->error(Errc::parse_error, "expected 'lithoscan-modbus-device'"));
  }
  auto name = root.get_or<std::string>("name", "Modbus controller");
  if (!name) return fail(name.error());
  map.name = *name;
  auto order = root.get_or<std::string>("word_order", "big");
  if (!order) return fail(order.error());
  if (*order == "little") {
    map.word_order = WordOrder::little;
  } else if (*order != "big") {
    return fail(root.child("word_order")->error(Errc::parse_error, "allowed: big, little"));
  }
  auto devices = root.child("devices");
  if (!devices) return fail(devices.error());
  if (!devices->is_map() || devices->size() == 0) return fail(devices->error(Errc::parse_error, "expected a map of devices"));

  // (table, address) -> its users (name, bit), for overlap checks.
  std::map<std::pair<Table, std::uint32_t>, std::vector<std::pair<std::string, std::optional<int>>>> used;
  for (const auto& key : devices->keys()) {
    auto node = devices->child(key);
    if (!node) return fail(node.error());  // a key that is not a plain name (a list or a map as key)
    LITHOSCAN_TRY(node->check_keys({"kind", "description", "busy_bit", "registers", "objectives", "lines", "simulation"}));
    MappedDevice d;
    d.key = key;
    d.node = *node;
    auto kind = node->get<std::string>("kind");
    if (!kind) return fail(kind.error());
    const KindRules* rules = nullptr;
    for (const auto& r : kind_rules()) {
      if (r.kind == *kind) rules = &r;
    }
    if (rules == nullptr) {
      return fail(node->child("kind")->error(
          Errc::parse_error, fmt::format("unknown kind '{}' (allowed: focus_drive, objective_turret, laser_source, xy_stage, generic)", *kind)));
    }
    d.kind = *kind;
    auto busy = node->get_or<int>("busy_bit", 0);
    if (!busy) return fail(busy.error());
    if (*busy < 0 || *busy > 15) return fail(node->child("busy_bit")->error(Errc::parse_error, "must be 0 to 15"));
    d.busy_bit = *busy;
    auto regs = node->child("registers");
    if (!regs) return fail(regs.error());
    if (!regs->is_map() || regs->size() == 0) return fail(regs->error(Errc::parse_error, "expected a map of registers"));
    for (const auto& rname : regs->keys()) {
      auto rnode = regs->child(rname);
      if (!rnode) return fail(rnode.error());
      auto r = parse_register(rname, *rnode);
      if (!r) return fail(r.error());
      if (d.kind != "generic") {
        const bool known = std::find(rules->required.begin(), rules->required.end(), rname) != rules->required.end() ||
                           std::find(rules->optional.begin(), rules->optional.end(), rname) != rules->optional.end();
        if (!known) {
          std::string names;
          for (auto n : rules->required) names += (names.empty() ? "" : ", ") + std::string(n);
          for (auto n : rules->optional) names += (names.empty() ? "" : ", ") + std::string(n);
          return fail(rnode->error(Errc::parse_error, fmt::format("a {} has no register '{}' (registers: {})", d.kind, rname, names)));
        }
      }
      // Bits of one register may share it; anything else may not.
      for (std::uint32_t a = r->address; a < std::uint32_t{r->address} + r->width(); ++a) {
        auto& owners = used[std::make_pair(r->table, a)];
        for (const auto& [owner, bit] : owners) {
          if (!r->bit || !bit || *bit == *r->bit) {
            return fail(rnode->error(Errc::parse_error, fmt::format("{} {} is already used by {}", table_name(r->table), a, owner)));
          }
        }
        owners.emplace_back(fmt::format("{}.{}", key, rname), r->bit);
      }
      d.registers[rname] = std::move(*r);
    }
    for (auto need : rules->required) {
      const auto* r = d.find(need);
      if (r == nullptr) return fail(regs->error(Errc::parse_error, fmt::format("a {} needs a register '{}'", d.kind, need)));
    }
    for (auto need : rules->writable) {
      if (!d.find(need)->writable) {
        return fail(regs->error(Errc::parse_error, fmt::format("register '{}' of a {} must be writable", need, d.kind)));
      }
    }
    if (d.kind == "objective_turret" && !node->has("objectives")) {
      return fail(node->error(Errc::parse_error, "an objective_turret needs `objectives`"));
    }
    if (d.kind == "laser_source" && !node->has("lines")) return fail(node->error(Errc::parse_error, "a laser_source needs `lines`"));
    map.devices.push_back(std::move(d));
  }
  return map;
}

Result<RegisterMap> load_register_map(const std::filesystem::path& file) {
  auto root = load_config_file(file);
  if (!root) return fail(root.error());
  return parse_register_map(*root);
}

Result<std::vector<std::uint16_t>> encode(const RegisterSpec& spec, double value, WordOrder order) {
  if (!std::isfinite(value)) return fail(Errc::invalid_argument, "{}: {} is not a finite number", spec.where(), value);
  if ((spec.min && value < *spec.min - 1e-9) || (spec.max && value > *spec.max + 1e-9)) {
    return fail(Errc::invalid_argument, "{}: {}{} is out of range ({} to {}{})", spec.where(), format_value(value),
                spec.unit.empty() ? "" : " " + spec.unit, spec.min ? format_value(*spec.min) : "-inf",
                spec.max ? format_value(*spec.max) : "inf", spec.unit.empty() ? "" : " " + spec.unit);
  }
  if (spec.is_boolean()) return std::vector<std::uint16_t>{static_cast<std::uint16_t>(value != 0.0 ? 1 : 0)};
  const double raw_value = (value - spec.offset) / spec.scale;
  if (spec.type == ValueType::f32) {
    const auto bits = std::bit_cast<std::uint32_t>(static_cast<float>(raw_value));
    const auto hi = static_cast<std::uint16_t>(bits >> 16), lo = static_cast<std::uint16_t>(bits & 0xFFFF);
    return order == WordOrder::big ? std::vector<std::uint16_t>{hi, lo} : std::vector<std::uint16_t>{lo, hi};
  }
  const double rounded = std::round(raw_value);
  if (rounded < static_cast<double>(raw_min(spec.type)) || rounded > static_cast<double>(raw_max(spec.type))) {
    return fail(Errc::invalid_argument, "{}: {} needs raw value {} which a {} cannot hold", spec.where(), format_value(value),
                format_value(rounded), value_type_name(spec.type));
  }
  const auto raw = static_cast<std::int64_t>(rounded);
  if (spec.width() == 1) return std::vector<std::uint16_t>{static_cast<std::uint16_t>(raw & 0xFFFF)};
  const auto u = static_cast<std::uint32_t>(raw & 0xFFFFFFFF);
  const auto hi = static_cast<std::uint16_t>(u >> 16), lo = static_cast<std::uint16_t>(u & 0xFFFF);
  return order == WordOrder::big ? std::vector<std::uint16_t>{hi, lo} : std::vector<std::uint16_t>{lo, hi};
}

Result<double> decode(const RegisterSpec& spec, std::span<const std::uint16_t> raw, WordOrder order) {
  if (raw.size() < spec.width()) return fail(Errc::internal, "{}: {} registers given, {} needed", spec.where(), raw.size(), spec.width());
  if (spec.is_boolean()) {
    if (spec.bit) return static_cast<double>((raw[0] >> *spec.bit) & 1u);
    return raw[0] != 0 ? 1.0 : 0.0;
  }
  double v = 0.0;
  if (spec.width() == 1) {
    v = spec.type == ValueType::s16 ? static_cast<double>(static_cast<std::int16_t>(raw[0])) : static_cast<double>(raw[0]);
  } else {
    const std::uint32_t hi = order == WordOrder::big ? raw[0] : raw[1];
    const std::uint32_t lo = order == WordOrder::big ? raw[1] : raw[0];
    const std::uint32_t u = (hi << 16) | lo;
    if (spec.type == ValueType::f32) {
      v = static_cast<double>(std::bit_cast<float>(u));
    } else if (spec.type == ValueType::s32) {
      v = static_cast<double>(static_cast<std::int32_t>(u));
    } else {
      v = static_cast<double>(u);
    }
  }
  return v * spec.scale + spec.offset;
}

}  // namespace lithoscan::drivers::modbus
