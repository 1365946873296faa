// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand over HTTP: a real daemon on an ephemeral loopback port with the simulated microscope.
// Devices and properties, runs from submission to results, the event stream, pause/resume/abort,
// the queue's order, downloads, metrics, and the OpenAPI file against the routes the server has.
#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <set>

#include <yaml-cpp/yaml.h>

#include "daemon_support.hpp"
#include "lithoscan/daemon/api.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/png.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

using Fixture = test::DaemonFixture;

}  // namespace

TEST(DaemonApi, RefusesToListenBeyondLoopbackWithoutAToken) {
  test::TempDir dir;
  test::Daemon daemon(dir / "storage", test::write_profile(dir.path()));
  EXPECT_FALSE(daemon.start("0.0.0.0:0"));
  EXPECT_EQ(daemon.exit_status(), 2);
  EXPECT_NE(daemon.log().find("without a token"), std::string::npos) << daemon.log();
}

// core/huge_pages.hpp: the daemon re-executes itself once with glibc.malloc.hugetlb=1 and the two
// allocator settings beside it (same pid, so the environment of the running process shows them), and not
// with LITHOSCAN_HUGE_PAGES=0.
TEST(DaemonApi, RunsWithHugePagesAskedOfTheAllocatorUnlessTurnedOff) {
  std::ifstream thp("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string mode;
  if (!std::getline(thp, mode) || mode.find("[never]") != std::string::npos) GTEST_SKIP() << "needs transparent huge pages (not [never])";
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "the sanitizer build keeps its own allocator and does not re-execute";
#endif
  if (std::getenv("GLIBC_TUNABLES") != nullptr) GTEST_SKIP() << "needs an environment without GLIBC_TUNABLES";
  auto environment = [](pid_t pid) {
    std::string env = test::slurp_file(std::filesystem::path("/proc") / std::to_string(pid) / "environ");
    std::replace(env.begin(), env.end(), '\0', '\n');
    return env;
  };
  {
    Fixture f;
    ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
    // glibc 2.36 cuts the variable after its first setting while it parses it, so only that one is seen
    // here. The other two still take effect (checked by hand: malloc_stats() then lists one arena, and a
    // 3 MB block comes from the heap); tests/unit AllocatorTunables checks the whole value.
    EXPECT_NE(environment(f.daemon.pid()).find("GLIBC_TUNABLES=glibc.malloc.hugetlb=1"), std::string::npos) << environment(f.daemon.pid());
    EXPECT_EQ(f.daemon.terminate(), 0);
  }
  ::setenv("LITHOSCAN_HUGE_PAGES", "0", 1);
  Fixture f;
  const bool started = f.daemon.start();
  ::unsetenv("LITHOSCAN_HUGE_PAGES");
  ASSERT_TRUE(started) << f.daemon.log();
  EXPECT_EQ(environment(f.daemon.pid()).find("GLIBC_TUNABLES"), std::string::npos);
}

TEST(DaemonApi, ServesHealthAndListsDevicesWithTheirProperties) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  int status = 0;
  auto health = test::get_json(c, "/healthz", &status);
  EXPECT_EQ(status, 200);
  EXPECT_EQ(health["status"], "ok");
  auto devices = test::get_json(c, "/api/v1/devices", &status);
  ASSERT_EQ(status, 200);
  ASSERT_EQ(devices["devices"].size(), 7u);
  for (const auto& d : devices["devices"]) {  // health and the back end's counters, as in /metrics
    ASSERT_TRUE(d["counters"].is_object()) << d["name"];
    EXPECT_EQ(d["counters"]["errors"], d["errors"]) << d["name"];
  }
  auto laser = test::get_json(c, "/api/v1/devices/laser/properties/wavelength_nm", &status);
  ASSERT_EQ(status, 200) << laser;
  EXPECT_EQ(laser["unit"], "nm");
  EXPECT_EQ(laser["allowed"].size(), 8u);
  auto missing = test::get_json(c, "/api/v1/devices/nosuch", &status);
  EXPECT_EQ(status, 404);
  EXPECT_EQ(missing["error"]["code"], "not_found");
}

