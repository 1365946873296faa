// SPDX-License-Identifier: GPL-3.0-or-later
// The modbus back end's xy_stage against simulators/modbus_controller serving
// config/modbus/example-stage.yaml on 127.0.0.1: moves of both axes with their travel time, the
// travel limits refused before anything is written, homing, the stop coil of the safe state, and a
// controller fault reported with its meaning.
#include <gtest/gtest.h>

#include <cmath>
#include <thread>

#include "lithoscan/drivers/modbus/backend.hpp"
#include "lithoscan/hal/registry.hpp"
#include "lithoscan/hal/roles.hpp"
#include "lithoscan/simulators/modbus_controller/controller.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

namespace {

class ModbusStage : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto description = (test::source_dir() / "config/modbus/example-stage.yaml").string();
    auto map = drivers::modbus::load_register_map(description);
    ASSERT_TRUE(map) << map.error().describe();
    sim::ControllerOptions o;
    o.transport = "tcp";
    o.time_scale = 1.0;
    auto s = sim::ModbusControllerSim::start(std::move(*map), o);
    ASSERT_TRUE(s) << s.error().describe();
    sim_ = std::move(*s);
    backends::register_modbus(registry_);
    const std::string profile = "name: stage test\ndevices:\n"
                                "  - {name: stage, role: xy_stage, backend: modbus, settings: {timeout_ms: 2000, settle_ms: 1, speed_um_s: 10000}}\n"
                                "backends:\n  modbus: {description: " + description + ", transport: tcp, host: 127.0.0.1, port: " +
                                std::to_string(sim_->port()) + ", timeout_ms: 500, retries: 1}\n";
    auto p = parse_config(profile, "stage-profile.yaml");
    ASSERT_TRUE(p);
    auto d = hal::build_devices(registry_, *p);
    ASSERT_TRUE(d) << d.error().describe();
    devices_ = std::make_unique<hal::DeviceSet>(std::move(*d));
    auto r = devices_->initialize_all();
    ASSERT_TRUE(r) << r.error().describe();
  }
  hal::XyStage& stage() { return *dynamic_cast<hal::XyStage*>(devices_->find("stage")); }

  hal::Registry registry_;
  std::unique_ptr<sim::ModbusControllerSim> sim_;
  std::unique_ptr<hal::DeviceSet> devices_;
};

}  // namespace

TEST_F(ModbusStage, AMoveOfBothAxesTakesItsTravelTimeAndEndsWhereAsked) {
  EXPECT_DOUBLE_EQ(stage().x_min_um(), -50000.0);  // the travel comes from the description
  EXPECT_DOUBLE_EQ(stage().y_max_um(), 35000.0);
  const auto t0 = Clock::now();
  ASSERT_TRUE(stage().move_to(2000.0, -1000.0));
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_GE(s, 0.18);  // 2000 um at 10000 um/s (the simulator's speed register)
  EXPECT_LT(s, 1.5);
  EXPECT_NEAR(stage().position_um().first, 2000.0, 0.01);
  EXPECT_NEAR(stage().position_um().second, -1000.0, 0.01);
  EXPECT_NEAR(*sim_->value("stage", "x_position"), 2000.0, 0.01);
  EXPECT_NEAR(*sim_->value("stage", "y_position"), -1000.0, 0.01);
  EXPECT_FALSE(stage().busy());
}

TEST_F(ModbusStage, ATargetOutsideTheTravelIsRefusedBeforeAnythingIsWritten) {
  auto r = stage().move_to(60000.0, 0.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("x_um"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("50000"), std::string::npos) << r.error().message;
  EXPECT_DOUBLE_EQ(*sim_->value("stage", "x_target"), 0.0);
}

TEST_F(ModbusStage, HomingRunsToTheReferenceAndTheSafeStateStopsAMove) {
  ASSERT_TRUE(stage().move_to(1000.0, 1000.0));
  EXPECT_FALSE(stage().homed());
  ASSERT_TRUE(stage().home());
  EXPECT_TRUE(stage().homed());
  EXPECT_NEAR(stage().position_um().first, 0.0, 0.01);
  EXPECT_DOUBLE_EQ(*sim_->value("stage", "home"), 0.0);
  ASSERT_TRUE(stage().start_move(20000.0, 0.0));  // 2 s of travel
  std::this_thread::sleep_for(200ms);
  ASSERT_TRUE(stage().apply_safe_state());
  std::this_thread::sleep_for(50ms);
  const double x = stage().position_um().first;
  EXPECT_GT(x, 100.0);
  EXPECT_LT(x, 10000.0);  // stopped on the way, not at the target
  std::this_thread::sleep_for(200ms);
  EXPECT_NEAR(stage().position_um().first, x, 0.01);
  EXPECT_NEAR(*sim_->value("stage", "x_target"), x, 0.01);
}

TEST_F(ModbusStage, AControllerFaultFailsTheWaitWithItsMeaning) {
  ASSERT_TRUE(sim_->set_value("stage", "error", 2));
  auto r = stage().move_to(100.0, 100.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::hardware_fault);
  EXPECT_NE(r.error().message.find("motor stalled"), std::string::npos) << r.error().message;
}
