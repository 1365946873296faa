// SPDX-License-Identifier: GPL-3.0-or-later
// The aravis back end against Aravis's in-process Fake camera (a real GenICam device model with its own
// stream thread, registers and buffer pool). Only the Fake interface is enabled, so no GigE Vision
// discovery is ever broadcast. Aravis 0.8.26's in-process fake stream sends frames at its trigger
// frequency whether or not a software trigger came (the GigE fake camera honours triggers: see
// test_aravis_gige.cpp), so here a missing frame is made by holding every pool buffer.
#include <gtest/gtest.h>

#include <arv.h>

#include <set>
#include <thread>

#include "lithoscan/core/memory.hpp"
#include "lithoscan/drivers/aravis/aravis_camera.hpp"
#include "lithoscan/hal/registry.hpp"

using namespace lithoscan;
using namespace std::chrono_literals;
using drivers::aravis::AravisCamera;
using drivers::aravis::AravisOptions;
using Clock = std::chrono::steady_clock;

namespace {

// The fake camera's own test pattern (Aravis arvfakecamera.c, arv_fake_camera_diagonal_ramp) at gain 0
// and 10 ms exposure (scale 1): a wrong offset, stride, byte order or frame mix-up breaks it.
std::uint8_t expected8(std::uint32_t x, std::uint32_t y, std::uint64_t id) {
  return static_cast<std::uint8_t>((x + id + y) % 255u);
}
std::uint16_t expected16(std::uint32_t x, std::uint32_t y, std::uint64_t id) {
  return static_cast<std::uint16_t>((256u * (x + id + y)) % 65535u);
}

// A fill pattern that writes nothing: Aravis 0.8 then reports a payload of 0 bytes (a damaged frame).
void fill_nothing(ArvBuffer*, void*, guint32, guint32, ArvPixelFormat) {}

ArvFakeCamera* fake_of(const AravisCamera& camera) {
  ArvDevice* device = arv_camera_get_device(camera.native_handle());
  return arv_fake_device_get_fake_camera(reinterpret_cast<ArvFakeDevice*>(device));
}

class AravisFake : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { ASSERT_TRUE(drivers::aravis::select_interfaces({"Fake"})); }

  std::unique_ptr<AravisCamera> open(std::uint32_t buffers = 8) {
    AravisOptions o;
    o.device_id = "Fake_1";
    o.buffers = buffers;
    auto camera = std::make_unique<AravisCamera>("camera", o);
    auto r = camera->initialize();
    EXPECT_TRUE(r) << r.error().describe();
    return camera;
  }
};

void expect_pattern(const Frame& f) {
  ASSERT_FALSE(f.empty());
  for (std::uint32_t y = 0; y < f.height(); y += 7) {
    for (std::uint32_t x = 0; x < f.width(); x += 5) {
      if (f.pixel_type() == PixelType::u16) {
        ASSERT_EQ(f.pixels16()[std::size_t{y} * f.width() + x], expected16(x, y, f.sequence)) << x << "," << y;
      } else {
        ASSERT_EQ(f.pixels8()[std::size_t{y} * f.width() + x], expected8(x, y, f.sequence)) << x << "," << y;
      }
    }
  }
}

}  // namespace

TEST_F(AravisFake, OnlyTheFakeInterfaceIsEnabledSoNothingIsBroadcast) {
  arv_update_device_list();
  ASSERT_EQ(arv_get_n_devices(), 1u);
  EXPECT_STREQ(arv_get_device_id(0), "Fake_1");
  EXPECT_STREQ(arv_get_device_protocol(0), "Fake");
}

