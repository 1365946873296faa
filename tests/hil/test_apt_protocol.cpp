// SPDX-License-Identifier: GPL-3.0-or-later
// APT framing checked byte by byte against the layout of the Thorlabs protocol document (6-byte
// header, little endian, dest | 0x80 for long messages) and the FTDI bulk-IN status bytes.
#include <gtest/gtest.h>

#include "lithoscan/protocols/apt/apt_protocol.hpp"

using namespace lithoscan;
using namespace lithoscan::drivers::apt;

TEST(AptProtocol, AMoveAbsoluteIsALongMessageWithChannelAndCounts) {
  const auto bytes = encode(move_absolute(2048));
  const std::vector<std::uint8_t> expected{0x53, 0x04, 0x06, 0x00, 0xD0, 0x01, 0x01, 0x00, 0x00, 0x08, 0x00, 0x00};
  EXPECT_EQ(bytes, expected);
  const auto negative = encode(move_absolute(-1));
  EXPECT_EQ(negative[8], 0xFF);
  EXPECT_EQ(negative[11], 0xFF);
}

TEST(AptProtocol, AHomeRequestIsAShortMessageWithTheChannelInParam1) {
  const std::vector<std::uint8_t> expected{0x43, 0x04, 0x01, 0x00, 0x50, 0x01};
  EXPECT_EQ(encode(short_message(mot_move_home, kChannel)), expected);
}

TEST(AptProtocol, TheReaderReassemblesSplitMessagesAndSkipsGarbage) {
  StatusUpdate s;
  s.channel = 1;
  s.position = -123456;
  s.bits = status::moving_forward | status::enabled;
  auto bytes = encode(long_message(mot_get_dc_status_update, status_data(s), kHost, kController));
  std::vector<std::uint8_t> stream{0x00, 0x99, 0x13};  // noise first
  stream.insert(stream.end(), bytes.begin(), bytes.end());
  MessageReader reader;
  reader.feed(std::span<const std::uint8_t>(stream.data(), 10));
  EXPECT_FALSE(reader.next()) << "the message is not complete yet";
  reader.feed(std::span<const std::uint8_t>(stream.data() + 10, stream.size() - 10));
  auto m = reader.next();
  ASSERT_TRUE(m);
  EXPECT_EQ(m->id, mot_get_dc_status_update);
  EXPECT_EQ(reader.skipped(), 3u);
  auto parsed = parse_status(*m);
  ASSERT_TRUE(parsed);
  EXPECT_EQ(parsed->position, -123456);
  EXPECT_EQ(parsed->bits, s.bits);
  EXPECT_FALSE(reader.next());
}

TEST(AptProtocol, ALongMessageOfTheWrongLengthIsNotTakenForOne) {
  auto bytes = encode(long_message(mot_get_pos_counter, {1, 0, 1, 2, 3, 4, 5}, kHost, kController));  // 7 bytes, not 6
  MessageReader reader;
  reader.feed(bytes);
  EXPECT_FALSE(reader.next());
  EXPECT_GT(reader.skipped(), 0u);
}

TEST(AptProtocol, HardwareInfoRoundTripsThroughItsEightyFourBytes) {
  HardwareInfo h;
  h.serial = 27000001;
  h.model = "KDC101";
  h.type = 16;
  h.channels = 1;
  const auto d = hardware_info_data(h);
  ASSERT_EQ(d.size(), 84u);
  auto back = parse_hardware_info(long_message(hw_get_info, d, kHost, kController));
  ASSERT_TRUE(back);
  EXPECT_EQ(back->serial, 27000001u);
  EXPECT_EQ(back->model, "KDC101");
  EXPECT_EQ(back->firmware, "3.0.1");
  EXPECT_EQ(back->channels, 1);
}

TEST(AptProtocol, FtdiStatusBytesAreRemovedFromEveryPacket) {
  std::vector<std::uint8_t> transfer;
  for (int packet = 0; packet < 3; ++packet) {
    transfer.push_back(0x31);  // modem status
    transfer.push_back(0x60);  // line status
    const int data = packet < 2 ? 62 : 2;
    for (int i = 0; i < data; ++i) transfer.push_back(static_cast<std::uint8_t>(packet * 100 + i));
  }
  const auto data = strip_ftdi_status(transfer, 64);
  ASSERT_EQ(data.size(), 126u);
  EXPECT_EQ(data[0], 0);
  EXPECT_EQ(data[62], 100);
  EXPECT_EQ(data[125], 201);
  EXPECT_TRUE(strip_ftdi_status(std::vector<std::uint8_t>{0x31, 0x60}, 64).empty()) << "a status-only packet holds no data";
}

TEST(AptProtocol, ARichResponseSaysTheCodeTheTextAndTheMessage) {
  std::vector<std::uint8_t> d(68, 0);
  d[0] = 0x53;
  d[1] = 0x04;
  d[2] = 42;
  const std::string text = "Move out of range";
  std::copy(text.begin(), text.end(), d.begin() + 4);
  EXPECT_EQ(rich_response_text(long_message(hw_rich_response, d, kHost, kController)),
            "code 42: Move out of range (in reply to MGMSG_MOT_MOVE_ABSOLUTE (0x0453))");
}