TEST(DaemonApi, SetsAValidPropertyAndRefusesAnInvalidOneWithTheAllowedValues) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  auto ok = c.Put("/api/v1/devices/laser/properties/wavelength_nm", R"({"value": 561})", "application/json");
  ASSERT_TRUE(ok);
  EXPECT_EQ(ok->status, 200) << ok->body;
  EXPECT_EQ(json::parse(ok->body)["value"], 561);
  auto bad = c.Put("/api/v1/devices/laser/properties/wavelength_nm", R"({"value": 500})", "application/json");
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 400);
  auto e = json::parse(bad->body)["error"];
  EXPECT_EQ(e["code"], "invalid_argument");
  EXPECT_NE(e["message"].get<std::string>().find("488"), std::string::npos) << e;
  EXPECT_NE(std::find(e["allowed"].begin(), e["allowed"].end(), json(488)), e["allowed"].end()) << e;
  EXPECT_EQ(test::get_json(c, "/api/v1/devices/laser/properties/wavelength_nm")["value"], 561);  // nothing written
  auto range = c.Put("/api/v1/devices/laser/properties/power_pct", R"({"value": 150.0})", "application/json");
  ASSERT_TRUE(range);
  EXPECT_EQ(range->status, 400);
  EXPECT_EQ(json::parse(range->body)["error"]["upper"], 100.0) << range->body;
}

TEST(DaemonApi, RunsASubmittedPlanToDoneWithEveryFieldAndCheckedSummaryResults) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  json answer;
  const std::string id = test::submit(c, test::plan_json(12, 64), &answer);
  ASSERT_FALSE(id.empty()) << answer;
  auto events = test::read_stream(c, id);  // ends when the run is final
  auto run = test::get_json(c, "/api/v1/runs/" + id);
  ASSERT_EQ(run["state"], "done") << run << f.daemon.log();
  for (const char* key : {"id", "state", "slices_stored", "slices_planned", "progress", "counters", "timings", "created", "started", "ended"}) {
    EXPECT_TRUE(run.contains(key)) << key;
  }
  EXPECT_EQ(run["slices_stored"], 12);
  EXPECT_DOUBLE_EQ(run["progress"]["fraction"].get<double>(), 1.0);
  EXPECT_EQ(run["counters"]["frames_dropped"], 0);
  EXPECT_GT(run["timings"]["wall_s"].get<double>(), 0.0);

  // The stream: state queued, running, start, descriptor, 12 events in slice order, results, stop, done.
  std::vector<std::string> kinds;
  std::vector<int> slices;
  std::uint64_t last = 0;
  for (const auto& e : events) {
    EXPECT_EQ(e.id, last + 1);  // ids count without gaps
    last = e.id;
    kinds.push_back(e.event);
    if (e.event == "event") slices.push_back(e.data["doc"]["data"]["slice"].get<int>());
  }
  ASSERT_FALSE(kinds.empty());
  EXPECT_EQ(kinds.front(), "state");
  EXPECT_EQ(events.back().data["doc"]["state"], "done");
  EXPECT_EQ(slices, (std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11}));
  EXPECT_EQ(std::count(kinds.begin(), kinds.end(), "result"), 2);  // summary on each channel
  EXPECT_EQ(std::count(kinds.begin(), kinds.end(), "stop"), 1);

  // Journal: every slice once.
  auto journal = test::get_json(c, "/api/v1/runs/" + id + "/journal");
  ASSERT_EQ(journal["slices"].size(), 12u);
  for (int k = 0; k < 12; ++k) EXPECT_EQ(journal["slices"][k]["slice"], k);

  // The summary against the stored stack, read back with the TIFF reader.
  const auto folder = f.daemon.storage() / "runs" / id;
  auto stack = formats::read_tiff_channel(folder / "stack.ome.tif", 0);
  ASSERT_TRUE(stack) << stack.error().describe();
  ASSERT_EQ(stack->depth(), 12u);
  auto summary = json::parse(test::slurp_file(folder / "results/summary/summary-fluorescence.json"));
  ASSERT_EQ(summary["slices"].size(), 12u);
  Frame mip = Frame::allocate(stack->width(), stack->height(), stack->pixel_type());
  for (std::size_t z = 0; z < stack->depth(); ++z) {
    const auto px = stack->slice(z).pixels8();
    double sum = 0;
    std::uint8_t hi = 0;
    auto out = mip.mutable_pixels8();
    for (std::size_t i = 0; i < px.size(); ++i) {
      sum += px[i];
      hi = std::max(hi, px[i]);
      out[i] = std::max(out[i], px[i]);
    }
    EXPECT_NEAR(summary["slices"][z]["mean"].get<double>(), sum / static_cast<double>(px.size()), 1e-9) << z;
    EXPECT_EQ(summary["slices"][z]["max"].get<double>(), hi) << z;
  }
  auto png = formats::frame_to_png(mip);
  ASSERT_TRUE(png);
  EXPECT_EQ(test::slurp_file(folder / "results/summary/mip-fluorescence.png"), *png);

  // Downloads give the bytes on disk.
  auto file = c.Get(("/api/v1/runs/" + id + "/files/results/summary/mip-fluorescence.png").c_str());
  ASSERT_TRUE(file);
  EXPECT_EQ(file->status, 200);
  EXPECT_EQ(file->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(file->body, *png);
  auto listing = test::get_json(c, "/api/v1/runs/" + id + "/files");
  std::set<std::string> names;
  for (const auto& e : listing["files"]) names.insert(e["path"].get<std::string>());
  for (const char* n : {"stack.ome.tif", "run.json", "events.jsonl", "truth.json", "results/summary/summary-reflection.json"}) {
    EXPECT_TRUE(names.count(n)) << n;
  }
}

