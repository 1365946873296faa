// SPDX-License-Identifier: GPL-3.0-or-later
// The Device base class through a minimal device defined here (it tests the base, not a back end).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <thread>

#include "lithoscan/hal/device.hpp"

using namespace lithoscan;
using namespace lithoscan::hal;
using namespace std::chrono_literals;

namespace {

class ProbeDevice final : public Device {
 public:
  ProbeDevice() : Device("probe", Role::detector, "test") {
    auto serial = text_property("port", "/dev/null", "");
    serial.pre_init_only = true;
    add_property(serial);
    add_property(real_property("gain", "", 1.0, 0.1, 10.0, ""));
    auto ro = real_property("temperature_c", "C", 20.0, {}, {}, "");
    ro.read_only = true;
    add_property(ro);
  }
  std::atomic<int> applied{0};
  std::atomic<bool> moving{false};
  bool fail_next = false;
  [[nodiscard]] bool busy() const override { return moving.load(); }

 protected:
  Result<void> on_set(const PropertySpec&, const PropertyValue&) override {
    if (fail_next) return fail(Errc::hardware_fault, "controller refused");
    ++applied;
    return {};
  }
  PropertyValue on_get(const PropertySpec& spec, const PropertyValue& stored) const override {
    if (spec.name == "temperature_c") return 21.5;
    return stored;
  }
};

}  // namespace

TEST(Device, SetBeforeInitialisationOnlyStoresAndInitialiseLocksPreInitProperties) {
  ProbeDevice d;
  ASSERT_TRUE(d.set("port", std::string("/dev/ttyUSB0")));
  ASSERT_TRUE(d.set("gain", 2.0));
  EXPECT_EQ(d.applied, 0);
  ASSERT_TRUE(d.initialize());
  auto r = d.set("port", std::string("/dev/ttyUSB1"));
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::pre_init_only);
  EXPECT_EQ(std::get<std::string>(*d.get("port")), "/dev/ttyUSB0");
  ASSERT_TRUE(d.set("gain", 3.0));
  EXPECT_EQ(d.applied, 1);
}

TEST(Device, ReadOnlyPropertiesRefuseWritesAndReportTheHardwareValue) {
  ProbeDevice d;
  auto r = d.set("temperature_c", 30.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::read_only);
  EXPECT_DOUBLE_EQ(std::get<double>(*d.get("temperature_c")), 21.5);
}

TEST(Device, UnknownPropertyListsTheProperties) {
  ProbeDevice d;
  auto r = d.get("gian");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::unknown_property);
  EXPECT_NE(r.error().message.find("gain"), std::string::npos);
}

TEST(Device, ARefusedValueChangesNothing) {
  ProbeDevice d;
  ASSERT_TRUE(d.initialize());
  EXPECT_FALSE(d.set("gain", 50.0));
  d.fail_next = true;
  auto r = d.set("gain", 5.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::hardware_fault);
  EXPECT_NE(r.error().message.find("probe: set gain = 5"), std::string::npos) << r.error().message;
  EXPECT_DOUBLE_EQ(std::get<double>(*d.get("gain")), 1.0);
  EXPECT_EQ(d.error_count(), 1u);
}

TEST(Device, LockedForARunRefusesChanges) {
  ProbeDevice d;
  ASSERT_TRUE(d.initialize());
  d.lock_for_run(true);
  auto r = d.set("gain", 2.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::busy);
  d.lock_for_run(false);
  EXPECT_TRUE(d.set("gain", 2.0));
}

TEST(Device, WaitUntilReadyTimesOutWithDeviceOperationAndLimit) {
  // Busy for 5 s (then ready, so that a wait ignoring its 200 ms deadline ends in a success, not a
  // hang): the wait must fail at its deadline, no sooner and long before the device is ready.
  ProbeDevice d;
  d.moving = true;
  std::mutex m;
  std::condition_variable cv;
  bool done = false;
  std::thread settle([&] {
    std::unique_lock lock(m);
    cv.wait_for(lock, 5s, [&] { return done; });
    d.moving = false;
  });
  const auto t0 = std::chrono::steady_clock::now();
  auto r = d.wait_until_ready("move to 5 um", 200ms);
  const auto took = std::chrono::steady_clock::now() - t0;
  {
    std::lock_guard lock(m);
    done = true;
  }
  cv.notify_one();
  settle.join();
  ASSERT_FALSE(r) << "returned success after " << std::chrono::duration<double, std::milli>(took).count() << " ms";
  EXPECT_EQ(r.error().code, Errc::timeout);
  EXPECT_EQ(r.error().message, "probe: move to 5 um did not finish within 200 ms");
  EXPECT_GE(took, 200ms) << "gave up before its deadline";
  EXPECT_LT(took, 3s) << "the deadline was not kept";
}

TEST(Device, WaitUntilReadyWaitsForTheDeviceAndReturnsWhenItSettles) {
  // The device settles 300 ms in, well inside the 10 s deadline: the wait must succeed, not before the
  // device became ready (an instant return fails) and soon after it (a wait running to its deadline fails).
  ProbeDevice d;
  d.moving = true;
  using Clock = std::chrono::steady_clock;
  std::atomic<Clock::rep> settled_at{0};  // time_since_epoch().count(), set before the device is ready
  const auto t0 = Clock::now();
  std::thread t([&] {
    std::this_thread::sleep_for(300ms);
    settled_at = Clock::now().time_since_epoch().count();
    d.moving = false;
  });
  auto r = d.wait_until_ready("settle", 10s);
  const auto returned = Clock::now();
  t.join();
  ASSERT_TRUE(r) << r.error().describe();
  const auto settled = Clock::time_point(Clock::duration(settled_at.load()));
  auto ms = [](Clock::duration x) { return std::chrono::duration<double, std::milli>(x).count(); };
  EXPECT_GE(returned - t0, 300ms) << "returned after " << ms(returned - t0) << " ms, before the device settled";
  EXPECT_GE(returned - settled, Clock::duration::zero()) << "returned " << ms(settled - returned) << " ms before the device was ready";
  EXPECT_LT(returned - settled, 3s) << "returned " << ms(returned - settled) << " ms after the device was ready (deadline 10 s)";
}

TEST(Device, EveryDeviceHasAFiniteDefaultDeadline) {
  ProbeDevice d;
  EXPECT_EQ(d.default_timeout(), 5000ms);
  EXPECT_FALSE(d.set("timeout_ms", std::int64_t{0}));
}
