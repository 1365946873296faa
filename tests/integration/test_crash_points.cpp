// SPDX-License-Identifier: GPL-3.0-or-later
// Named crash points (core/crash_point.hpp) under kill -9: 20 fixed seeds, each arming one moment in the
// slice write, the fdatasyncs, the journal commit, the processing finish or the result write. A real
// lithoscand on the simulator runs a small z-stack with `processing: [reconstruct]` and dies there
// (SIGKILL from the point itself); the next start must resume the run to `done` with every slice once
// (the OME-TIFF read back against an uncrashed reference run, the journal and the event stream) and a
// model equal to the one `lithoscan reconstruct` makes offline of the stored stack. A failing seed is
// replayed with LITHOSCAN_CRASH_SEED=N LITHOSCAN_CRASH_MAX=12 (see the printed line).
#include <signal.h>
#include <stdlib.h>

#include <array>
#include <fstream>
#include <map>
#include <set>

#include "daemon_support.hpp"
#include "lithoscan/core/crash_point.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

constexpr int kCrashSlices = 12;
constexpr int kCrashFormat = 64;
// The seeds: fixed, so every run of the test tries the same 20 moments (four at each point, chosen so).
constexpr std::array<std::uint64_t, 20> kCrashSeeds{1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 13, 15, 16, 17, 19, 20, 22, 26, 27, 38};

// One slice a group (engine.max_group: 1): each slice then has its own write, its two fdatasyncs and its
// journal commit, so a seed's hit count names the same slice every time (with group commit, how many
// slices share a group depends on timing).
std::vector<std::string> crash_daemon_args(const std::filesystem::path& dir) {
  const auto config = dir / "lithoscand-crash.yaml";
  test::write_text(config, "engine: {max_group: 1}\n");
  return {"--config", config.string()};
}

json crash_plan() { return test::plan_json(kCrashSlices, kCrashFormat, {"fluorescence"}, {"reconstruct"}, 0.0); }

// The process has exited (a zombie not yet reaped, or gone).
bool crash_process_gone(pid_t pid) {
  std::ifstream stat("/proc/" + std::to_string(pid) + "/stat");
  std::string line;
  if (!std::getline(stat, line)) return true;
  const auto close = line.rfind(')');
  return close == std::string::npos || line.size() < close + 3 || line[close + 2] == 'Z' || line[close + 2] == 'X';
}

struct CrashStack {
  std::vector<std::vector<std::uint8_t>> slices;
  std::vector<double> z;
};

CrashStack crash_read_stack(const std::filesystem::path& file) {
  CrashStack out;
  auto info = formats::probe_tiff(file);
  EXPECT_TRUE(info) << (info ? "" : info.error().describe());
  if (!info || !info->ome) return out;
  for (const auto& p : info->ome->planes) {
    if (p.the_c == 0) out.z.push_back(p.position_z_um);
  }
  auto stack = formats::read_tiff_channel(file, 0);
  EXPECT_TRUE(stack) << (stack ? "" : stack.error().describe());
  if (!stack) return out;
  for (std::size_t k = 0; k < stack->depth(); ++k) {
    const auto px = stack->slice(k).pixels8();
    out.slices.emplace_back(px.begin(), px.end());
  }
  return out;
}

json crash_report(const std::filesystem::path& dir) {
  return json::parse(test::slurp_file(dir / "report.json"), nullptr, false);
}

