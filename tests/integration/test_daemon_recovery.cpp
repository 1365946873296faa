// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand when things go wrong: kill -9 mid-run and restart (every slice once, the run completes,
// processing rebuilt from the stored slices), SIGTERM (the slice in progress stored, the run marked
// interrupted, resumed at the next start), plans that say resume: false, and device faults from the
// simulator's fault injection (retried with back-off, then failed with the reason; the queue goes on
// or holds, as the profile says).
#include <set>

#include "daemon_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

// Every slice of the stack once, in order, at its planned z; the journal agrees.
void expect_complete_stack(httplib::Client& c, const std::filesystem::path& storage, const std::string& id, int slices) {
  auto info = formats::probe_tiff(storage / "runs" / id / "stack.ome.tif");
  ASSERT_TRUE(info) << info.error().describe();
  EXPECT_EQ(static_cast<int>(info->slices), slices);
  ASSERT_TRUE(info->ome);
  std::vector<double> z;
  for (const auto& p : info->ome->planes) {
    if (p.the_c == 0) z.push_back(p.position_z_um);
  }
  ASSERT_EQ(static_cast<int>(z.size()), slices);
  for (int k = 0; k < slices; ++k) EXPECT_DOUBLE_EQ(z[static_cast<std::size_t>(k)], k * 1.0) << k;
  auto journal = test::get_json(c, "/api/v1/runs/" + id + "/journal");
  ASSERT_EQ(static_cast<int>(journal["slices"].size()), slices);
  std::set<int> seen;
  for (const auto& r : journal["slices"]) EXPECT_TRUE(seen.insert(r["slice"].get<int>()).second);
  EXPECT_EQ(*seen.begin(), 0);
  EXPECT_EQ(*seen.rbegin(), slices - 1);
}

// The summary's per-slice means against the stack read back from disk.
void expect_summary_matches_stack(const std::filesystem::path& folder, int slices) {
  auto summary = json::parse(test::slurp_file(folder / "results/summary/summary-fluorescence.json"), nullptr, false);
  ASSERT_TRUE(summary.is_object());
  ASSERT_EQ(static_cast<int>(summary["slices"].size()), slices);
  auto stack = formats::read_tiff_channel(folder / "stack.ome.tif", 0);
  ASSERT_TRUE(stack);
  for (int k = 0; k < slices; ++k) {
    const auto px = stack->slice(static_cast<std::size_t>(k)).pixels8();
    double sum = 0;
    for (auto v : px) sum += v;
    EXPECT_EQ(summary["slices"][k]["index"], k);
    EXPECT_NEAR(summary["slices"][k]["mean"].get<double>(), sum / static_cast<double>(px.size()), 1e-9) << k;
  }
}

}  // namespace