TEST(DaemonApi, ReconstructsThePoreModelAsTheSlicesArriveAndScoresItAgainstTheTruth) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  json answer;
  const std::string id = test::submit(c, test::plan_json(24, 128, {"fluorescence"}, {"reconstruct"}), &answer);
  ASSERT_FALSE(id.empty()) << answer;
  auto events = test::read_stream(c, id);
  auto run = test::get_json(c, "/api/v1/runs/" + id);
  ASSERT_EQ(run["state"], "done") << run << f.daemon.log();
  int results = 0;
  for (const auto& e : events) {
    if (e.event == "result" && e.data.dump().find("reconstruct") != std::string::npos) ++results;
  }
  EXPECT_EQ(results, 1);

  const auto folder = f.dir / "storage/runs" / id / "results/reconstruct";
  auto mesh = formats::read_ply(folder / "mesh.ply");
  ASSERT_TRUE(mesh) << mesh.error().message;
  EXPECT_GT(mesh->faces.size(), 100u);
  auto report = json::parse(test::slurp_file(folder / "report.json"));
  EXPECT_EQ(report["stack"]["slices"], 24);
  // The simulator's truth.json in the run folder was found and the model measured against it.
  ASSERT_TRUE(report.contains("metrics")) << report.dump().substr(0, 400);
  EXPECT_GT(report["metrics"]["RA"].get<double>(), 0.8);
  EXPECT_GT(report["metrics"]["MC"].get<double>(), 0.6);  // 24 slices of 128 px: pores cut by the stack's faces

  // Live and offline share one code path: the stored stack reconstructed by the CLI gives the same model.
  const auto run_dir = f.dir / "storage/runs" / id;
  const auto offline = f.dir / "offline";
  auto r = test::run(test::cli_path().string() + " reconstruct " + (run_dir / "stack.ome.tif").string() + " --truth " +
                     (run_dir / "truth.json").string() + " --quiet --out " + offline.string());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  auto again = json::parse(test::slurp_file(offline / "report.json"));
  EXPECT_EQ(again["counts"]["faces"], report["counts"]["faces"]);
  EXPECT_EQ(again["counts"]["vertices"], report["counts"]["vertices"]);
  EXPECT_NEAR(again["metrics"]["RA"].get<double>(), report["metrics"]["RA"].get<double>(), 1e-9);
  EXPECT_NEAR(again["metrics"]["MC"].get<double>(), report["metrics"]["MC"].get<double>(), 1e-9);
  auto png = c.Get(("/api/v1/runs/" + id + "/files/results/reconstruct/preview.png").c_str());
  ASSERT_TRUE(png);
  EXPECT_EQ(png->status, 200);
}

TEST(DaemonApi, TheEventStreamResumesAfterTheLastEventIdItWasGiven) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  const std::string id = test::submit(c, test::plan_json(8, 32, {"fluorescence"}));
  ASSERT_FALSE(id.empty());
  // Drop the connection after the third slice event, then continue from the last id seen.
  int seen_events = 0;
  auto first = test::read_stream(c, id, 0, [&](const test::Sse& e) { return e.event == "event" && ++seen_events == 3; });
  ASSERT_FALSE(first.empty());
  auto rest = test::read_stream(c, id, first.back().id);
  ASSERT_FALSE(rest.empty());
  EXPECT_EQ(rest.front().id, first.back().id + 1);
  auto all = test::read_stream(c, id);
  ASSERT_EQ(first.size() + rest.size(), all.size());
  for (std::size_t i = 0; i < all.size(); ++i) {
    const auto& joined = i < first.size() ? first[i] : rest[i - first.size()];
    EXPECT_EQ(joined.id, all[i].id);
    EXPECT_EQ(joined.data, all[i].data);
  }
  int status = 0;
  test::get_json(c, "/api/v1/runs/" + id + "/events?from=abc", &status);
  EXPECT_EQ(status, 400);
}

