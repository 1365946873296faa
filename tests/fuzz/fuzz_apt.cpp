// SPDX-License-Identifier: GPL-3.0-or-later
// The APT codec (protocols/apt): a byte stream through the FTDI status stripping and the message
// reassembler, then every parser on every message it yields; a parsed message re-encodes to the same
// reassembled message.
#include "fuzz_support.hpp"
#include "lithoscan/protocols/apt/apt_protocol.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::drivers::apt;
  if (size < 1) return 0;
  // First byte: how the rest arrives (raw or as FTDI bulk packets of 2..65 bytes).
  const std::size_t packet = data[0] & 0x3f;
  std::vector<std::uint8_t> stream(data + 1, data + size);
  if (packet >= 2 && (data[0] & 0x40)) stream = strip_ftdi_status(stream, packet + 2);
  MessageReader reader;
  const std::size_t half = stream.size() / 2;
  reader.feed({stream.data(), half});
  for (int round = 0; round < 2; ++round) {
    while (auto m = reader.next()) {
      (void)message_name(m->id);
      (void)parse_status(*m);
      (void)parse_position(*m);
      (void)parse_hardware_info(*m);
      (void)rich_response_text(*m);
      MessageReader again;
      again.feed(encode(*m));
      auto back = again.next();
      if (!back || back->id != m->id || back->data != m->data || back->long_form != m->long_form) std::abort();
    }
    if (round == 0) reader.feed({stream.data() + half, stream.size() - half});
  }
  return 0;
}
