// SPDX-License-Identifier: GPL-3.0-or-later
// The FTDI bulk transport through libusb, enumeration and hotplug. FTDI vendor requests (FTDI
// application notes AN232B-04 and the FT232 data sheet): 0x00 reset/purge, 0x01 modem control,
// 0x02 flow control, 0x03 baud rate (divisor of 3 MHz), 0x04 data characteristics, 0x09 latency timer.
#include <libusb.h>

#include <atomic>
#include <cstring>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/drivers/usb/transport.hpp"
#include "lithoscan/protocols/apt/apt_protocol.hpp"

namespace lithoscan::drivers::apt {
namespace {

auto logger() { return log::get("drivers.usb"); }

constexpr std::uint8_t kOut = 0x02, kIn = 0x81;
constexpr std::uint8_t kVendorOut = 0x40;

std::string usb_error(int code) { return libusb_error_name(code); }

std::string read_serial(libusb_device* dev, libusb_device_handle* h) {
  libusb_device_descriptor d{};
  if (libusb_get_device_descriptor(dev, &d) != 0 || d.iSerialNumber == 0) return {};
  unsigned char text[64] = {};
  const int n = libusb_get_string_descriptor_ascii(h, d.iSerialNumber, text, sizeof text);
  return n > 0 ? std::string(reinterpret_cast<char*>(text), static_cast<std::size_t>(n)) : std::string();
}

class FtdiTransport final : public ByteTransport {
 public:
  FtdiTransport(libusb_context* ctx, libusb_device_handle* h, std::size_t max_packet, std::string name)
      : ctx_(ctx), h_(h), max_packet_(max_packet), name_(std::move(name)) {}
  ~FtdiTransport() override {
    libusb_release_interface(h_, 0);
    libusb_close(h_);
    libusb_exit(ctx_);
  }

  Result<void> write(std::span<const std::uint8_t> bytes, Deadline deadline) override {
    std::size_t done = 0;
    while (done < bytes.size()) {
      int sent = 0;
      const int rc = libusb_bulk_transfer(h_, kOut, const_cast<unsigned char*>(bytes.data() + done),
                                          static_cast<int>(bytes.size() - done), &sent, timeout_ms(deadline));
      done += static_cast<std::size_t>(std::max(0, sent));
      if (rc == LIBUSB_ERROR_NO_DEVICE) return fail(Errc::disconnected, "{}: the controller was unplugged", name_);
      if (rc == LIBUSB_ERROR_TIMEOUT && std::chrono::steady_clock::now() >= deadline) {
        return fail(Errc::timeout, "{}: the controller did not take the message before the deadline", name_);
      }
      if (rc != 0 && rc != LIBUSB_ERROR_TIMEOUT) return fail(Errc::io_error, "{}: bulk write: {}", name_, usb_error(rc));
    }
    return {};
  }

  Result<std::size_t> read(std::span<std::uint8_t> into, Deadline deadline) override {
    while (pending_.empty()) {
      std::uint8_t raw[512];
      int got = 0;
      const int rc = libusb_bulk_transfer(h_, kIn, raw, sizeof raw, &got, timeout_ms(deadline));
      if (rc == LIBUSB_ERROR_NO_DEVICE) return fail(Errc::disconnected, "{}: the controller was unplugged", name_);
      if (rc != 0 && rc != LIBUSB_ERROR_TIMEOUT) return fail(Errc::io_error, "{}: bulk read: {}", name_, usb_error(rc));
      const auto data = strip_ftdi_status(std::span<const std::uint8_t>(raw, static_cast<std::size_t>(std::max(0, got))), max_packet_);
      pending_.insert(pending_.end(), data.begin(), data.end());
      if (pending_.empty() && std::chrono::steady_clock::now() >= deadline) return std::size_t{0};
    }
    const std::size_t n = std::min(into.size(), pending_.size());
    std::memcpy(into.data(), pending_.data(), n);
    pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(n));
    return n;
  }

  void discard_input() override {
    pending_.clear();
    libusb_control_transfer(h_, kVendorOut, 0x00, 1, 1, nullptr, 0, 500);  // purge RX
  }

  [[nodiscard]] std::string describe() const override { return name_; }

