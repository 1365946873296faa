// SPDX-License-Identifier: GPL-3.0-or-later
// Byte transports for the APT protocol: a serial port (termios: the ftdi_sio kernel driver's
// /dev/ttyUSBn, a USB-serial adapter, a pseudo-terminal in tests) and the FTDI chip's bulk endpoints
// through libusb (for controllers the kernel driver is kept away from). Both run the line as Thorlabs
// prescribes: 115200 baud, 8 data bits, 1 stop bit, no parity, RTS/CTS flow control, RTS set.
// Also libusb enumeration and hotplug registration for the controllers (VID 0x0403, PID 0xfaf0).
// A transport is used by one thread at a time (the device that owns it serialises access).
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/protocols/apt/apt_protocol.hpp"

namespace lithoscan::drivers::apt {

using Deadline = std::chrono::steady_clock::time_point;

class ByteTransport {
 public:
  virtual ~ByteTransport() = default;
  virtual Result<void> write(std::span<const std::uint8_t> bytes, Deadline deadline) = 0;
  // Waits until at least one byte arrived or the deadline passed (then returns 0 bytes).
  virtual Result<std::size_t> read(std::span<std::uint8_t> into, Deadline deadline) = 0;
  // Drops whatever the line holds (after garbage or a timeout).
  virtual void discard_input() = 0;
  [[nodiscard]] virtual std::string describe() const = 0;  // "/dev/ttyUSB0" or "USB 0403:faf0 serial 27000001"
};

// Reads from `transport` into `reader` until a message `wanted` arrives (returned), or, without one
// wanted, until the deadline; then nullopt. Every other complete message goes to `other` on the way.
// The transport's errors (disconnected ...) are returned as they are.
Result<std::optional<Message>> read_messages(ByteTransport& transport, MessageReader& reader, std::optional<std::uint16_t> wanted,
                                             Deadline deadline, const std::function<void(const Message&)>& other);

// Opens a serial port. `rtscts` is the hardware flow control (ignored by pseudo-terminals).
Result<std::unique_ptr<ByteTransport>> open_serial(const std::string& path, int baud = 115200, bool rtscts = true);

struct UsbSelector {
  std::uint16_t vendor = 0x0403;   // FTDI
  std::uint16_t product = 0xfaf0;  // Thorlabs APT controllers
  std::string serial;              // the 8-digit serial number; empty: the only one
};

// Claims the FTDI interface of a matching device (detaching the kernel driver) and sets it up.
Result<std::unique_ptr<ByteTransport>> open_ftdi_usb(const UsbSelector& selector);

struct UsbDeviceInfo {
  std::uint16_t vendor = 0, product = 0;
  std::uint8_t bus = 0, address = 0;
  std::string serial;  // empty when the descriptor could not be read (no permission)
};

// Lists the USB devices with this vendor and product id (empty when there are none).
Result<std::vector<UsbDeviceInfo>> list_usb_devices(std::uint16_t vendor, std::uint16_t product);

// Registers a libusb hotplug callback for arrivals and departures of vendor:product devices and keeps
// a thread handling libusb events until destroyed. Errc::not_supported where libusb has no hotplug.
class UsbHotplugWatch {
 public:
  using Callback = std::function<void(const UsbDeviceInfo& device, bool arrived)>;
  static Result<std::unique_ptr<UsbHotplugWatch>> start(std::uint16_t vendor, std::uint16_t product, Callback callback);
  ~UsbHotplugWatch();
  UsbHotplugWatch(const UsbHotplugWatch&) = delete;
  UsbHotplugWatch& operator=(const UsbHotplugWatch&) = delete;
  [[nodiscard]] std::uint64_t events() const noexcept;

 private:
  struct Impl;
  explicit UsbHotplugWatch(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace lithoscan::drivers::apt
