// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/protocols/apt/apt_protocol.hpp"

#include <algorithm>
#include <array>

#include <fmt/format.h>

namespace lithoscan::drivers::apt {
namespace {

struct Known {
  std::uint16_t id;
  const char* name;
  int length;  // -1: short message; else the data length of the long form
};

constexpr std::array<Known, 18> kMessages{{
    {hw_req_info, "MGMSG_HW_REQ_INFO", -1},
    {hw_get_info, "MGMSG_HW_GET_INFO", 84},
    {hw_no_flash_programming, "MGMSG_HW_NO_FLASH_PROGRAMMING", -1},
    {hw_response, "MGMSG_HW_RESPONSE", -1},
    {hw_rich_response, "MGMSG_HW_RICHRESPONSE", 68},
    {mod_set_chan_enable_state, "MGMSG_MOD_SET_CHANENABLESTATE", -1},
    {mot_req_pos_counter, "MGMSG_MOT_REQ_POSCOUNTER", -1},
    {mot_get_pos_counter, "MGMSG_MOT_GET_POSCOUNTER", 6},
    {mot_set_vel_params, "MGMSG_MOT_SET_VELPARAMS", 14},
    {mot_move_home, "MGMSG_MOT_MOVE_HOME", -1},
    {mot_move_homed, "MGMSG_MOT_MOVE_HOMED", -1},
    {mot_move_absolute, "MGMSG_MOT_MOVE_ABSOLUTE", 6},
    {mot_move_completed, "MGMSG_MOT_MOVE_COMPLETED", 14},
    {mot_move_stop, "MGMSG_MOT_MOVE_STOP", -1},
    {mot_move_stopped, "MGMSG_MOT_MOVE_STOPPED", 14},
    {mot_req_dc_status_update, "MGMSG_MOT_REQ_DCSTATUSUPDATE", -1},
    {mot_get_dc_status_update, "MGMSG_MOT_GET_DCSTATUSUPDATE", 14},
    {mot_ack_dc_status_update, "MGMSG_MOT_ACK_DCSTATUSUPDATE", -1},
}};

const Known* find(std::uint16_t id) {
  for (const auto& k : kMessages) {
    if (k.id == id) return &k;
  }
  return nullptr;
}

bool valid_address(std::uint8_t a) { return a == kHost || a == kController || a == 0x11 || (a >= 0x21 && a <= 0x2A); }

void put16(std::vector<std::uint8_t>& v, std::uint16_t x) {
  v.push_back(static_cast<std::uint8_t>(x & 0xFF));
  v.push_back(static_cast<std::uint8_t>(x >> 8));
}
void put32(std::vector<std::uint8_t>& v, std::uint32_t x) {
  put16(v, static_cast<std::uint16_t>(x & 0xFFFF));
  put16(v, static_cast<std::uint16_t>(x >> 16));
}
std::uint16_t get16(const std::vector<std::uint8_t>& d, std::size_t at) {
  return static_cast<std::uint16_t>(d[at] | (d[at + 1] << 8));
}
std::uint32_t get32(const std::vector<std::uint8_t>& d, std::size_t at) {
  return static_cast<std::uint32_t>(get16(d, at)) | (static_cast<std::uint32_t>(get16(d, at + 2)) << 16);
}
std::string text(const std::vector<std::uint8_t>& d, std::size_t at, std::size_t n) {
  std::string s;
  for (std::size_t i = at; i < at + n && i < d.size() && d[i] != 0; ++i) s.push_back(static_cast<char>(d[i]));
  return s;
}

Result<void> expect(const Message& m, std::uint16_t id1, std::uint16_t id2, std::uint16_t id3, std::size_t length) {
  if (m.id != id1 && m.id != id2 && m.id != id3) return fail(Errc::internal, "{} is not the expected message", message_name(m.id));
  if (m.data.size() != length) {
    return fail(Errc::corrupted_data, "{} carries {} data bytes, expected {}", message_name(m.id), m.data.size(), length);
  }
  return {};
}

}  // namespace

std::string message_name(std::uint16_t id) {
  if (const auto* k = find(id)) return fmt::format("{} (0x{:04x})", k->name, id);
  return fmt::format("message 0x{:04x}", id);
}

Message short_message(std::uint16_t id, std::uint8_t param1, std::uint8_t param2, std::uint8_t dest, std::uint8_t source) {
  Message m;
  m.id = id;
  m.param1 = param1;
  m.param2 = param2;
  m.dest = dest;
  m.source = source;
  return m;
}

Message long_message(std::uint16_t id, std::vector<std::uint8_t> data, std::uint8_t dest, std::uint8_t source) {
  Message m;
  m.id = id;
  m.dest = dest;
  m.source = source;
  m.data = std::move(data);
  m.long_form = true;
  return m;
}

std::vector<std::uint8_t> encode(const Message& m) {
  std::vector<std::uint8_t> out;
  out.reserve(6 + m.data.size());
  put16(out, m.id);
  if (m.long_form) {
    put16(out, static_cast<std::uint16_t>(m.data.size()));
    out.push_back(static_cast<std::uint8_t>(m.dest | 0x80));
    out.push_back(m.source);
    out.insert(out.end(), m.data.begin(), m.data.end());
  } else {
    out.push_back(m.param1);
    out.push_back(m.param2);
    out.push_back(m.dest);
    out.push_back(m.source);
  }
  return out;
}

Message move_absolute(std::int32_t counts, std::uint16_t channel) {
  std::vector<std::uint8_t> d;
  put16(d, channel);
  put32(d, static_cast<std::uint32_t>(counts));
  return long_message(mot_move_absolute, std::move(d));
}

Message set_velocity(std::int32_t min_velocity, std::int32_t acceleration, std::int32_t max_velocity, std::uint16_t channel) {
  std::vector<std::uint8_t> d;
  put16(d, channel);
  put32(d, static_cast<std::uint32_t>(min_velocity));
  put32(d, static_cast<std::uint32_t>(acceleration));
  put32(d, static_cast<std::uint32_t>(max_velocity));
  return long_message(mot_set_vel_params, std::move(d));
}

Result<StatusUpdate> parse_status(const Message& m) {
  LITHOSCAN_TRY(expect(m, mot_get_dc_status_update, mot_move_completed, mot_move_stopped, 14));
  StatusUpdate s;
  s.channel = get16(m.data, 0);
  s.position = static_cast<std::int32_t>(get32(m.data, 2));
  s.velocity = get16(m.data, 6);
  s.bits = get32(m.data, 10);
  return s;
}

std::vector<std::uint8_t> status_data(const StatusUpdate& s) {
  std::vector<std::uint8_t> d;
  put16(d, s.channel);
  put32(d, static_cast<std::uint32_t>(s.position));
  put16(d, s.velocity);
  put16(d, 0);  // motor current
  put32(d, s.bits);
  return d;
}

Result<std::int32_t> parse_position(const Message& m) {
  LITHOSCAN_TRY(expect(m, mot_get_pos_counter, mot_get_pos_counter, mot_get_pos_counter, 6));
  return static_cast<std::int32_t>(get32(m.data, 2));
}

Result<HardwareInfo> parse_hardware_info(const Message& m) {
  LITHOSCAN_TRY(expect(m, hw_get_info, hw_get_info, hw_get_info, 84));
  HardwareInfo h;
  h.serial = get32(m.data, 0);
  h.model = text(m.data, 4, 8);
  h.type = get16(m.data, 12);
  h.firmware = fmt::format("{}.{}.{}", m.data[16], m.data[15], m.data[14]);
  h.channels = get16(m.data, 82);
  return h;
}

std::vector<std::uint8_t> hardware_info_data(const HardwareInfo& info) {
  std::vector<std::uint8_t> d(84, 0);
  d[0] = static_cast<std::uint8_t>(info.serial & 0xFF);
  d[1] = static_cast<std::uint8_t>((info.serial >> 8) & 0xFF);
  d[2] = static_cast<std::uint8_t>((info.serial >> 16) & 0xFF);
  d[3] = static_cast<std::uint8_t>(info.serial >> 24);
  for (std::size_t i = 0; i < 8 && i < info.model.size(); ++i) d[4 + i] = static_cast<std::uint8_t>(info.model[i]);
  d[12] = static_cast<std::uint8_t>(info.type & 0xFF);
  d[13] = static_cast<std::uint8_t>(info.type >> 8);
  d[14] = 1;  // firmware 3.0.1 (minor, interim, major)
  d[15] = 0;
  d[16] = 3;
  d[82] = static_cast<std::uint8_t>(info.channels & 0xFF);
  d[83] = static_cast<std::uint8_t>(info.channels >> 8);
  return d;
}

std::string rich_response_text(const Message& m) {
  if (m.id == hw_response) return "the controller reported an error (MGMSG_HW_RESPONSE)";
  if (m.data.size() < 68) return "the controller reported an error (short MGMSG_HW_RICHRESPONSE)";
  return fmt::format("code {}: {} (in reply to {})", get16(m.data, 2), text(m.data, 4, 64), message_name(get16(m.data, 0)));
}

void MessageReader::feed(std::span<const std::uint8_t> bytes) { buffer_.insert(buffer_.end(), bytes.begin(), bytes.end()); }

void MessageReader::clear() { buffer_.clear(); }

std::optional<Message> MessageReader::next() {
  while (buffer_.size() >= 6) {
    const auto id = static_cast<std::uint16_t>(buffer_[0] | (buffer_[1] << 8));
    const Known* k = find(id);
    const bool is_long = (buffer_[4] & 0x80) != 0;
    const std::uint8_t dest = static_cast<std::uint8_t>(buffer_[4] & 0x7F), source = buffer_[5];
    const std::size_t length = is_long ? static_cast<std::size_t>(buffer_[2] | (buffer_[3] << 8)) : 0;
    const bool fits = k != nullptr && valid_address(dest) && valid_address(source) &&
                      (is_long ? k->length >= 0 && length == static_cast<std::size_t>(k->length) : k->length < 0);
    if (!fits) {  // not a header: slide by one byte
      buffer_.erase(buffer_.begin());
      ++skipped_;
      continue;
    }
    if (buffer_.size() < 6 + length) return std::nullopt;  // the rest has not arrived yet
    Message m;
    m.id = id;
    m.dest = dest;
    m.source = source;
    m.long_form = is_long;
    if (is_long) {
      m.data.assign(buffer_.begin() + 6, buffer_.begin() + 6 + static_cast<std::ptrdiff_t>(length));
    } else {
      m.param1 = buffer_[2];
      m.param2 = buffer_[3];
    }
    buffer_.erase(buffer_.begin(), buffer_.begin() + 6 + static_cast<std::ptrdiff_t>(length));
    return m;
  }
  return std::nullopt;
}

std::vector<std::uint8_t> strip_ftdi_status(std::span<const std::uint8_t> transfer, std::size_t max_packet) {
  std::vector<std::uint8_t> out;
  if (max_packet <= 2) return out;
  for (std::size_t at = 0; at < transfer.size(); at += max_packet) {
    const std::size_t end = std::min(transfer.size(), at + max_packet);
    if (end > at + 2) out.insert(out.end(), transfer.begin() + static_cast<std::ptrdiff_t>(at + 2),
                                 transfer.begin() + static_cast<std::ptrdiff_t>(end));
  }
  return out;
}

}  // namespace lithoscan::drivers::apt
