// SPDX-License-Identifier: GPL-3.0-or-later
// The apt xy stage (drivers/apt) over real serial I/O: each axis opens a pseudo-terminal (openpty)
// whose other side is a simulated Thorlabs APT controller (simulators/apt_controller) speaking the real
// codec bytes of protocols/apt. That simulator is the real component here: the driver, its termios
// transport and the kernel's tty layer run as they would against a KDC101 on /dev/ttyUSBn. Faults: no
// reply, a limit switch, a wrong device (a piezo controller, a swapped serial number), garbage. The
// last test needs a real stage (LITHOSCAN_APT_X_PORT / LITHOSCAN_APT_Y_PORT) and skips without one.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <thread>

#include <fmt/format.h>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/drivers/apt/apt_stage.hpp"
#include "lithoscan/hal/registry.hpp"
#include "lithoscan/simulators/apt_controller/apt_controller.hpp"

using namespace lithoscan;

namespace {

constexpr double kMtsCountsPerUm = 34.304;  // MTS50-Z8 (the stage_model preset of the profile below)

struct TwoControllers {
  std::unique_ptr<sim::AptControllerSim> x, y;
};

TwoControllers start_controllers(const std::string& x_model = "KDC101") {
  TwoControllers c;
  sim::AptControllerOptions o;
  o.counts_per_um = kMtsCountsPerUm;
  o.velocity_per_um_s = kMtsCountsPerUm * 2048.0 / 6.0e6 * 65536.0;
  o.time_scale = 0.05;  // moves at 20 x the set speed
  o.model = x_model;
  o.serial_number = 27000001;
  auto x = sim::AptControllerSim::start(o);
  EXPECT_TRUE(x) << x.error().message;
  o.model = "KDC101";
  o.serial_number = 27000002;
  auto y = sim::AptControllerSim::start(o);
  EXPECT_TRUE(y) << y.error().message;
  c.x = std::move(*x);
  c.y = std::move(*y);
  return c;
}

std::string stage_profile(const std::string& x_port, const std::string& y_port, const std::string& extra = "",
                          std::uint32_t x_serial = 27000001) {
  return fmt::format(
      "name: apt stage\ndevices:\n"
      "  - name: stage\n    role: xy_stage\n    backend: apt\n    stage_model: mts50-z8\n"
      "    x: {{port: {}, serial: {}}}\n    y: {{port: {}, serial: 27000002}}\n"
      "    reply_timeout_ms: 150\n    retries: 1\n{}"
      "    settings: {{speed_um_s: 2000, settle_ms: 5}}\n",
      x_port, x_serial, y_port, extra);
}

struct Built {
  hal::DeviceSet devices;
  hal::XyStage* stage = nullptr;
};

Result<Built> build(const std::string& profile) {
  hal::Registry registry;
  backends::register_apt_stage(registry);
  auto doc = parse_config(profile, "apt-profile");
  if (!doc) return fail(doc.error());
  auto set = hal::build_devices(registry, *doc);
  if (!set) return fail(set.error());
  Built b{std::move(*set), nullptr};
  b.stage = dynamic_cast<hal::XyStage*>(b.devices.find("stage"));
  return b;
}

}  // namespace

TEST(AptStage, MovesBothAxesInEncoderCountsIsBusyUntilBothCompleteAndHomes) {
  auto c = start_controllers();
  auto b = build(stage_profile(c.x->serial_path(), c.y->serial_path()));
  ASSERT_TRUE(b) << b.error().message;
  ASSERT_TRUE(b->stage->initialize()) << "initialise";
  EXPECT_NE(std::get<std::string>(*b->stage->get("x_controller")).find("KDC101 serial 27000001"), std::string::npos);
  EXPECT_NEAR(b->stage->x_max_um(), 50000.0, 1e-9);  // the preset's travel
  // The velocity the controller was given: 2000 um/s in the KDC101's units for 34,304 counts per mm.
  EXPECT_EQ(c.x->last_max_velocity(std::chrono::milliseconds(2000)), static_cast<std::int32_t>(std::llround(2000.0 * kMtsCountsPerUm * 2048.0 / 6.0e6 * 65536.0)));

  ASSERT_TRUE(b->stage->start_move(1500.0, 3000.0));
  EXPECT_TRUE(b->stage->busy()) << "a 3 mm move at 40 mm/s takes 75 ms: busy right after the command";
  ASSERT_TRUE(b->stage->wait_until_ready("move", std::chrono::milliseconds(5000)));
  EXPECT_EQ(c.x->position_counts(), std::llround(1500.0 * kMtsCountsPerUm));
  EXPECT_EQ(c.y->position_counts(), std::llround(3000.0 * kMtsCountsPerUm));
  const auto [x, y] = b->stage->position_um();
  EXPECT_NEAR(x, 1500.0, 0.05);
  EXPECT_NEAR(y, 3000.0, 0.05);
  EXPECT_FALSE(b->stage->busy());

  ASSERT_TRUE(b->stage->home());
  EXPECT_TRUE(b->stage->homed());
  EXPECT_EQ(c.x->position_counts(), 0);
  EXPECT_EQ(c.y->position_counts(), 0);
  // A move outside the travel is refused before a move is sent.
  auto out = b->stage->move_to(60000.0, 0.0);
  ASSERT_FALSE(out);
  EXPECT_NE(out.error().message.find("x_um"), std::string::npos) << out.error().message;
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(c.x->position_counts(), 0);
}

