// SPDX-License-Identifier: GPL-3.0-or-later
// The Thorlabs APT host-controller protocol ("Thorlabs Motion Controllers Host-Controller
// Communications Protocol", the messages a single-channel DC servo controller such as the KDC101 or
// TDC001 answers), as the apt focus drive speaks it, and the FTDI bulk-IN framing the USB transport
// removes. Pure functions and a streaming reader; any thread (one reader per stream).
//
// Every message starts with a 6-byte header, little endian:
//   short: id (u16), param1 (u8), param2 (u8), dest (u8), source (u8)
//   long:  id (u16), data length (u16), dest | 0x80, source; then `length` bytes of data
// Addresses: host 0x01, a single-channel controller 0x50 (generic USB unit). Channel ident 0x01.
// Messages covered (id, direction, data):
//   0x0005 HW_REQ_INFO            host -> ctrl  short
//   0x0006 HW_GET_INFO            ctrl -> host  84: serial u32, model char[8], type u16, firmware u8[4],
//                                               notes char[48], reserved u8[12], hw version u16,
//                                               mod state u16, channels u16
//   0x0018 HW_NO_FLASH_PROGRAMMING host -> ctrl short (sent once at start-up)
//   0x0080 HW_RESPONSE            ctrl -> host  short (an error without text)
//   0x0081 HW_RICHRESPONSE        ctrl -> host  68: message id u16, code u16, notes char[64]
//   0x0210 MOD_SET_CHANENABLESTATE host -> ctrl short: param1 channel, param2 0x01 on / 0x02 off
//   0x0411 MOT_REQ_POSCOUNTER     host -> ctrl  short: param1 channel
//   0x0412 MOT_GET_POSCOUNTER     ctrl -> host  6: channel u16, position s32 (encoder counts)
//   0x0413 MOT_SET_VELPARAMS      host -> ctrl  14: channel u16, min velocity s32, acceleration s32,
//                                               max velocity s32 (APT units)
//   0x0443 MOT_MOVE_HOME          host -> ctrl  short: param1 channel
//   0x0444 MOT_MOVE_HOMED         ctrl -> host  short: param1 channel
//   0x0453 MOT_MOVE_ABSOLUTE      host -> ctrl  6: channel u16, absolute position s32 (counts)
//   0x0464 MOT_MOVE_COMPLETED     ctrl -> host  14: status update (below)
//   0x0465 MOT_MOVE_STOP          host -> ctrl  short: param1 channel, param2 0x01 at once / 0x02 profiled
//   0x0466 MOT_MOVE_STOPPED       ctrl -> host  14: status update
//   0x0490 MOT_REQ_DCSTATUSUPDATE host -> ctrl  short: param1 channel
//   0x0491 MOT_GET_DCSTATUSUPDATE ctrl -> host  14: channel u16, position s32, velocity u16, motor
//                                               current s16, status bits u32
//   0x0492 MOT_ACK_DCSTATUSUPDATE host -> ctrl  short ("server alive", at least once a second on USB)
// Status bits used: 0x01 / 0x02 forward / reverse hardware limit, 0x10 / 0x20 moving forward /
// reverse, 0x40 / 0x80 jogging, 0x200 homing, 0x400 homed, 0x4000 position (tracking) error,
// 0x80000000 channel enabled.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan::drivers::apt {

enum MessageId : std::uint16_t {
  hw_req_info = 0x0005,
  hw_get_info = 0x0006,
  hw_no_flash_programming = 0x0018,
  hw_response = 0x0080,
  hw_rich_response = 0x0081,
  mod_set_chan_enable_state = 0x0210,
  mot_req_pos_counter = 0x0411,
  mot_get_pos_counter = 0x0412,
  mot_set_vel_params = 0x0413,
  mot_move_home = 0x0443,
  mot_move_homed = 0x0444,
  mot_move_absolute = 0x0453,
  mot_move_completed = 0x0464,
  mot_move_stop = 0x0465,
  mot_move_stopped = 0x0466,
  mot_req_dc_status_update = 0x0490,
  mot_get_dc_status_update = 0x0491,
  mot_ack_dc_status_update = 0x0492,
};