TEST_F(AravisFake, InitialisingReportsTheSensorAndNarrowsTheLimitsToTheDevice) {
  auto camera = open();
  EXPECT_EQ(camera->sensor_width(), 2048);
  EXPECT_EQ(camera->sensor_height(), 2048);
  EXPECT_NE(hal::as_text(*camera->get("model")).find("Fake"), std::string::npos);
  auto exposure = camera->spec("exposure_us");
  ASSERT_TRUE(exposure);
  EXPECT_DOUBLE_EQ(*exposure->lower, 10.0);
  EXPECT_DOUBLE_EQ(*exposure->upper, 1e7);
  auto width = camera->spec("roi_width");
  EXPECT_DOUBLE_EQ(*width->upper, 2048.0);
  auto formats = camera->spec("pixel_format");
  ASSERT_EQ(formats->allowed.size(), 2u);
  // A value the device cannot take names the property and the device's limits.
  auto r = camera->set("exposure_us", 5.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::invalid_argument);
  EXPECT_NE(r.error().message.find("exposure_us = 5 us is out of range (limits: 10 to 10000000 us)"), std::string::npos)
      << r.error().message;
}

TEST_F(AravisFake, FramesHoldThePixelsTheCameraSent) {
  auto camera = open();
  ASSERT_TRUE(camera->set("roi_width", std::int64_t{320}));
  ASSERT_TRUE(camera->set("roi_height", std::int64_t{240}));
  ASSERT_TRUE(camera->set("trigger", std::string("software")));
  ASSERT_TRUE(camera->start_stream());
  std::this_thread::sleep_for(50ms);
  camera->discard_pending();
  std::uint64_t previous = 0;
  for (int i = 0; i < 5; ++i) {
    auto f = camera->snap(Clock::now() + 2s);
    ASSERT_TRUE(f) << f.error().describe();
    EXPECT_EQ(f->width(), 320u);
    EXPECT_EQ(f->height(), 240u);
    EXPECT_EQ(f->pixel_type(), PixelType::u8);
    ASSERT_TRUE(f->validate());
    expect_pattern(*f);
    if (i > 0) {
      EXPECT_GT(f->sequence, previous) << "frames arrive in order";
    }
    previous = f->sequence;
  }
  const auto c = camera->stream_counters();
  EXPECT_EQ(c.delivered, 5u);
  EXPECT_EQ(c.failures, 0u);
  EXPECT_EQ(c.copied, 0u);
  ASSERT_TRUE(camera->stop_stream());
}

TEST_F(AravisFake, Mono16At2048SquareDeliversUint16FramesWithTheirPixels) {
  auto camera = open(4);
  ASSERT_TRUE(camera->set("pixel_format", std::string("Mono16")));
  ASSERT_TRUE(camera->set("roi_width", std::int64_t{2048}));
  ASSERT_TRUE(camera->set("roi_height", std::int64_t{2048}));
  ASSERT_TRUE(camera->start_stream());
  auto f = camera->snap(Clock::now() + 3s);
  ASSERT_TRUE(f) << f.error().describe();
  EXPECT_EQ(f->pixel_type(), PixelType::u16);
  EXPECT_EQ(f->significant_bits, 16);
  EXPECT_EQ(f->bytes(), 2048u * 2048u * 2u);
  expect_pattern(*f);
}

TEST_F(AravisFake, TheStreamsBuffersAreInMemoryBeforeTheFirstFrame) {
  // At 1 frame/s the camera has filled at most one or two of the 8 buffers of 8 MiB when start_stream
  // returns: left to the first fill, the others would not be resident yet (their page faults would
  // fall on the stream thread, frame after frame, through the first pass of the pool).
  auto camera = open(8);
  ASSERT_TRUE(camera->set("pixel_format", std::string("Mono16")));
  ASSERT_TRUE(camera->set("roi_width", std::int64_t{2048}));
  ASSERT_TRUE(camera->set("roi_height", std::int64_t{2048}));
  ASSERT_TRUE(camera->set("trigger", std::string("free_run")));
  ASSERT_TRUE(camera->set("frame_rate_hz", 1.0));
  const std::uint64_t before = resident_bytes();
  ASSERT_GT(before, 0u) << "needs /proc/self/status";
  ASSERT_TRUE(camera->start_stream());
  const std::uint64_t grown = resident_bytes() - before;
  EXPECT_GE(grown, 8u * 2048u * 2048u * 2u) << "grew by " << grown << " bytes";
  auto f = camera->next_frame(Clock::now() + 3s);
  ASSERT_TRUE(f) << f.error().describe();
  expect_pattern(*f);
  ASSERT_TRUE(camera->stop_stream());
}