// What makes two models the same: the mesh counts, the porosity and the files made.
void expect_same_model(const std::filesystem::path& live_dir, const std::filesystem::path& offline_dir, const std::string& what) {
  auto live = crash_report(live_dir), offline = crash_report(offline_dir);
  ASSERT_TRUE(live.is_object()) << what;
  ASSERT_TRUE(offline.is_object()) << what;
  EXPECT_EQ(live["stack"]["slices"], kCrashSlices) << what;
  EXPECT_GT(live["counts"]["faces"].get<int>(), 0) << what;
  EXPECT_EQ(live["counts"]["faces"], offline["counts"]["faces"]) << what;
  EXPECT_EQ(live["counts"]["vertices"], offline["counts"]["vertices"]) << what;
  EXPECT_EQ(live["segmentation"]["porosity"], offline["segmentation"]["porosity"]) << what;
  EXPECT_EQ(live["files"], offline["files"]) << what;
  // (The mesh files' bytes are not compared: the live model is built as the slices stream in, and its
  // floating-point vertex positions differ from the offline build's in their last bits.)
}

}  // namespace

TEST(CrashPoints, TheSeedsCoverEveryPointAndArmTheSameMomentEveryTime) {
  std::map<crash::Point, int> seen;
  for (const auto seed : kCrashSeeds) {
    const auto a = crash::from_seed(seed, kCrashSlices), b = crash::from_seed(seed, kCrashSlices);
    EXPECT_EQ(a.point, b.point);
    EXPECT_EQ(a.count, b.count);
    EXPECT_GE(a.count, 1u);
    EXPECT_LE(a.count, static_cast<std::uint32_t>(kCrashSlices));
    ++seen[a.point];
  }
  for (std::size_t p = 0; p < crash::kPointCount; ++p) {
    EXPECT_EQ(seen[static_cast<crash::Point>(p)], 4) << crash::name(static_cast<crash::Point>(p));
  }
  EXPECT_EQ(crash::parse("journal_commit"), crash::Point::journal_commit);
  EXPECT_FALSE(crash::parse("journal"));
}

TEST(CrashPoints, ABadCrashVariableIsRefusedNamingIt) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  ::setenv("LITHOSCAN_CRASH", "no_such_point:2", 1);
  test::Daemon d(dir / "storage", profile);
  EXPECT_FALSE(d.start());
  ::unsetenv("LITHOSCAN_CRASH");
  EXPECT_EQ(d.exit_status(), 2);
  EXPECT_NE(d.log().find("LITHOSCAN_CRASH='no_such_point:2': unknown crash point (known: slice_write"), std::string::npos) << d.log();
}