TEST(AptStage, NoReplyALimitSwitchAndGarbageFailTheMoveNamingTheAxisAndPort) {
  auto c = start_controllers();
  auto b = build(stage_profile(c.x->serial_path(), c.y->serial_path()));
  ASSERT_TRUE(b) << b.error().message;
  ASSERT_TRUE(b->stage->initialize());

  c.y->set_faults({.limit_switch = true});
  auto limit = b->stage->move_to(0.0, 4000.0);
  ASSERT_FALSE(limit);
  EXPECT_EQ(limit.error().code, Errc::hardware_fault);
  EXPECT_NE(limit.error().message.find("limit switch"), std::string::npos) << limit.error().message;
  EXPECT_NE(limit.error().message.find("y axis (" + c.y->serial_path() + ")"), std::string::npos) << limit.error().message;
  c.y->set_faults({});

  c.x->set_faults({.no_reply = true});
  auto silent = b->stage->move_to(100.0, 100.0);
  ASSERT_FALSE(silent);
  EXPECT_EQ(silent.error().code, Errc::timeout);
  EXPECT_NE(silent.error().message.find("x axis (" + c.x->serial_path() + ")"), std::string::npos) << silent.error().message;
  EXPECT_NE(silent.error().message.find("no reply"), std::string::npos) << silent.error().message;

  c.x->set_faults({.garbage = true});
  auto garbage = b->stage->move_to(200.0, 100.0);
  ASSERT_FALSE(garbage);
  EXPECT_EQ(garbage.error().code, Errc::corrupted_data);
  EXPECT_NE(garbage.error().message.find("no APT message"), std::string::npos) << garbage.error().message;

  c.x->set_faults({});
  EXPECT_TRUE(b->stage->move_to(300.0, 100.0)) << "the line recovers once the controller answers again";
  EXPECT_EQ(c.x->position_counts(), std::llround(300.0 * kMtsCountsPerUm));
}

TEST(AptStage, AWrongDeviceOnThePortIsRefusedAtInitialisation) {
  {
    auto c = start_controllers("KPZ101");  // a piezo controller answers on the x port
    auto b = build(stage_profile(c.x->serial_path(), c.y->serial_path()));
    ASSERT_TRUE(b) << b.error().message;
    auto r = b->stage->initialize();
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("wrong device"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find("KPZ101"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(c.x->serial_path()), std::string::npos) << r.error().message;
  }
  {
    auto c = start_controllers();
    auto b = build(stage_profile(c.x->serial_path(), c.y->serial_path(), "", 27000002));  // the y controller's number
    ASSERT_TRUE(b) << b.error().message;
    auto r = b->stage->initialize();
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("expects serial 27000002"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find("swapped"), std::string::npos) << r.error().message;
  }
  {
    // Profile errors name the key: one port for both axes, an unknown stage model, no port at all.
    auto same = build(stage_profile("/dev/ttyUSB0", "/dev/ttyUSB0"));
    ASSERT_FALSE(same);
    EXPECT_NE(same.error().message.find("same port"), std::string::npos) << same.error().message;
    std::string unknown = stage_profile("/dev/ttyUSB0", "/dev/ttyUSB1");
    unknown.replace(unknown.find("mts50-z8"), 8, "mls999");
    auto model = build(unknown);
    ASSERT_FALSE(model);
    EXPECT_NE(model.error().message.find("unknown stage model 'mls999'"), std::string::npos) << model.error().message;
    auto missing = build(stage_profile("/dev/lithoscan-no-such-port", "/dev/ttyUSB1"));
    ASSERT_TRUE(missing);
    auto r = missing->stage->initialize();
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find("/dev/lithoscan-no-such-port"), std::string::npos) << r.error().message;
  }
}