TEST(DaemonRecovery, KillMinus9MidRunThenRestartResumesFromTheNextSliceAndBuildsTheResult) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  const int slices = 60;
  std::string id;
  {
    test::Daemon daemon(dir / "storage", profile);
    ASSERT_TRUE(daemon.start()) << daemon.log();
    auto c = daemon.client();
    // 64 lines at 400 Hz x time_scale 0.25 = 40 ms a slice: the kill lands mid-run.
    id = test::submit(c, test::plan_json(slices, 64, {"fluorescence", "reflection"}, {"summary", "reconstruct"}, 0.25));
    ASSERT_FALSE(id.empty());
    auto r = test::wait_run(c, id, [](const json& x) { return x["slices_stored"].get<int>() >= 10; });
    ASSERT_LT(r["slices_stored"].get<int>(), slices);
    daemon.kill9();
  }
  test::Daemon again(dir / "storage", profile);
  ASSERT_TRUE(again.start()) << again.log();
  auto c = again.client();
  auto run = test::wait_run(c, id, test::is_final);
  ASSERT_EQ(run["state"], "done") << run << again.log();
  EXPECT_EQ(run["slices_stored"], slices);
  EXPECT_EQ(run["resumes"], 1);
  EXPECT_GT(run["counters"]["first_slice"].get<int>(), 0);  // it did not start over
  expect_complete_stack(c, again.storage(), id, slices);
  expect_summary_matches_stack(again.storage() / "runs" / id, slices);
  EXPECT_NE(again.log().find("processing re-fed"), std::string::npos);
  // The model was built from every slice, the ones stored before the crash included: it is the model
  // that the offline command makes of the whole stored stack.
  const auto run_dir = again.storage() / "runs" / id;
  auto live = json::parse(test::slurp_file(run_dir / "results/reconstruct/report.json"));
  EXPECT_EQ(live["stack"]["slices"], slices);
  EXPECT_GT(live["counts"]["faces"].get<int>(), 0);
  auto r = test::run(test::cli_path().string() + " reconstruct " + (run_dir / "stack.ome.tif").string() + " --quiet --out " +
                     (dir / "offline").string());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  auto offline = json::parse(test::slurp_file(dir / "offline/report.json"));
  EXPECT_EQ(live["counts"]["faces"], offline["counts"]["faces"]);
  EXPECT_EQ(live["counts"]["vertices"], offline["counts"]["vertices"]);
  // The event stream holds every slice event exactly once across both daemon lives.
  auto events = test::read_stream(c, id);
  std::multiset<int> slice_events;
  for (const auto& e : events) {
    if (e.event == "event") slice_events.insert(e.data["doc"]["data"]["slice"].get<int>());
  }
  EXPECT_EQ(static_cast<int>(slice_events.size()), slices);
  for (int k = 0; k < slices; ++k) EXPECT_EQ(slice_events.count(k), 1u) << k;
}

TEST(DaemonRecovery, APlanThatSaysNoResumeIsMarkedInterruptedAfterACrash) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  std::string id;
  {
    test::Daemon daemon(dir / "storage", profile);
    ASSERT_TRUE(daemon.start()) << daemon.log();
    auto c = daemon.client();
    json plan = test::plan_json(60, 64, {"fluorescence"}, {}, 0.25);
    plan["resume"] = false;
    id = test::submit(c, plan);
    test::wait_run(c, id, [](const json& x) { return x["slices_stored"].get<int>() >= 3; });
    daemon.kill9();
  }
  test::Daemon again(dir / "storage", profile);
  ASSERT_TRUE(again.start()) << again.log();
  auto c = again.client();
  auto run = test::get_json(c, "/api/v1/runs/" + id);
  EXPECT_EQ(run["state"], "interrupted") << run;
  EXPECT_EQ(run["reason"]["code"], "interrupted");
  EXPECT_NE(run["reason"]["message"].get<std::string>().find("resume: false"), std::string::npos);
  const int stored = run["slices_stored"].get<int>();
  auto info = formats::probe_tiff(again.storage() / "runs" / id / "stack.ome.tif");
  ASSERT_TRUE(info);
  EXPECT_GE(static_cast<int>(info->slices), stored);  // every journalled slice is in the stack
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + id)["state"], "interrupted");  // and it stays so
}

TEST(DaemonRecovery, SigtermStoresTheSliceInProgressMarksTheRunInterruptedAndTheNextStartFinishesIt) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  const int slices = 40;
  std::string id;
  {
    test::Daemon daemon(dir / "storage", profile);
    ASSERT_TRUE(daemon.start()) << daemon.log();
    auto c = daemon.client();
    id = test::submit(c, test::plan_json(slices, 64, {"fluorescence"}, {"summary"}, 0.5));
    test::wait_run(c, id, [](const json& x) { return x["slices_stored"].get<int>() >= 4; });
    EXPECT_EQ(daemon.terminate(), 0);
    EXPECT_NE(daemon.log().find("SIGTERM received"), std::string::npos);
  }
  {
    // The store says interrupted with the reason; the stack holds exactly the journalled slices.
    auto info = formats::probe_tiff(dir / "storage" / "runs" / id / "stack.ome.tif");
    ASSERT_TRUE(info);
    auto run_json = json::parse(test::slurp_file(dir / "storage" / "runs" / id / "run.json"));
    EXPECT_EQ(run_json["state"], "interrupted");
    EXPECT_EQ(static_cast<int>(info->slices), run_json["counters"]["slices_stored"].get<int>());
    EXPECT_EQ(run_json["counters"]["slices_acquired"], run_json["counters"]["slices_stored"]);  // nothing acquired was lost
  }
  test::Daemon again(dir / "storage", profile);
  ASSERT_TRUE(again.start()) << again.log();
  auto c = again.client();
  auto run = test::wait_run(c, id, test::is_final);
  ASSERT_EQ(run["state"], "done") << run;
  expect_complete_stack(c, again.storage(), id, slices);
  expect_summary_matches_stack(again.storage() / "runs" / id, slices);
  auto events = test::read_stream(c, id);
  bool saw_interrupted = false;
  for (const auto& e : events) saw_interrupted |= e.event == "state" && e.data["doc"]["state"] == "interrupted";
  EXPECT_TRUE(saw_interrupted);
}