TEST(CrashPoints, TwentySeededKillMinus9MomentsEachResumeToTheSameStackAndTheOfflineModel) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  // The reference: the same plan without a crash (the simulator is seeded: the same pixels every run).
  CrashStack reference;
  {
    test::Daemon d(dir / "reference", profile);
    ASSERT_TRUE(d.start()) << d.log();
    auto c = d.client();
    const auto id = test::submit(c, crash_plan());
    ASSERT_FALSE(id.empty());
    auto run = test::wait_run(c, id, test::is_final);
    ASSERT_EQ(run["state"], "done") << run;
    reference = crash_read_stack(d.storage() / "runs" / id / "stack.ome.tif");
    ASSERT_EQ(static_cast<int>(reference.slices.size()), kCrashSlices);
  }
  std::map<std::string, int> points;
  for (const auto seed : kCrashSeeds) {
    const auto armed = crash::from_seed(seed, kCrashSlices);
    const std::string what = fmt::format("seed {} ({}:{}); replay: LITHOSCAN_CRASH_SEED={} LITHOSCAN_CRASH_MAX={}", seed,
                                         crash::name(armed.point), armed.count, seed, kCrashSlices);
    std::printf("[ crash    ] %s\n", what.c_str());
    std::fflush(stdout);
    ++points[std::string(crash::name(armed.point))];
    const auto storage = dir / fmt::format("seed-{}", seed);
    std::string id;
    {
      ::setenv("LITHOSCAN_CRASH_SEED", std::to_string(seed).c_str(), 1);
      ::setenv("LITHOSCAN_CRASH_MAX", std::to_string(kCrashSlices).c_str(), 1);
      test::Daemon d(storage, profile, crash_daemon_args(dir.path()));
      const bool started = d.start();
      ::unsetenv("LITHOSCAN_CRASH_SEED");
      ::unsetenv("LITHOSCAN_CRASH_MAX");
      ASSERT_TRUE(started) << what << "\n" << d.log();
      auto c = d.client();
      id = test::submit(c, crash_plan());
      ASSERT_FALSE(id.empty()) << what;
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
      while (!crash_process_gone(d.pid()) && std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
      const bool died = crash_process_gone(d.pid());
      d.kill9();  // (reaps it)
      ASSERT_TRUE(died) << what << ": the daemon did not reach its crash point\n" << d.log();
      const std::string log = d.log();
      EXPECT_NE(log.find(fmt::format("crash point armed: {}:{} (LITHOSCAN_CRASH_SEED={})", crash::name(armed.point), armed.count, seed)),
                std::string::npos) << what << "\n" << log;
      EXPECT_NE(log.find(fmt::format("crash point {} reached: SIGKILL", crash::name(armed.point))), std::string::npos) << what << "\n" << log;
    }
    test::Daemon again(storage, profile);
    ASSERT_TRUE(again.start()) << what << "\n" << again.log();
    auto c = again.client();
    auto run = test::wait_run(c, id, test::is_final, std::chrono::seconds(60));
    // Resumed (never started over, never left without a final state) and done.
    ASSERT_EQ(run["state"], "done") << what << "\n" << run << "\n" << again.log();
    EXPECT_TRUE(run["reason"].is_null()) << what << run;
    EXPECT_EQ(run["slices_stored"], kCrashSlices) << what;
    EXPECT_EQ(run["resumes"], 1) << what;
    // The stack: every slice once, in order, the same pixels as the uncrashed reference.
    const auto folder = again.storage() / "runs" / id;
    const auto stack = crash_read_stack(folder / "stack.ome.tif");
    ASSERT_EQ(static_cast<int>(stack.slices.size()), kCrashSlices) << what;
    ASSERT_EQ(static_cast<int>(stack.z.size()), kCrashSlices) << what;
    for (int k = 0; k < kCrashSlices; ++k) {
      const auto i = static_cast<std::size_t>(k);
      EXPECT_DOUBLE_EQ(stack.z[i], k * 1.0) << what << " slice " << k;
      EXPECT_TRUE(stack.slices[i] == reference.slices[i]) << what << ": slice " << k << " is not the reference's slice " << k;
    }
    // The journal and the event stream: every slice exactly once.
    auto journal = test::get_json(c, "/api/v1/runs/" + id + "/journal");
    std::multiset<int> rows, events;
    for (const auto& r : journal["slices"]) rows.insert(r["slice"].get<int>());
    for (const auto& e : test::read_stream(c, id)) {
      if (e.event == "event") events.insert(e.data["doc"]["data"]["slice"].get<int>());
    }
    EXPECT_EQ(static_cast<int>(rows.size()), kCrashSlices) << what;
    EXPECT_EQ(static_cast<int>(events.size()), kCrashSlices) << what;
    for (int k = 0; k < kCrashSlices; ++k) {
      EXPECT_EQ(rows.count(k), 1u) << what << " journal slice " << k;
      EXPECT_EQ(events.count(k), 1u) << what << " event of slice " << k;
    }
    // The model: the one the offline command makes of the stored stack.
    const auto offline = dir / fmt::format("offline-{}", seed);
    auto r = test::run(test::cli_path().string() + " reconstruct " + (folder / "stack.ome.tif").string() + " --quiet --out " +
                       offline.string());
    ASSERT_EQ(r.exit_code, 0) << what << r.out << r.err;
    expect_same_model(folder / "results/reconstruct", offline, what);
    EXPECT_EQ(again.terminate(), 0) << what;
  }
  for (const auto& [name, n] : points) std::printf("[ crash    ] %s: %d seeds\n", name.c_str(), n);
}

