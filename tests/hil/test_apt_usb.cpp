// SPDX-License-Identifier: GPL-3.0-or-later
// The apt focus drive over real serial I/O: a pseudo-terminal whose other side is the simulated APT
// controller (simulators/apt_controller). The USB transport's libusb side is exercised without a
// controller: enumeration agrees with the kernel's device list (sysfs), opening a controller that is not
// there (directly and through a profile's usb drive) names what was looked for, and the hotplug
// callback registers and deregisters. Tests whose USB subsystem is absent skip (GTEST_SKIP) saying so.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <thread>
#include <utility>

#include <fmt/format.h>

#include "lithoscan/drivers/usb/apt_focus.hpp"
#include "lithoscan/drivers/usb/transport.hpp"
#include "lithoscan/simulators/apt_controller/apt_controller.hpp"

using namespace lithoscan;
using namespace std::chrono_literals;
using drivers::apt::AptFocus;
using drivers::apt::AptOptions;
using Clock = std::chrono::steady_clock;

namespace {

// The USB devices the kernel lists in sysfs (each device directory has idVendor, idProduct, busnum,
// devnum; interfaces have none). std::nullopt when there is no sysfs USB tree at all.
constexpr const char* kSysfsUsb = "/sys/bus/usb/devices";

struct KernelUsbDevice {
  std::uint16_t vendor = 0, product = 0;
  int bus = 0, address = 0;
};

std::optional<std::vector<KernelUsbDevice>> sysfs_usb_devices() {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(kSysfsUsb, ec)) return std::nullopt;
  auto read = [](const fs::path& file, int base) -> std::optional<long> {
    std::ifstream in(file);
    std::string text;
    if (!(in >> text)) return std::nullopt;
    try {
      return std::stol(text, nullptr, base);
    } catch (const std::exception&) {
      return std::nullopt;
    }
  };
  std::vector<KernelUsbDevice> out;
  for (const auto& entry : fs::directory_iterator(kSysfsUsb, ec)) {
    const auto vendor = read(entry.path() / "idVendor", 16), product = read(entry.path() / "idProduct", 16);
    const auto bus = read(entry.path() / "busnum", 10), address = read(entry.path() / "devnum", 10);
    if (!vendor || !product || !bus || !address) continue;
    out.push_back({static_cast<std::uint16_t>(*vendor), static_cast<std::uint16_t>(*product), static_cast<int>(*bus),
                   static_cast<int>(*address)});
  }
  return out;
}

class AptSerial : public ::testing::Test {
 protected:
  void start(double time_scale = 0.0) {
    sim::AptControllerOptions o;
    o.time_scale = time_scale;
    auto s = sim::AptControllerSim::start(o);
    ASSERT_TRUE(s) << s.error().describe();
    sim_ = std::move(*s);
  }

  std::unique_ptr<AptFocus> focus(int reply_timeout_ms = 400) {
    AptOptions o;
    o.transport = "serial";
    o.port = sim_->serial_path();
    o.reply_timeout = std::chrono::milliseconds(reply_timeout_ms);
    o.retries = 2;
    return std::make_unique<AptFocus>("zfocus", o);
  }

  std::unique_ptr<sim::AptControllerSim> sim_;
};

}  // namespace

TEST_F(AptSerial, IdentifiesTheControllerMovesAndReadsThePositionBack) {
  start();
  auto f = focus();
  ASSERT_TRUE(f->set("speed_um_s", 1500.0));
  auto r = f->initialize();
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_EQ(hal::as_text(*f->get("model")), "KDC101 serial 27000001");
  EXPECT_EQ(sim_->last_max_velocity(std::chrono::milliseconds(2000)), static_cast<std::int32_t>(std::llround(1500.0 * 772.9813692)));
  auto m = f->move_to(1234.5);
  ASSERT_TRUE(m) << m.error().describe();
  EXPECT_EQ(sim_->position_counts(), static_cast<std::int32_t>(std::llround(1234.5 * 34.55496)));
  EXPECT_NEAR(f->position_um(), 1234.5, 1.0 / 34.55496);
  EXPECT_FALSE(f->busy());
}

TEST_F(AptSerial, AMoveTakesItsTravelTimeAtTheSetSpeed) {
  start(1.0);
  auto f = focus();
  ASSERT_TRUE(f->set("speed_um_s", 1000.0));
  ASSERT_TRUE(f->initialize());
  const auto t0 = Clock::now();
  ASSERT_TRUE(f->move_to(200.0));
  const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  EXPECT_GE(ms, 190.0);
  EXPECT_LT(ms, 1000.0);
}