TEST(AptStage, ATilePlanOnTheRealStageNeedsItsCalibration) {
  auto c = start_controllers();
  // The simulated confocal with the apt stage: a real (not simulated) stage, so no identity default.
  auto profile = [&](const std::string& calibration) {
    return fmt::format(
        "name: confocal with an apt stage\ndevices:\n"
        "  - {{name: laser, role: laser_source, backend: sim-confocal}}\n"
        "  - {{name: objectives, role: objective_turret, backend: sim-confocal}}\n"
        "  - {{name: scanner, role: scan_head, backend: sim-confocal}}\n"
        "  - {{name: focus, role: focus_drive, backend: sim-confocal}}\n"
        "  - {{name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}}\n"
        "  - {{name: stage, role: xy_stage, backend: apt, stage_model: mts50-z8, x: {{port: {}}}, y: {{port: {}}}{}}}\n"
        "backends:\n  sim-confocal: {{time_scale: 0, phantom: {{size_um: [400, 400, 100]}}}}\n",
        c.x->serial_path(), c.y->serial_path(), calibration);
  };
  acquisition::ZStackPlan plan;
  plan.settings.format_x = plan.settings.format_y = 64;
  plan.settings.zoom = 4.0;
  plan.settings.channels = {"fluorescence"};
  plan.slices = 1;
  plan.tiles = acquisition::TileSpec{};
  plan.tiles->columns = plan.tiles->rows = 2;
  plan.tiles->centre_um = {-10000.0, 10000.0};  // sample coordinates: the stage goes to (10000, 10000) um turned back
  auto validate = [&](const std::string& calibration) -> Result<acquisition::ValidatedPlan> {
    auto doc = parse_config(profile(calibration), "apt-confocal");
    if (!doc) return fail(doc.error());
    auto inst = acquisition::open_instrument(*doc, backends::builtin_registry());
    if (!inst) return fail(inst.error());
    acquisition::AcquisitionEngine engine(*inst->microscope);
    return engine.validate(plan);
  };
  {
    auto v = validate("");
    ASSERT_FALSE(v);
    EXPECT_NE(v.error().message.find("lithoscan calibrate-stage"), std::string::npos) << v.error().message;
    EXPECT_NE(v.error().message.find("'stage'"), std::string::npos) << v.error().message;
  }
  {
    // Calibrated (a 90 degree rotation): the stage moves are the tile centres turned back.
    auto v = validate(", calibration: {matrix: [[0, -1], [1, 0]]}");
    ASSERT_TRUE(v) << v.error().message;
    ASSERT_EQ(v->stage_positions.size(), 4u);
    for (std::size_t i = 0; i < 4; ++i) {
      EXPECT_NEAR(v->stage_positions[i][0], v->tile_positions[i][1], 1e-9);
      EXPECT_NEAR(v->stage_positions[i][1], -v->tile_positions[i][0], 1e-9);
    }
  }
}

TEST(AptStage, ARealStageMovesAndComesBack) {
  const char* xp = std::getenv("LITHOSCAN_APT_X_PORT");
  const char* yp = std::getenv("LITHOSCAN_APT_Y_PORT");
  if (xp == nullptr || yp == nullptr) {
    GTEST_SKIP() << "needs a Thorlabs APT xy stage (two KDC101/TDC001 with MTS50-Z8 or Z8 actuators on their USB serial ports): "
                    "set LITHOSCAN_APT_X_PORT and LITHOSCAN_APT_Y_PORT (e.g. /dev/ttyUSB0, /dev/ttyUSB1)";
  }
  auto b = build(fmt::format("name: real\ndevices:\n  - {{name: stage, role: xy_stage, backend: apt, stage_model: mts50-z8, "
                             "x: {{port: {}}}, y: {{port: {}}}, settings: {{speed_um_s: 1000, settle_ms: 50}}}}\n", xp, yp));
  ASSERT_TRUE(b) << b.error().message;
  ASSERT_TRUE(b->stage->initialize());
  const auto [x0, y0] = b->stage->position_um();
  const double x1 = std::clamp(x0 + 100.0, b->stage->x_min_um(), b->stage->x_max_um());
  ASSERT_TRUE(b->stage->move_to(x1, y0));
  EXPECT_NEAR(b->stage->position_um().first, x1, 1.0);
  ASSERT_TRUE(b->stage->move_to(x0, y0));
  EXPECT_NEAR(b->stage->position_um().first, x0, 1.0);
}