// The same moments for a plan that says resume: false (armed by name this time): the next start marks
// the run interrupted with the reason, and keeps every slice it had journalled.
TEST(CrashPoints, APlanThatSaysNoResumeIsMarkedInterruptedWithItsReasonAtEveryPoint) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  const std::array<std::pair<const char*, int>, crash::kPointCount> moments{
      {{"slice_write", 3}, {"slice_fdatasync", 4}, {"journal_commit", 5}, {"processing_finish", 1}, {"result_write", 1}}};
  for (const auto& [point, count] : moments) {
    const std::string what = fmt::format("LITHOSCAN_CRASH={}:{}", point, count);
    std::printf("[ crash    ] %s, resume: false\n", what.c_str());
    std::fflush(stdout);
    const auto storage = dir / point;
    std::string id;
    {
      ::setenv("LITHOSCAN_CRASH", fmt::format("{}:{}", point, count).c_str(), 1);
      test::Daemon d(storage, profile, crash_daemon_args(dir.path()));
      const bool started = d.start();
      ::unsetenv("LITHOSCAN_CRASH");
      ASSERT_TRUE(started) << what << "\n" << d.log();
      auto c = d.client();
      json plan = crash_plan();
      plan["resume"] = false;
      id = test::submit(c, plan);
      ASSERT_FALSE(id.empty()) << what;
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
      while (!crash_process_gone(d.pid()) && std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
      const bool died = crash_process_gone(d.pid());
      d.kill9();
      ASSERT_TRUE(died) << what << ": the daemon did not reach its crash point\n" << d.log();
      EXPECT_NE(d.log().find(fmt::format("crash point armed: {}:{}\n", point, count)), std::string::npos) << what << d.log();
    }
    test::Daemon again(storage, profile);
    ASSERT_TRUE(again.start()) << what << "\n" << again.log();
    auto c = again.client();
    auto run = test::get_json(c, "/api/v1/runs/" + id);
    ASSERT_EQ(run["state"], "interrupted") << what << "\n" << run;
    EXPECT_EQ(run["reason"]["code"], "interrupted") << what;
    EXPECT_NE(run["reason"]["message"].get<std::string>().find("resume: false"), std::string::npos) << what << run;
    const int stored = run["slices_stored"].get<int>();
    auto journal = test::get_json(c, "/api/v1/runs/" + id + "/journal");
    std::set<int> rows;
    for (const auto& r : journal["slices"]) EXPECT_TRUE(rows.insert(r["slice"].get<int>()).second) << what << " slice journalled twice";
    EXPECT_EQ(static_cast<int>(rows.size()), stored) << what;
    if (!rows.empty()) {
      EXPECT_EQ(*rows.rbegin(), stored - 1) << what;
    }
    // Every journalled slice is in the stack, in its place.
    const auto stack = crash_read_stack(again.storage() / "runs" / id / "stack.ome.tif");
    ASSERT_GE(static_cast<int>(stack.z.size()), stored) << what;
    for (int k = 0; k < stored; ++k) EXPECT_DOUBLE_EQ(stack.z[static_cast<std::size_t>(k)], k * 1.0) << what << " slice " << k;
    if (std::string_view(point) == "processing_finish" || std::string_view(point) == "result_write") {
      EXPECT_EQ(stored, kCrashSlices) << what;  // (acquisition had ended: every slice is kept)
    }
    // The event stream holds the events the stop counts, one per slice of events.jsonl: a kill between
    // the engine's events.jsonl line and the daemon's store (journal_commit) is caught up at the start.
    int events = 0, counted = -1;
    for (const auto& e : test::read_stream(c, id)) {
      if (e.event == "event") ++events;
      if (e.event == "stop") counted = e.data["doc"]["num_events"].value("primary", -1);
    }
    EXPECT_EQ(events, counted) << what;
    EXPECT_GE(events, stored) << what;
    EXPECT_EQ(again.terminate(), 0) << what;
  }
}