TEST_F(AptSerial, AControllerThatDoesNotAnswerFailsInitialisationNamingTheOperationAndPort) {
  start();
  sim_->set_faults({.no_reply = true, .garbage = false, .stall = false, .reject_moves = false});
  auto f = focus(100);
  const auto t0 = Clock::now();
  auto r = f->initialize();
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::timeout);
  EXPECT_NE(r.error().message.find("zfocus: identify: no reply (MGMSG_HW_GET_INFO (0x0006)) within 100 ms, 3 attempts"),
            std::string::npos)
      << r.error().message;
  EXPECT_NE(r.error().message.find(sim_->serial_path()), std::string::npos);
  EXPECT_LT(Clock::now() - t0, 2s) << "3 x 100 ms, never a hang";
}

TEST_F(AptSerial, GarbageFromTheControllerIsReportedAsSuch) {
  start();
  auto f = focus();
  ASSERT_TRUE(f->initialize());
  sim_->set_faults({.no_reply = false, .garbage = true, .stall = false, .reject_moves = false});
  auto r = f->move_to(10.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::corrupted_data);
  EXPECT_NE(r.error().message.find("bytes that are no APT message"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("zfocus: move to 10 um"), std::string::npos) << r.error().message;
  EXPECT_GT(f->apt_counters().garbage_bytes, 0u);
}

TEST_F(AptSerial, AStalledStageFailsTheMoveWithThePositionError) {
  start(1.0);
  auto f = focus();
  ASSERT_TRUE(f->initialize());
  sim_->set_faults({.no_reply = false, .garbage = false, .stall = true, .reject_moves = false});
  auto r = f->move_to(500.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::hardware_fault);
  EXPECT_NE(r.error().message.find("position error"), std::string::npos) << r.error().message;
}

TEST_F(AptSerial, AnErrorReplyFromTheControllerCarriesItsCodeAndText) {
  start();
  auto f = focus();
  ASSERT_TRUE(f->initialize());
  sim_->set_faults({.no_reply = false, .garbage = false, .stall = false, .reject_moves = true});
  auto r = f->move_to(20.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::hardware_fault);
  EXPECT_NE(r.error().message.find("code 42: Move out of range"), std::string::npos) << r.error().message;
}

TEST_F(AptSerial, AControllerThatVanishesMidMoveIsReportedWithinTheDeadline) {
  start(1.0);
  auto f = focus();
  ASSERT_TRUE(f->initialize());
  ASSERT_TRUE(f->start_move(2000.0));
  std::this_thread::sleep_for(50ms);
  sim_->vanish();
  const auto t0 = Clock::now();
  auto r = f->wait_until_ready("move to 2000 um");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::disconnected) << r.error().describe();
  EXPECT_NE(r.error().message.find("zfocus: move to 2000 um"), std::string::npos) << r.error().message;
  EXPECT_LT(Clock::now() - t0, 2s);
}

TEST_F(AptSerial, TheRegistryBuildsTheDriveFromAProfile) {
  start();
  hal::Registry registry;
  backends::register_apt(registry);
  auto p = parse_config("devices:\n  - {name: focus, role: focus_drive, backend: apt, transport: serial, port: " + sim_->serial_path() +
                            ", travel_um: [0, 12000], reply_timeout_ms: 200}\n",
                        "apt.yaml");
  ASSERT_TRUE(p);
  auto d = hal::build_devices(registry, *p);
  ASSERT_TRUE(d) << d.error().describe();
  ASSERT_TRUE(d->initialize_all());
  auto* focus = dynamic_cast<hal::FocusDrive*>(d->find("focus"));
  EXPECT_DOUBLE_EQ(focus->max_um(), 12000.0);
  EXPECT_TRUE(focus->move_to(42.0));
}

TEST(AptUsb, EnumerationReturnsExactlyTheDevicesTheKernelListsForAVendorAndProduct) {
  // The kernel's own list (sysfs) is the reference: for the Thorlabs id (whether or not a controller is
  // plugged in) and for every id present (root hubs at least), libusb enumeration through
  // list_usb_devices must find the same devices at the same bus and address, and no others.
  const auto kernel = sysfs_usb_devices();
  if (!kernel) GTEST_SKIP() << "needs a USB subsystem: " << kSysfsUsb << " does not exist here (a container or VM without USB)";
  if (kernel->empty()) GTEST_SKIP() << "needs at least one USB device (a root hub): " << kSysfsUsb << " lists none";
  if (auto probe = drivers::apt::list_usb_devices(0x0403, 0xfaf0); !probe) {
    GTEST_SKIP() << "needs libusb to start (usbfs, /dev/bus/usb): " << probe.error().message;
  }
  std::set<std::pair<std::uint16_t, std::uint16_t>> ids{{0x0403, 0xfaf0}};
  for (const auto& k : *kernel) ids.insert({k.vendor, k.product});
  for (const auto& [vendor, product] : ids) {
    std::multiset<std::pair<int, int>> want, got;
    for (const auto& k : *kernel) {
      if (k.vendor == vendor && k.product == product) want.insert({k.bus, k.address});
    }
    auto list = drivers::apt::list_usb_devices(vendor, product);
    ASSERT_TRUE(list) << list.error().describe();
    for (const auto& d : *list) {
      EXPECT_EQ(d.vendor, vendor);
      EXPECT_EQ(d.product, product);
      got.insert({d.bus, d.address});
    }
    EXPECT_EQ(got, want) << fmt::format("{:04x}:{:04x}: (bus, address) of the devices libusb found vs the ones {} lists", vendor,
                                        product, kSysfsUsb);
  }
}