TEST(DaemonApi, PausesBetweenSlicesResumesAndAbortsKeepingTheStoredSlices) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  // time_scale 1: 64 lines at 400 Hz = 0.16 s a slice. (Few slices: the simulator's ground-truth export
  // at the start of a run costs time in proportion to the stack's depth.)
  const std::string id = test::submit(c, test::plan_json(60, 64, {"fluorescence"}, {"summary"}, 1.0));
  ASSERT_FALSE(id.empty());
  test::wait_run(c, id, [](const json& r) { return r["slices_stored"].get<int>() >= 2; });
  int status = 0;
  auto paused = test::post_json(c, "/api/v1/runs/" + id + "/pause", "", &status);
  ASSERT_EQ(status, 200) << paused;
  EXPECT_EQ(paused["state"], "paused");
  // Within a slice time the slice in progress is stored; after that, nothing moves.
  std::this_thread::sleep_for(std::chrono::milliseconds(1000));
  const int held = test::get_json(c, "/api/v1/runs/" + id)["slices_stored"].get<int>();
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + id)["slices_stored"].get<int>(), held);
  // Property writes are refused while a run holds the devices.
  auto busy = c.Put("/api/v1/devices/laser/properties/power_pct", R"({"value": 30.0})", "application/json");
  ASSERT_TRUE(busy);
  EXPECT_EQ(busy->status, 409) << busy->body;
  auto resumed = test::post_json(c, "/api/v1/runs/" + id + "/resume", "{}", &status);
  EXPECT_EQ(status, 200);
  EXPECT_EQ(resumed["state"], "running");
  test::wait_run(c, id, [&](const json& r) { return r["slices_stored"].get<int>() >= held + 2; });
  auto aborted = test::post_json(c, "/api/v1/runs/" + id + "/abort", "", &status);
  EXPECT_EQ(status, 200);
  auto run = test::wait_run(c, id, test::is_final);
  EXPECT_EQ(run["state"], "aborted") << run;
  EXPECT_EQ(run["reason"]["code"], "aborted");
  const int stored = run["slices_stored"].get<int>();
  EXPECT_GT(stored, held);
  EXPECT_LT(stored, 60);
  auto info = formats::probe_tiff(f.daemon.storage() / "runs" / id / "stack.ome.tif");
  ASSERT_TRUE(info);
  EXPECT_EQ(static_cast<int>(info->slices), stored);
  test::post_json(c, "/api/v1/runs/" + id + "/abort", "", &status);
  EXPECT_EQ(status, 409);  // already ended
}

TEST(DaemonApi, RunsExecuteOneAtATimeInSubmissionOrderAndQueuedOnesCanBeAborted) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  const std::string a = test::submit(c, test::plan_json(10, 32, {"fluorescence"}, {}, 0.3));
  const std::string b = test::submit(c, test::plan_json(5, 32, {"fluorescence"}));
  const std::string x = test::submit(c, test::plan_json(5, 32, {"fluorescence"}));
  ASSERT_FALSE(a.empty() || b.empty() || x.empty());
  int status = 0;
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + b)["state"], "queued");
  auto ax = test::post_json(c, "/api/v1/runs/" + x + "/abort", "", &status);
  EXPECT_EQ(status, 200);
  EXPECT_EQ(ax["state"], "aborted");
  auto rb = test::wait_run(c, b, test::is_final);
  auto ra = test::get_json(c, "/api/v1/runs/" + a);
  EXPECT_EQ(ra["state"], "done");
  EXPECT_EQ(rb["state"], "done");
  EXPECT_LE(ra["ended"].get<std::string>(), rb["started"].get<std::string>());
  auto list = test::get_json(c, "/api/v1/runs");
  ASSERT_EQ(list["runs"].size(), 3u);
  EXPECT_EQ(list["runs"][0]["id"], a);
  EXPECT_EQ(list["runs"][1]["id"], b);
  EXPECT_EQ(test::get_json(c, "/api/v1/runs?state=aborted")["runs"].size(), 1u);
}