TEST_F(AravisFake, FramesWrapPoolBuffersAndReturnThemWhenReleased) {
  auto camera = open(4);
  ASSERT_TRUE(camera->set("trigger", std::string("free_run")));
  ASSERT_TRUE(camera->set("frame_rate_hz", 200.0));
  ASSERT_TRUE(camera->start_stream());
  std::set<const std::byte*> addresses;
  for (int i = 0; i < 40; ++i) {  // released at once: the pool of 4 serves them all
    auto f = camera->next_frame(Clock::now() + 2s);
    ASSERT_TRUE(f) << f.error().describe();
    addresses.insert(f->data().data());
  }
  EXPECT_LE(addresses.size(), 4u) << "every frame wraps one of the 4 pool buffers (no copies)";
  EXPECT_EQ(camera->stream_counters().copied, 0u);

  // Holding every buffer starves the stream: the camera counts underruns (lost frames) ...
  camera->discard_pending();
  std::vector<Frame> held;
  while (held.size() < 4) {
    auto f = camera->next_frame(Clock::now() + 2s);
    ASSERT_TRUE(f) << f.error().describe();
    held.push_back(std::move(*f));
  }
  const auto before = camera->stream_counters().underruns;
  std::this_thread::sleep_for(100ms);
  EXPECT_GT(camera->stream_counters().underruns, before);
  // ... and releasing them lets frames flow again.
  held.clear();
  auto f = camera->next_frame(Clock::now() + 2s);
  ASSERT_TRUE(f) << f.error().describe();
  expect_pattern(*f);
}

TEST_F(AravisFake, LayoutChangesAreRefusedWhileStreamingAndAllowedAfter) {
  auto camera = open();
  ASSERT_TRUE(camera->start_stream());
  for (const char* p : {"roi_width", "binning", "pixel_format"}) {
    auto spec = camera->spec(p);
    auto r = camera->set(p, spec->allowed.empty() ? hal::PropertyValue{std::int64_t{256}} : spec->allowed.back());
    ASSERT_FALSE(r) << p;
    EXPECT_EQ(r.error().code, Errc::busy) << p;
    EXPECT_NE(r.error().message.find("cannot change while the stream runs"), std::string::npos) << r.error().message;
  }
  EXPECT_TRUE(camera->set("exposure_us", 2000.0)) << "exposure may change while streaming";
  ASSERT_TRUE(camera->stop_stream());
  EXPECT_TRUE(camera->set("binning", std::int64_t{2}));
  auto r = camera->set("roi_width", std::int64_t{2048});
  ASSERT_FALSE(r) << "2048 binned pixels do not fit a 2048 px sensor at binning 2";
  EXPECT_NE(r.error().message.find("leaves the sensor"), std::string::npos) << r.error().message;
}