inline constexpr std::uint8_t kHost = 0x01;
inline constexpr std::uint8_t kController = 0x50;
inline constexpr std::uint8_t kChannel = 0x01;

namespace status {
inline constexpr std::uint32_t forward_limit = 0x00000001, reverse_limit = 0x00000002;
inline constexpr std::uint32_t moving_forward = 0x00000010, moving_reverse = 0x00000020;
inline constexpr std::uint32_t jogging_forward = 0x00000040, jogging_reverse = 0x00000080;
inline constexpr std::uint32_t homing = 0x00000200, homed = 0x00000400;
inline constexpr std::uint32_t position_error = 0x00004000, enabled = 0x80000000;
inline constexpr std::uint32_t in_motion = moving_forward | moving_reverse | jogging_forward | jogging_reverse | homing;
}  // namespace status

// "MGMSG_MOT_MOVE_ABSOLUTE (0x0453)", or "message 0x1234" for ids outside the list above.
std::string message_name(std::uint16_t id);

struct Message {
  std::uint16_t id = 0;
  std::uint8_t param1 = 0, param2 = 0;   // short messages
  std::uint8_t dest = kController;
  std::uint8_t source = kHost;
  std::vector<std::uint8_t> data;        // long messages
  bool long_form = false;
};

Message short_message(std::uint16_t id, std::uint8_t param1 = 0, std::uint8_t param2 = 0, std::uint8_t dest = kController,
                      std::uint8_t source = kHost);
Message long_message(std::uint16_t id, std::vector<std::uint8_t> data, std::uint8_t dest = kController, std::uint8_t source = kHost);
std::vector<std::uint8_t> encode(const Message& m);

// Builders for the host's messages.
Message move_absolute(std::int32_t counts, std::uint16_t channel = kChannel);
Message set_velocity(std::int32_t min_velocity, std::int32_t acceleration, std::int32_t max_velocity, std::uint16_t channel = kChannel);

// The 14-byte status of GET_DCSTATUSUPDATE, MOVE_COMPLETED and MOVE_STOPPED.
struct StatusUpdate {
  std::uint16_t channel = 0;
  std::int32_t position = 0;
  std::uint16_t velocity = 0;
  std::uint32_t bits = 0;
};
Result<StatusUpdate> parse_status(const Message& m);
std::vector<std::uint8_t> status_data(const StatusUpdate& s);
Result<std::int32_t> parse_position(const Message& m);  // GET_POSCOUNTER

struct HardwareInfo {
  std::uint32_t serial = 0;
  std::string model;
  std::uint16_t type = 0;
  std::string firmware;  // "major.interim.minor"
  std::uint16_t channels = 0;
};
Result<HardwareInfo> parse_hardware_info(const Message& m);
std::vector<std::uint8_t> hardware_info_data(const HardwareInfo& info);

// HW_RICHRESPONSE: "code 42: Move out of range (in reply to MGMSG_MOT_MOVE_ABSOLUTE (0x0453))".
std::string rich_response_text(const Message& m);

// Reassembles messages from a byte stream. Bytes that cannot start a message (an unknown id, a wrong
// address, a long message of the wrong length) are skipped one at a time until a header fits again;
// skipped() counts them so a caller can report a device that answers garbage.
class MessageReader {
 public:
  void feed(std::span<const std::uint8_t> bytes);
  // The next complete message, if one is buffered.
  std::optional<Message> next();
  void clear();
  [[nodiscard]] std::uint64_t skipped() const noexcept { return skipped_; }
  [[nodiscard]] std::size_t buffered() const noexcept { return buffer_.size(); }

 private:
  std::vector<std::uint8_t> buffer_;
  std::uint64_t skipped_ = 0;
};

// The FTDI chip starts every packet of a bulk IN transfer with two modem-status bytes; removes them
// from a transfer of `size` bytes read with packets of `max_packet` bytes (64 at full speed).
std::vector<std::uint8_t> strip_ftdi_status(std::span<const std::uint8_t> transfer, std::size_t max_packet);

}  // namespace lithoscan::drivers::apt