 private:
  static unsigned int timeout_ms(Deadline deadline) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()).count();
    return static_cast<unsigned int>(std::clamp<long long>(left, 1, 100));
  }

  libusb_context* ctx_;
  libusb_device_handle* h_;
  std::size_t max_packet_;
  std::string name_;
  std::vector<std::uint8_t> pending_;
};

Result<libusb_context*> new_context() {
  libusb_context* ctx = nullptr;
  const int rc = libusb_init(&ctx);
  if (rc != 0) return fail(Errc::io_error, "libusb cannot start: {}", usb_error(rc));
  return ctx;
}

}  // namespace

Result<std::vector<UsbDeviceInfo>> list_usb_devices(std::uint16_t vendor, std::uint16_t product) {
  auto ctx = new_context();
  if (!ctx) return fail(ctx.error());
  libusb_device** list = nullptr;
  const ssize_t n = libusb_get_device_list(*ctx, &list);
  if (n < 0) {
    libusb_exit(*ctx);
    return fail(Errc::io_error, "libusb cannot list the USB devices: {}", usb_error(static_cast<int>(n)));
  }
  std::vector<UsbDeviceInfo> out;
  for (ssize_t i = 0; i < n; ++i) {
    libusb_device_descriptor d{};
    if (libusb_get_device_descriptor(list[i], &d) != 0 || d.idVendor != vendor || d.idProduct != product) continue;
    UsbDeviceInfo info{d.idVendor, d.idProduct, libusb_get_bus_number(list[i]), libusb_get_device_address(list[i]), {}};
    libusb_device_handle* h = nullptr;
    if (libusb_open(list[i], &h) == 0) {
      info.serial = read_serial(list[i], h);
      libusb_close(h);
    }
    out.push_back(info);
  }
  libusb_free_device_list(list, 1);
  libusb_exit(*ctx);
  return out;
}

Result<std::unique_ptr<ByteTransport>> open_ftdi_usb(const UsbSelector& sel) {
  const std::string what = fmt::format("USB {:04x}:{:04x}{}", sel.vendor, sel.product, sel.serial.empty() ? "" : " serial " + sel.serial);
  auto ctx = new_context();
  if (!ctx) return fail(ctx.error().with_context(what));
  libusb_device** list = nullptr;
  const ssize_t n = libusb_get_device_list(*ctx, &list);
  libusb_device_handle* handle = nullptr;
  int found = 0;
  std::string last_error;
  for (ssize_t i = 0; i < std::max<ssize_t>(0, n) && handle == nullptr; ++i) {
    libusb_device_descriptor d{};
    if (libusb_get_device_descriptor(list[i], &d) != 0 || d.idVendor != sel.vendor || d.idProduct != sel.product) continue;
    ++found;
    libusb_device_handle* h = nullptr;
    const int rc = libusb_open(list[i], &h);
    if (rc != 0) {
      last_error = fmt::format("cannot open bus {} device {}: {}", libusb_get_bus_number(list[i]), libusb_get_device_address(list[i]),
                               usb_error(rc));
      continue;
    }
    if (!sel.serial.empty() && read_serial(list[i], h) != sel.serial) {
      libusb_close(h);
      continue;
    }
    handle = h;
  }
  if (list) libusb_free_device_list(list, 1);
  if (handle == nullptr) {
    libusb_exit(*ctx);
    if (!last_error.empty()) return fail(Errc::io_error, "{}: {}", what, last_error);
    return fail(Errc::not_found, "{}: no such controller on the USB ({} with this vendor and product id)", what, found);
  }
  libusb_set_auto_detach_kernel_driver(handle, 1);  // ftdi_sio holds it otherwise
  if (const int rc = libusb_claim_interface(handle, 0); rc != 0) {
    libusb_close(handle);
    libusb_exit(*ctx);
    return fail(Errc::busy, "{}: cannot claim the interface: {}", what, usb_error(rc));
  }
  auto control = [&](std::uint8_t request, std::uint16_t value, std::uint16_t index) {
    return libusb_control_transfer(handle, kVendorOut, request, value, index, nullptr, 0, 500);
  };
  // Thorlabs' sequence: 115200 8N1, purge with 50 ms dwell before and after, reset, RTS/CTS, RTS set.
  int rc = control(0x03, 0x001A, 0);        // 3 MHz / 26 = 115384 baud (the nearest divisor to 115200)
  if (rc >= 0) rc = control(0x04, 0x0008, 1);  // 8 data bits, no parity, 1 stop bit
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  if (rc >= 0) rc = control(0x00, 1, 1);       // purge RX
  if (rc >= 0) rc = control(0x00, 2, 1);       // purge TX
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  if (rc >= 0) rc = control(0x00, 0, 1);       // reset
  if (rc >= 0) rc = control(0x02, 0, 0x0101);  // RTS/CTS flow control, interface A
  if (rc >= 0) rc = control(0x01, 0x0202, 1);  // RTS high
  if (rc >= 0) rc = control(0x09, 2, 1);       // 2 ms latency timer (replies arrive sooner)
  if (rc < 0) {
    libusb_release_interface(handle, 0);
    libusb_close(handle);
    libusb_exit(*ctx);
    return fail(Errc::io_error, "{}: FTDI set-up failed: {}", what, usb_error(rc));
  }
  std::size_t max_packet = 64;
  libusb_config_descriptor* config = nullptr;
  if (libusb_get_active_config_descriptor(libusb_get_device(handle), &config) == 0) {
    const auto& alt = config->interface[0].altsetting[0];
    for (int e = 0; e < alt.bNumEndpoints; ++e) {
      if (alt.endpoint[e].bEndpointAddress == kIn) max_packet = alt.endpoint[e].wMaxPacketSize;
    }
    libusb_free_config_descriptor(config);
  }
  logger()->info("{}: opened (bulk packets of {} bytes)", what, max_packet);
  return std::unique_ptr<ByteTransport>(std::make_unique<FtdiTransport>(*ctx, handle, max_packet, what));
}