TEST_F(AravisFake, AMissingFrameIsATimeoutNamingTheCameraWithinTheDeadline) {
  auto camera = open(2);
  ASSERT_TRUE(camera->set("trigger", std::string("software")));
  ASSERT_TRUE(camera->start_stream());
  std::vector<Frame> held;  // hold both pool buffers: the camera has nowhere to put a frame
  while (held.size() < 2) {
    auto f = camera->snap(Clock::now() + 2s);
    ASSERT_TRUE(f) << f.error().describe();
    held.push_back(std::move(*f));
  }
  const auto t0 = Clock::now();
  auto f = camera->snap(t0 + 300ms);
  const auto waited = Clock::now() - t0;
  ASSERT_FALSE(f);
  EXPECT_EQ(f.error().code, Errc::timeout);
  EXPECT_NE(f.error().message.find("camera: next frame: none arrived within"), std::string::npos) << f.error().message;
  EXPECT_GE(waited, 300ms);
  EXPECT_LT(waited, 450ms);
  EXPECT_EQ(camera->stream_counters().timeouts, 1u);
  EXPECT_GT(camera->stream_counters().underruns, 0u);
  // Counters are exposed for reports and /metrics.
  bool found = false;
  for (const auto& c : camera->counters()) found = found || (c.name == "frame_timeouts" && c.value == 1);
  EXPECT_TRUE(found);
}

TEST_F(AravisFake, AFrameWithoutItsPixelsIsRefusedAsCorruptedAndTheNextOneIsFine) {
  auto camera = open();
  ASSERT_TRUE(camera->set("trigger", std::string("software")));
  ASSERT_TRUE(camera->start_stream());
  std::this_thread::sleep_for(50ms);
  camera->discard_pending();
  arv_fake_camera_set_fill_pattern(fake_of(*camera), fill_nothing, nullptr);
  // The fake camera's own thread fills the buffers: one it had filled before the pattern changed can
  // still come first (this test failed once in a full run under load, 2026-12-15), so up to one frame
  // on either side of a change may be of the other kind, never more.
  auto bad = camera->snap(Clock::now() + 2s);
  if (bad) bad = camera->snap(Clock::now() + 2s);
  ASSERT_FALSE(bad);
  EXPECT_EQ(bad.error().code, Errc::corrupted_data);
  EXPECT_NE(bad.error().message.find("camera: frame"), std::string::npos) << bad.error().message;
  EXPECT_NE(bad.error().message.find("holds 0 bytes, expected 262144 for 512x512"), std::string::npos) << bad.error().message;
  arv_fake_camera_set_fill_pattern(fake_of(*camera), nullptr, nullptr);  // back to the camera's own pattern
  auto good = camera->snap(Clock::now() + 2s);
  if (!good && good.error().code == Errc::corrupted_data) good = camera->snap(Clock::now() + 2s);
  ASSERT_TRUE(good) << good.error().describe();
  expect_pattern(*good);
}

TEST_F(AravisFake, AnUnknownDeviceIdFailsToInitialiseNamingTheId) {
  AravisOptions o;
  o.device_id = "Fake_7";
  AravisCamera camera("overview", o);
  auto r = camera.initialize();
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("overview"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("Fake_7"), std::string::npos) << r.error().message;
}

TEST_F(AravisFake, TheRegistryBuildsTheCameraFromAProfile) {
  hal::Registry registry;
  backends::register_aravis(registry);
  auto profile = parse_config(R"(
name: camera test
devices:
  - {name: cam, role: camera, backend: aravis, device_id: Fake_1, buffers: 6,
     settings: {pixel_format: Mono16, exposure_us: 5000, trigger: software}}
backends:
  aravis: {interfaces: [Fake]}
)", "profile.yaml");
  ASSERT_TRUE(profile);
  auto devices = hal::build_devices(registry, *profile);
  ASSERT_TRUE(devices) << devices.error().describe();
  ASSERT_TRUE(devices->initialize_all());
  auto* cam = dynamic_cast<hal::Camera*>(devices->find("cam"));
  ASSERT_NE(cam, nullptr);
  EXPECT_EQ(cam->pixel_type(), PixelType::u16);
  EXPECT_DOUBLE_EQ(cam->exposure_us(), 5000.0);
  // A bad key names the file and the line.
  auto bad = parse_config("devices:\n  - {name: cam, role: camera, backend: aravis, device_id: Fake_1, bufers: 6}\n", "bad.yaml");
  auto r = hal::build_devices(registry, *bad);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("bad.yaml:2"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("bufers"), std::string::npos);
}