TEST(DaemonFaults, ATransientScanTimeoutIsRetriedAndTheRunCompletes) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path(), "scan_timeout_at_slice: 3, scan_timeout_repeats: 1",
                                           "{retry: {attempts: 3, backoff_ms: 20, backoff_factor: 2}}", 300);
  test::Daemon daemon(dir / "storage", profile);
  ASSERT_TRUE(daemon.start()) << daemon.log();
  auto c = daemon.client();
  const std::string id = test::submit(c, test::plan_json(8, 32, {"fluorescence"}));
  auto run = test::wait_run(c, id, test::is_final);
  EXPECT_EQ(run["state"], "done") << run;
  EXPECT_EQ(run["counters"]["retries"], 1);
  EXPECT_EQ(run["slices_stored"], 8);
  auto metrics = c.Get("/metrics");
  EXPECT_NE(metrics->body.find("lithoscan_slice_retries_total 1"), std::string::npos);
  EXPECT_NE(metrics->body.find("lithoscan_device_errors_total{device=\"scanner\",role=\"scan_head\"} 1"), std::string::npos)
      << metrics->body;
  // The back end's own counters are there too.
  EXPECT_NE(metrics->body.find("lithoscan_device_counter{device=\"scanner\",counter=\"errors\"} 1"), std::string::npos)
      << metrics->body;
}

TEST(DaemonFaults, AStuckFocusFailsTheRunWithATimeoutNamingTheFocusAfterTheRetries) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path(), "stuck_focus_at_move: 2", "{retry: {attempts: 2, backoff_ms: 10}}", 5000, 300);
  test::Daemon daemon(dir / "storage", profile);
  ASSERT_TRUE(daemon.start()) << daemon.log();
  auto c = daemon.client();
  const std::string id = test::submit(c, test::plan_json(6, 32, {"fluorescence"}));
  auto run = test::wait_run(c, id, test::is_final);
  EXPECT_EQ(run["state"], "failed") << run << daemon.log();
  EXPECT_EQ(run["reason"]["code"], "timeout");
  EXPECT_NE(run["reason"]["message"].get<std::string>().find("focus"), std::string::npos) << run;
  EXPECT_EQ(run["counters"]["retries"], 1);
}

TEST(DaemonFaults, ADisconnectFailsTheRunWithTheReasonAfterTheRetriesAndTheQueueGoesOn) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path(), "disconnect_at_slice: 3", "{retry: {attempts: 3, backoff_ms: 20}}");
  test::Daemon daemon(dir / "storage", profile);
  ASSERT_TRUE(daemon.start()) << daemon.log();
  auto c = daemon.client();
  const std::string a = test::submit(c, test::plan_json(10, 32, {"fluorescence"}));
  const std::string b = test::submit(c, test::plan_json(3, 32, {"fluorescence"}));  // slices 0..2 never reach the fault
  auto ra = test::wait_run(c, a, test::is_final);
  EXPECT_EQ(ra["state"], "failed");
  EXPECT_EQ(ra["reason"]["code"], "disconnected");
  EXPECT_NE(ra["reason"]["message"].get<std::string>().find("slice 3"), std::string::npos) << ra;
  EXPECT_NE(ra["reason"]["message"].get<std::string>().find("after 3 attempts"), std::string::npos) << ra;
  EXPECT_EQ(ra["slices_stored"], 3);
  auto rb = test::wait_run(c, b, test::is_final);
  EXPECT_EQ(rb["state"], "done") << rb << daemon.log();  // the instrument was reopened for it
}