TEST(DaemonApi, LiveViewIsThePngOfTheNewestSliceAndMetricsCountRunsAndLatencies) {
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  auto none = c.Get("/api/v1/live.png");
  ASSERT_TRUE(none);
  EXPECT_EQ(none->status, 404);
  const std::string id = test::submit(c, test::plan_json(4, 48));
  auto run = test::wait_run(c, id, test::is_final);
  ASSERT_EQ(run["state"], "done");
  auto live = c.Get("/api/v1/live.png?channel=reflection");
  ASSERT_TRUE(live);
  ASSERT_EQ(live->status, 200);
  EXPECT_EQ(live->body.substr(1, 3), "PNG");
  auto stack = formats::read_tiff_channel(f.daemon.storage() / "runs" / id / "stack.ome.tif", 1);
  ASSERT_TRUE(stack);
  EXPECT_EQ(live->body, *formats::frame_to_png(stack->slice(3), formats::kPngFast));  // the last slice stored
  auto wrong = c.Get("/api/v1/live.png?channel=sepia");
  ASSERT_TRUE(wrong);
  EXPECT_EQ(wrong->status, 400);
  auto metrics = c.Get("/metrics");
  ASSERT_TRUE(metrics);
  for (const char* s : {"lithoscan_runs{state=\"done\"} 1", "lithoscan_slices_stored_total 4", "lithoscan_frames_dropped_total 0",
                        "lithoscan_queue_high_water{queue=\"acquisition\"}", "lithoscan_queue_depth{queue=\"processing\"} 0",
                        "lithoscan_device_errors_total{device=\"scanner\"", "lithoscan_http_request_duration_seconds_bucket{route=\"run\""}) {
    EXPECT_NE(metrics->body.find(s), std::string::npos) << s << "\n" << metrics->body;
  }
}

TEST(DaemonApi, TheOpenApiFileDocumentsExactlyTheRoutesTheServerAnswers) {
  const auto doc = YAML::LoadFile((test::source_dir() / "docs/openapi.yaml").string());
  std::set<std::pair<std::string, std::string>> documented, served;
  for (const auto& path : doc["paths"]) {
    for (const auto& op : path.second) {
      std::string method = op.first.as<std::string>();
      std::transform(method.begin(), method.end(), method.begin(), ::toupper);
      if (method == "GET" || method == "POST" || method == "PUT" || method == "DELETE") documented.insert({method, path.first.as<std::string>()});
    }
  }
  for (const auto& r : daemon::ApiServer::routes()) served.insert({r.method, r.path});
  EXPECT_EQ(documented, served);

  // And the running server answers each documented route (never "no such route").
  Fixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  const std::string id = test::submit(c, test::plan_json(2, 32, {"fluorescence"}));
  test::wait_run(c, id, test::is_final);
  for (const auto& [method, templ] : documented) {
    std::string path = templ;
    auto fill = [&](const std::string& key, const std::string& value) {
      if (auto p = path.find(key); p != std::string::npos) path.replace(p, key.size(), value);
    };
    fill("{id}", id);
    fill("{device}", "laser");
    fill("{property}", "power_pct");
    fill("{path}", "run.json");
    if (path == "/api/v1/live/events") {
      // An endless stream: its first message (the live state) is enough.
      std::string first;
      c.Get(path.c_str(), [&](const char* data, std::size_t n) {
        first.append(data, n);
        return first.find("event: live") == std::string::npos;
      });
      EXPECT_NE(first.find("event: live"), std::string::npos) << first;
      continue;
    }
    httplib::Result r = method == "GET" ? (path.ends_with("/events") ? c.Get((path + "?from=1000000").c_str()) : c.Get(path.c_str()))
                        : method == "PUT" ? c.Put(path.c_str(), R"({"value": 25.0})", "application/json")
                                          : c.Post(path.c_str(), "", "application/json");
    ASSERT_TRUE(r) << method << " " << path;
    auto body = json::parse(r->body, nullptr, false);
    const bool no_route = body.is_object() && body.contains("error") && body["error"].value("code", "") == "no_route";
    EXPECT_FALSE(no_route) << method << " " << path;
  }
  int status = 0;
  auto unknown = test::get_json(c, "/api/v1/nothing-here", &status);
  EXPECT_EQ(status, 404);
  EXPECT_EQ(unknown["error"]["code"], "no_route");
}