TEST(AptUsb, AUsbFocusDriveWithNoSuchControllerFailsInitialisationNamingWhatItLookedFor) {
  // The drive as a profile builds it (transport usb, the controller's serial number), on a machine where
  // that controller is not plugged in: initialisation fails at once with the device, the USB id and the
  // serial it looked for, and why: not_found where libusb runs, io_error where there is no USB at all.
  const std::string serial = "27999999";
  auto list = drivers::apt::list_usb_devices(0x0403, 0xfaf0);
  if (list && !list->empty()) {
    GTEST_SKIP() << "needs a machine without a Thorlabs APT controller (USB 0403:faf0): " << list->size() << " plugged in here";
  }
  hal::Registry registry;
  backends::register_apt(registry);
  auto p = parse_config("devices:\n  - {name: zfocus, role: focus_drive, backend: apt, transport: usb, serial: '" + serial +
                            "', reply_timeout_ms: 200}\n",
                        "apt-usb.yaml");
  ASSERT_TRUE(p) << p.error().describe();
  auto d = hal::build_devices(registry, *p);
  ASSERT_TRUE(d) << d.error().describe();
  auto* focus = d->find("zfocus");
  ASSERT_NE(focus, nullptr);
  const auto t0 = Clock::now();
  auto r = d->initialize_all();
  const auto took = Clock::now() - t0;
  ASSERT_FALSE(r) << "initialised a USB controller with serial " << serial << " that is not there";
  const std::string prefix = "zfocus: initialise: USB 0403:faf0 serial " + serial + ": ";
  EXPECT_EQ(r.error().message.substr(0, prefix.size()), prefix) << r.error().message;
  if (list) {
    EXPECT_EQ(r.error().code, Errc::not_found) << r.error().describe();
    EXPECT_NE(r.error().message.find("no such controller on the USB (0 with this vendor and product id)"), std::string::npos)
        << r.error().message;
  } else {
    EXPECT_EQ(r.error().code, Errc::io_error) << r.error().describe();
    EXPECT_NE(r.error().message.find("libusb cannot start"), std::string::npos) << r.error().message;
  }
  EXPECT_FALSE(focus->initialized());
  EXPECT_EQ(focus->error_count(), 1u);
  EXPECT_LT(took, 1s) << "a missing controller is not waited for (no reply timeouts, no retries)";
}

TEST(AptUsb, OpeningAMissingControllerNamesWhatWasLookedForAtOnce) {
  if (!drivers::apt::list_usb_devices(0x0403, 0xfaf0)) GTEST_SKIP() << "libusb cannot start here (no USB subsystem)";
  drivers::apt::UsbSelector sel;
  sel.serial = "27999999";
  const auto t0 = Clock::now();
  auto t = drivers::apt::open_ftdi_usb(sel);
  ASSERT_FALSE(t);
  EXPECT_EQ(t.error().code, Errc::not_found);
  EXPECT_NE(t.error().message.find("USB 0403:faf0 serial 27999999: no such controller"), std::string::npos) << t.error().message;
  EXPECT_LT(Clock::now() - t0, 1s);
}

TEST(AptUsb, AHotplugCallbackRegistersAndDeregistersCleanly) {
  std::atomic<int> arrivals{0};
  auto watch = drivers::apt::UsbHotplugWatch::start(0x0403, 0xfaf0, [&](const drivers::apt::UsbDeviceInfo&, bool arrived) {
    if (arrived) ++arrivals;
  });
  if (!watch) GTEST_SKIP() << "no libusb hotplug here: " << watch.error().message;
  std::this_thread::sleep_for(200ms);
  auto list = drivers::apt::list_usb_devices(0x0403, 0xfaf0);
  ASSERT_TRUE(list);
  EXPECT_EQ(static_cast<std::size_t>(arrivals.load()), list->size()) << "enumeration reports each present device once";
  watch.value().reset();
}