struct UsbHotplugWatch::Impl {
  libusb_context* ctx = nullptr;
  libusb_hotplug_callback_handle handle = 0;
  Callback callback;
  std::atomic<std::uint64_t> events{0};
  std::atomic<bool> running{true};
  std::thread thread;

  static int on_event(libusb_context*, libusb_device* dev, libusb_hotplug_event event, void* self) {
    auto* impl = static_cast<Impl*>(self);
    libusb_device_descriptor d{};
    libusb_get_device_descriptor(dev, &d);
    UsbDeviceInfo info{d.idVendor, d.idProduct, libusb_get_bus_number(dev), libusb_get_device_address(dev), {}};
    impl->events.fetch_add(1);
    if (impl->callback) impl->callback(info, event == LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED);
    return 0;  // stay registered
  }
};

Result<std::unique_ptr<UsbHotplugWatch>> UsbHotplugWatch::start(std::uint16_t vendor, std::uint16_t product, Callback callback) {
  if (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG) == 0) {
    return fail(Errc::not_supported, "libusb on this system has no hotplug support");
  }
  auto ctx = new_context();
  if (!ctx) return fail(ctx.error());
  auto impl = std::make_unique<Impl>();
  impl->ctx = *ctx;
  impl->callback = std::move(callback);
  const int rc = libusb_hotplug_register_callback(
      impl->ctx, static_cast<libusb_hotplug_event>(LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED | LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT),
      LIBUSB_HOTPLUG_ENUMERATE, vendor, product, LIBUSB_HOTPLUG_MATCH_ANY, &Impl::on_event, impl.get(), &impl->handle);
  if (rc != LIBUSB_SUCCESS) {
    libusb_exit(impl->ctx);
    return fail(Errc::io_error, "cannot register a USB hotplug callback for {:04x}:{:04x}: {}", vendor, product, usb_error(rc));
  }
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] {
    while (raw->running.load()) {
      timeval tv{0, 100000};
      libusb_handle_events_timeout_completed(raw->ctx, &tv, nullptr);
    }
  });
  return std::unique_ptr<UsbHotplugWatch>(new UsbHotplugWatch(std::move(impl)));
}

UsbHotplugWatch::UsbHotplugWatch(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

UsbHotplugWatch::~UsbHotplugWatch() {
  libusb_hotplug_deregister_callback(impl_->ctx, impl_->handle);  // wakes the event loop
  impl_->running = false;
  if (impl_->thread.joinable()) impl_->thread.join();
  libusb_exit(impl_->ctx);
}

std::uint64_t UsbHotplugWatch::events() const noexcept { return impl_->events.load(); }

}  // namespace lithoscan::drivers::apt
