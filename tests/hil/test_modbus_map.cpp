// SPDX-License-Identifier: GPL-3.0-or-later
// Modbus device descriptions: parsing, checks with file/line errors, and the register encodings
// (checked against values worked out by hand from the Modbus convention: big-endian words, high word
// first unless word_order: little).
#include <gtest/gtest.h>

#include "lithoscan/protocols/modbus/register_map.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::drivers::modbus;

namespace {

Result<RegisterMap> parse(const std::string& text) {
  auto root = parse_config(text, "map.yaml");
  if (!root) return fail(root.error());
  return parse_register_map(*root);
}

RegisterSpec reg(ValueType type, double scale = 1.0, double offset = 0.0) {
  RegisterSpec r;
  r.name = "x";
  r.type = type;
  r.scale = scale;
  r.offset = offset;
  return r;
}

}  // namespace

TEST(ModbusMap, TheExampleControllerDescriptionParses) {
  auto map = load_register_map(test::source_dir() / "config/modbus/example-controller.yaml");
  ASSERT_TRUE(map) << map.error().describe();
  EXPECT_EQ(map->devices.size(), 4u);
  const auto* focus = map->find("focus");
  ASSERT_NE(focus, nullptr);
  EXPECT_EQ(focus->kind, "focus_drive");
  const auto* target = focus->find("target");
  EXPECT_EQ(target->table, Table::holding);
  EXPECT_EQ(target->type, ValueType::s32);
  EXPECT_DOUBLE_EQ(*target->max, 800.0);
  EXPECT_EQ(focus->find("error")->code_text(3), "code 3: motor stalled");
  EXPECT_EQ(focus->find("error")->code_text(9), "code 9");
  EXPECT_EQ(map->extent(Table::holding), 31u);
  EXPECT_TRUE(map->find("laser")->find("shutter")->is_boolean());
}

TEST(ModbusMap, ThirtyTwoBitValuesFollowTheWordOrder) {
  const auto r = reg(ValueType::s32, 0.01);
  auto big = encode(r, -1.0, WordOrder::big);  // raw -100 = 0xFFFFFF9C
  ASSERT_TRUE(big);
  EXPECT_EQ(*big, (std::vector<std::uint16_t>{0xFFFF, 0xFF9C}));
  auto little = encode(r, 655.36, WordOrder::little);  // raw 65536 = 0x00010000
  ASSERT_TRUE(little);
  EXPECT_EQ(*little, (std::vector<std::uint16_t>{0x0000, 0x0001}));
  std::vector<std::uint16_t> words{0xFFFF, 0xFF9C};
  EXPECT_DOUBLE_EQ(*decode(r, words, WordOrder::big), -1.0);
  auto f = reg(ValueType::f32);
  auto one = encode(f, 1.5, WordOrder::big);  // IEEE 754: 0x3FC00000
  EXPECT_EQ(*one, (std::vector<std::uint16_t>{0x3FC0, 0x0000}));
  EXPECT_DOUBLE_EQ(*decode(f, *one, WordOrder::big), 1.5);
}

TEST(ModbusMap, ScaleOffsetAndSignedSixteenBitRoundTrip) {
  const auto r = reg(ValueType::s16, 0.1, -20.0);
  auto raw = encode(r, 21.5, WordOrder::big);  // (21.5 + 20) / 0.1 = 415
  ASSERT_TRUE(raw);
  EXPECT_EQ((*raw)[0], 415);
  auto negative = encode(r, -25.0, WordOrder::big);  // -50 as two's complement
  EXPECT_EQ((*negative)[0], static_cast<std::uint16_t>(-50));
  EXPECT_DOUBLE_EQ(*decode(r, *negative, WordOrder::big), -25.0);
}

TEST(ModbusMap, ValuesOutsideTheLimitsOrTheRawTypeAreRefusedNamingTheRegister) {
  auto r = reg(ValueType::u16, 0.1);
  r.unit = "%";
  r.min = 0;
  r.max = 100;
  auto high = encode(r, 120.0, WordOrder::big);
  ASSERT_FALSE(high);
  EXPECT_NE(high.error().message.find("120 % is out of range (0 to 100 %)"), std::string::npos) << high.error().message;
  auto wide = encode(reg(ValueType::u16), 70000.0, WordOrder::big);
  ASSERT_FALSE(wide);
  EXPECT_NE(wide.error().message.find("which a u16 cannot hold"), std::string::npos) << wide.error().message;
}

TEST(ModbusMap, ABitOfARegisterDecodesFromThatBitOnly) {
  auto r = reg(ValueType::boolean);
  r.table = Table::input;
  r.bit = 3;
  std::vector<std::uint16_t> set{0b1000}, clear{0b0111};
  EXPECT_DOUBLE_EQ(*decode(r, set, WordOrder::big), 1.0);
  EXPECT_DOUBLE_EQ(*decode(r, clear, WordOrder::big), 0.0);
}

TEST(ModbusMap, MistakesInADescriptionNameTheLineAndTheProblem) {
  const std::string head = "format: lithoscan-modbus-device\ndevices:\n  focus:\n    kind: focus_drive\n    registers:\n";
  struct Case {
    std::string registers;
    std::string words;
  } cases[] = {
      {"      target: {table: holding, address: 0, type: s32, min: 0, max: 10}\n      position: {table: input, address: 0}\n",
       "needs a register 'status'"},
      {"      target: {table: input, address: 0, min: 0, max: 10}\n      position: {table: input, address: 1}\n"
       "      status: {table: input, address: 2}\n",
       "must be writable"},
      {"      target: {table: holding, address: 0, type: s32}\n      position: {table: holding, address: 1}\n"
       "      status: {table: input, address: 2}\n",
       "holding register 1 is already used by focus.target"},
      {"      target: {table: holdin, address: 0}\n", "map.yaml:6: devices.focus.registers.target.table: unknown table 'holdin'"},
      {"      target: {table: holding, address: 0, typ: s32}\n", "map.yaml:6: devices.focus.registers.target.typ: unknown key"},
      {"      aim: {table: holding, address: 0}\n", "a focus_drive has no register 'aim'"},
  };
  for (const auto& c : cases) {
    auto map = parse(head + c.registers);
    ASSERT_FALSE(map) << c.registers;
    EXPECT_NE(map.error().message.find(c.words), std::string::npos) << map.error().message;
  }
  // Bits of one status register may share it.
  auto ok = parse(head +
                  "      target: {table: holding, address: 0, type: s32}\n      position: {table: input, address: 0, type: s32}\n"
                  "      status: {table: input, address: 2}\n");
  EXPECT_TRUE(ok) << ok.error().describe();
}
