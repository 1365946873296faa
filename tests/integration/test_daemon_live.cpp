// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand's live mode, stop-all and console over HTTP: live frames (newest wins, counted), live mode
// and runs never together (live is refused while a run holds the devices; a run submitted during live
// waits in the queue), stop-all, the console's files with their Content-Security-Policy, and the
// console's session cookie on a daemon with a token.
#include "daemon_support.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

using Fixture = test::DaemonFixture;

json wait_live_frames(httplib::Client& c, std::uint64_t at_least) {
  json s;
  for (int i = 0; i < 500; ++i) {
    s = test::get_json(c, "/api/v1/live");
    if (s.value("frame_id", std::uint64_t{0}) >= at_least) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return s;
}

}  // namespace

TEST(DaemonLive, LiveModeScansWithoutStoringAndServesTheNewestFrameAsPng) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  int status = 0;
  auto on = test::post_json(c, "/api/v1/live", R"({"on": true, "channel": "reflection"})", &status);
  ASSERT_EQ(status, 200) << on;
  EXPECT_TRUE(on["on"].get<bool>());
  EXPECT_EQ(on["channels"], json::array({"reflection"}));
  auto s = wait_live_frames(c, 3);
  ASSERT_GE(s["frame_id"].get<int>(), 3) << s;
  auto png = c.Get("/api/v1/live/frame.png");
  ASSERT_TRUE(png);
  ASSERT_EQ(png->status, 200) << png->body;
  EXPECT_EQ(png->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(png->body.substr(1, 3), "PNG");
  EXPECT_FALSE(png->get_header_value("X-Frame-Id").empty());
  auto wrong = test::get_json(c, "/api/v1/live/frame.png?channel=fluorescence", &status);
  EXPECT_EQ(status, 400) << wrong;
  s = test::get_json(c, "/api/v1/live");
  const auto& k = s["counters"];
  EXPECT_GE(k["shown"].get<int>(), 1) << s;
  // Every frame is shown or dropped, except the newest one, which may still be either.
  EXPECT_GE(k["shown"].get<int>() + k["dropped"].get<int>() + 1, k["acquired"].get<int>()) << s;
  auto off = test::post_json(c, "/api/v1/live", R"({"on": false})", &status);
  EXPECT_EQ(status, 200);
  EXPECT_FALSE(off["on"].get<bool>());
  test::get_json(c, "/api/v1/live/frame.png", &status);
  EXPECT_EQ(status, 404);
  // Nothing was stored.
  EXPECT_EQ(test::get_json(c, "/api/v1/runs")["runs"].size(), 0u);
  // Bad input is refused with the reason.
  auto bad = test::post_json(c, "/api/v1/live", R"({"on": true, "channel": "infrared"})", &status);
  EXPECT_EQ(status, 400) << bad;
  EXPECT_NE(bad["error"]["message"].get<std::string>().find("infrared"), std::string::npos);
  test::post_json(c, "/api/v1/live", R"({"on": "yes"})", &status);
  EXPECT_EQ(status, 400);
  test::post_json(c, "/api/v1/live", R"({"on": true, "exposure": 3})", &status);
  EXPECT_EQ(status, 400);
}

TEST(DaemonLive, TheLiveStreamAnnouncesTheStateThenFramesWithTimeStampsAndStatistics) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  int status = 0;
  test::post_json(c, "/api/v1/live", R"({"on": true})", &status);
  ASSERT_EQ(status, 200);
  auto stream = f.daemon.client();
  std::string text;
  int frames = 0;
  stream.Get("/api/v1/live/events", [&](const char* data, std::size_t n) {
    text.append(data, n);
    frames = 0;
    for (std::size_t p = 0; (p = text.find("event: frame", p)) != std::string::npos; ++p) ++frames;
    return frames < 2;
  });
  ASSERT_NE(text.find("event: live"), std::string::npos) << text;
  ASSERT_GE(frames, 2) << text;
  const auto at = text.find("event: frame");
  const auto data = text.find("data: ", at) + 6;
  auto frame = json::parse(text.substr(data, text.find('\n', data) - data));
  const auto now_us = std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
  EXPECT_LT(std::llabs(now_us - frame["acquired_unix_us"].get<std::int64_t>()), 60'000'000);
  const auto& ch = frame["channels"][0];
  EXPECT_EQ(ch["name"], "fluorescence");
  EXPECT_EQ(ch["histogram"].size(), 64u);
  EXPECT_LE(ch["min"].get<double>(), ch["mean"].get<double>());
  EXPECT_LE(ch["mean"].get<double>(), ch["max"].get<double>());
  EXPECT_LE(ch["max"].get<double>(), ch["full_scale"].get<double>());
}

TEST(DaemonLive, LiveModeIsRefusedWhileARunHoldsTheDevicesAndARunWaitsWhileLiveIsOn) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  int status = 0;
  // A run holds the devices: live mode is refused with the reason.
  const std::string id = test::submit(c, test::plan_json(60, 64, {"fluorescence"}, {"summary"}, 1.0));
  ASSERT_FALSE(id.empty());
  test::wait_run(c, id, [](const json& r) { return r["state"] == "running"; });
  auto refused = test::post_json(c, "/api/v1/live", R"({"on": true})", &status);
  EXPECT_EQ(status, 409) << refused;
  EXPECT_NE(refused["error"]["message"].get<std::string>().find("holds the devices"), std::string::npos) << refused;
  test::post_json(c, "/api/v1/runs/" + id + "/abort", "", &status);
  test::wait_run(c, id, test::is_final);
  // Live on: a run submitted now waits in the queue until live mode is turned off.
  test::post_json(c, "/api/v1/live", R"({"on": true})", &status);
  ASSERT_EQ(status, 200);
  const std::string waiting = test::submit(c, test::plan_json(3, 32, {"fluorescence"}));
  ASSERT_FALSE(waiting.empty());
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + waiting)["state"], "queued");
  auto q = test::get_json(c, "/api/v1/queue");
  EXPECT_TRUE(q["waiting_for_live"].get<bool>()) << q;
  test::post_json(c, "/api/v1/live", R"({"on": false})", &status);
  EXPECT_EQ(test::wait_run(c, waiting, test::is_final)["state"], "done");
}