TEST(DaemonFaults, StopOnFailureHoldsTheQueueUntilReleased) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path(), "corrupt_frame_at_slice: 2", "{stop_on_failure: true}");
  test::Daemon daemon(dir / "storage", profile);
  ASSERT_TRUE(daemon.start()) << daemon.log();
  auto c = daemon.client();
  const std::string a = test::submit(c, test::plan_json(6, 32, {"fluorescence"}));
  const std::string b = test::submit(c, test::plan_json(2, 32, {"fluorescence"}));
  auto ra = test::wait_run(c, a, test::is_final);
  EXPECT_EQ(ra["state"], "failed");
  EXPECT_EQ(ra["reason"]["code"], "corrupted_data");
  EXPECT_NE(ra["reason"]["message"].get<std::string>().find("slice 2"), std::string::npos) << ra;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(test::get_json(c, "/api/v1/runs/" + b)["state"], "queued");
  auto q = test::get_json(c, "/api/v1/queue");
  EXPECT_EQ(q["held"], true);
  int status = 0;
  test::post_json(c, "/api/v1/queue/resume", "", &status);
  EXPECT_EQ(status, 200);
  EXPECT_EQ(test::wait_run(c, b, test::is_final)["state"], "done");
}

// SIGTERM while a resumed run feeds its stored slices to processing again (issue 19): the re-feed
// gives up at once and the daemon exits within systemd's stop timeout, the run left resumable.
// The second session's processing is slowed to 150 ms a slice (the daemon's rehearsal delay) behind a
// queue of 4, so the re-feed of about 30 stored slices would block for 4 s or more.
TEST(DaemonRecovery, SigtermDuringTheReFeedOfAResumedRunStopsWithoutFeedingEveryStoredSlice) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  const auto config = dir / "lithoscand.yaml";
  test::write_text(config, "processing: {queue_capacity: 4, delay_ms: 150}\n");
  const int slices = 60;
  std::string id;
  {
    test::Daemon daemon(dir / "storage", profile);
    ASSERT_TRUE(daemon.start()) << daemon.log();
    auto c = daemon.client();
    id = test::submit(c, test::plan_json(slices, 32, {"fluorescence"}, {"summary"}, 0.3));
    test::wait_run(c, id, [](const json& x) { return x["slices_stored"].get<int>() >= 30; });
    daemon.kill9();
  }
  test::Daemon again(dir / "storage", profile, {"--config", config.string()});
  ASSERT_TRUE(again.start()) << again.log();
  auto c = again.client();
  test::wait_run(c, id, [](const json& x) { return x["state"] == "running"; });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // into the re-feed
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(again.terminate(), 0) << again.log();
  const double stop_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(stop_s, 3.0) << "the stop waited for the re-feed\n" << again.log();
  EXPECT_EQ(again.log().find("processing re-fed with the"), std::string::npos) << again.log();
  auto run_json = json::parse(test::slurp_file(dir / "storage" / "runs" / id / "run.json"));
  EXPECT_EQ(run_json["state"], "interrupted") << run_json;
  EXPECT_LT(run_json["counters"]["slices_stored"].get<int>(), slices);
  // Resumable: the next start finishes it.
  test::Daemon third(dir / "storage", profile);
  ASSERT_TRUE(third.start()) << third.log();
  auto c3 = third.client();
  auto run = test::wait_run(c3, id, test::is_final, std::chrono::seconds(60));
  EXPECT_EQ(run["state"], "done") << run;
  EXPECT_EQ(run["slices_stored"], slices);
}