TEST(DaemonLive, StopAllTurnsLiveOffAbortsTheRunHoldsTheQueueAndDisablesTheLaser) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  int status = 0;
  const std::string id = test::submit(c, test::plan_json(60, 64, {"fluorescence"}, {"summary"}, 1.0));
  const std::string next = test::submit(c, test::plan_json(3, 32, {"fluorescence"}));
  test::wait_run(c, id, [](const json& r) { return r["slices_stored"].get<int>() >= 1; });
  auto stop = test::post_json(c, "/api/v1/stop", "", &status);
  ASSERT_EQ(status, 200) << stop;
  EXPECT_EQ(stop["aborted_run"], id);
  auto run = test::wait_run(c, id, test::is_final);
  EXPECT_EQ(run["state"], "aborted") << run;
  EXPECT_TRUE(test::get_json(c, "/api/v1/queue")["held"].get<bool>());
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + next)["state"], "queued");  // held: nothing else starts
  json laser;
  for (int i = 0; i < 200; ++i) {
    laser = test::get_json(c, "/api/v1/devices/laser/properties/enabled");
    if (laser["value"] == false) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_EQ(laser["value"], false) << laser;
  // Without a run: live off and the laser off at once.
  test::post_json(c, "/api/v1/runs/" + next + "/abort", "", &status);
  test::post_json(c, "/api/v1/live", R"({"on": true})", &status);
  ASSERT_EQ(status, 200);
  stop = test::post_json(c, "/api/v1/stop", "{}", &status);
  EXPECT_EQ(status, 200);
  EXPECT_FALSE(test::get_json(c, "/api/v1/live")["on"].get<bool>());
  EXPECT_TRUE(stop["aborted_run"].is_null());
}

TEST(DaemonLive, TheConsoleIsServedFromTheDaemonWithAContentSecurityPolicy) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  auto page = c.Get("/");
  ASSERT_TRUE(page);
  EXPECT_EQ(page->status, 200);
  EXPECT_EQ(page->get_header_value("Content-Type"), "text/html; charset=utf-8");
  const auto csp = page->get_header_value("Content-Security-Policy");
  EXPECT_NE(csp.find("script-src 'self'"), std::string::npos) << csp;
  EXPECT_EQ(csp.find("unsafe-inline"), std::string::npos) << csp;
  EXPECT_NE(page->body.find("data-view=\"live\""), std::string::npos);
  auto js = c.Get("/console/js/main.js");
  ASSERT_TRUE(js);
  EXPECT_EQ(js->status, 200);
  EXPECT_EQ(js->get_header_value("Content-Type"), "text/javascript; charset=utf-8");
  auto missing = c.Get("/console/js/nothing.js");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
  auto escape = c.Get("/console/../../etc/passwd");
  ASSERT_TRUE(escape);
  EXPECT_EQ(escape->status, 404);
}

TEST(DaemonLive, WithATokenTheConsoleLogsInOnceAndHoldsTheSessionInACookie) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  ::setenv("LITHOSCAND_TOKEN", "console-token", 1);
  test::Daemon daemon{dir / "storage", profile};
  const bool started = daemon.start();
  ::unsetenv("LITHOSCAND_TOKEN");
  ASSERT_TRUE(started) << daemon.log();
  auto c = daemon.client();
  EXPECT_EQ(c.Get("/")->status, 200);  // the page (its login prompt) loads without the token
  EXPECT_EQ(c.Get("/api/v1/devices")->status, 401);
  int status = 0;
  auto s = test::get_json(c, "/api/v1/session", &status);
  EXPECT_EQ(status, 200);
  EXPECT_FALSE(s["authenticated"].get<bool>());
  auto wrong = c.Post("/api/v1/session", R"({"token": "guess"})", "application/json");
  EXPECT_EQ(wrong->status, 401);
  EXPECT_FALSE(wrong->has_header("Set-Cookie"));
  auto login = c.Post("/api/v1/session", R"({"token": "console-token"})", "application/json");
  ASSERT_EQ(login->status, 200);
  const auto cookie = login->get_header_value("Set-Cookie");
  EXPECT_NE(cookie.find("HttpOnly"), std::string::npos) << cookie;
  EXPECT_NE(cookie.find("SameSite=Strict"), std::string::npos) << cookie;
  const auto value = cookie.substr(0, cookie.find(';'));
  httplib::Headers with{{"Cookie", value}};
  EXPECT_EQ(c.Get("/api/v1/devices", with)->status, 200);
  EXPECT_EQ(c.Get("/api/v1/devices", httplib::Headers{{"Cookie", "lithoscan_session=forged"}})->status, 401);
  EXPECT_EQ(c.Post("/api/v1/session/end", with, "", "application/json")->status, 200);
  EXPECT_EQ(c.Get("/api/v1/devices", with)->status, 401);
}
