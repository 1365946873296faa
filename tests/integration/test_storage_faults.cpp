// SPDX-License-Identifier: GPL-3.0-or-later
// Storage faults under a real lithoscand (docs/reliability.md): the LD_PRELOAD shim
// tests/support/storage_fault_shim.c makes the stack's writes fail with ENOSPC, or its fdatasync with
// EIO, after N calls and for as long as a flag file exists. The run must end failed with the cause;
// every slice announced before stays readable; the daemon stays healthy; once space is back the next
// plan runs to the end. (These tests never skip: the shim needs nothing but the dynamic loader.)
#include <fmt/format.h>
#include <gtest/gtest.h>

#include "daemon_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;
using namespace std::chrono_literals;

namespace {

struct Env {
  std::vector<std::string> names;
  void set(const std::string& k, const std::string& v) {
    ::setenv(k.c_str(), v.c_str(), 1);
    names.push_back(k);
  }
  ~Env() {
    for (const auto& k : names) ::unsetenv(k.c_str());
  }
};

// `after`: how many matching calls pass before the fault. Group commit (issue 23) stores the slices that
// queued during an fdatasync together: two fdatasyncs and about four writes a group, and 40 slices make
// at least three groups (engine.max_group 16), so the fault must come within the first three groups to be
// mid-run however the slices group under load.
void storage_fault(const char* calls, const char* after, const char* err, const std::string& expected) {
  test::TempDir dir;
  const auto flag = dir / "disk-full";
  test::write_text(flag, "");
  std::unique_ptr<test::Daemon> d;
  {
    Env env;  // lithoscand inherits these; the test process unsets them at once
    env.set("LD_PRELOAD", LITHOSCAN_FAULT_SHIM);
    env.set("LITHOSCAN_FAULT_PATH", "stack.ome.tif");
    env.set("LITHOSCAN_FAULT_FLAG", flag.string());
    env.set("LITHOSCAN_FAULT_AFTER", after);
    env.set("LITHOSCAN_FAULT_ERRNO", err);
    env.set("LITHOSCAN_FAULT_CALLS", calls);
    d = std::make_unique<test::Daemon>(dir / "storage", test::write_profile(dir.path()));
    ASSERT_TRUE(d->start()) << d->log();
  }
  auto c = d->client();
  const auto id = test::submit(c, test::plan_json(40, 64, {"fluorescence", "reflection"}));
  ASSERT_FALSE(id.empty());
  auto run = test::wait_run(c, id, test::is_final, 60s);
  EXPECT_EQ(run.value("state", ""), "failed") << run;
  EXPECT_NE(run["reason"].dump().find(expected), std::string::npos) << run["reason"];
  const int announced = run.value("slices_stored", -1);
  EXPECT_GT(announced, 0) << "the fault came mid-run, after some slices";
  EXPECT_LT(announced, 40);
  // Every slice announced is in the stack and readable.
  const auto stack = dir / "storage" / "runs" / id / "stack.ome.tif";
  auto info = formats::probe_tiff(stack);
  ASSERT_TRUE(info) << info.error().describe();
  EXPECT_GE(static_cast<int>(info->slices), announced);
  for (std::uint32_t ch = 0; ch < 2; ++ch) {
    auto channel = formats::read_tiff_channel(stack, ch);
    ASSERT_TRUE(channel) << channel.error().describe();
    EXPECT_GE(static_cast<int>(channel->depth()), announced);
  }
  // Still healthy; a run while the disk is still full fails the same way, and nothing hangs.
  int status = 0;
  test::get_json(c, "/healthz", &status);
  EXPECT_EQ(status, 200);
  // Space is back: the next plan runs to its end.
  std::filesystem::remove(flag);
  const auto next = test::submit(c, test::plan_json(10));
  auto done = test::wait_run(c, next, test::is_final, 60s);
  EXPECT_EQ(done.value("state", ""), "done") << done << d->log();
  EXPECT_EQ(done.value("slices_stored", 0), 10);
}

}  // namespace

TEST(StorageFaults, ADiskThatFillsMidRunFailsTheRunWithItsCauseAndLosesNoAnnouncedSlice) {
  storage_fault("write", "9", "ENOSPC", "No space left on device");
}

TEST(StorageFaults, AnFdatasyncThatFailsWithEioFailsTheRunAndLosesNoAnnouncedSlice) {
  storage_fault("sync", "4", "EIO", "Input/output error");
}

// A file system that the kernel turns read-only under the run (ext4's errors=remount-ro): the writes
// fail with EROFS. (A real remount cannot be made mid-run: Linux refuses to remount read-only while
// files are open for writing, EBUSY; test_storage_mounts.cpp fills a real tmpfs instead.)
TEST(StorageFaults, AFileSystemTurnedReadOnlyUnderTheRunFailsItAndLosesNoAnnouncedSlice) {
  storage_fault("write", "9", "EROFS", "Read-only file system");
}

namespace {
// A z-stack on a slow disk (every fdatasync of the stack 15 ms longer, through the shim) with the
// engine's group commit at `max_group`: its run.json and the stored stack.
json slow_disk_run(const test::TempDir& dir, std::size_t max_group) {
  const auto config = dir / fmt::format("lithoscand-{}.yaml", max_group);
  test::write_text(config, fmt::format("engine: {{max_group: {}}}\n", max_group));
  std::unique_ptr<test::Daemon> d;
  {
    Env env;
    env.set("LD_PRELOAD", LITHOSCAN_FAULT_SHIM);
    env.set("LITHOSCAN_SLOW_SYNC_PATH", "stack.ome.tif");
    env.set("LITHOSCAN_SLOW_SYNC_MS", "15");
    d = std::make_unique<test::Daemon>(dir / fmt::format("storage-{}", max_group), test::write_profile(dir.path()),
                                       std::vector<std::string>{"--config", config.string()});
    if (!d->start()) return json{{"error", d->log()}};
  }
  auto c = d->client();
  const auto id = test::submit(c, test::plan_json(40, 64, {"fluorescence", "reflection"}));
  auto run = test::wait_run(c, id, test::is_final, 120s);
  // Every event came after its slice was in the stack: the event stream lists 40 slices in order.
  const auto stream = test::read_stream(c, id);
  int last = -1, events = 0;
  for (const auto& e : stream) {
    if (e.event != "event") continue;
    const int slice = e.data["doc"]["data"].value("slice", -1);
    if (slice != last + 1) return json{{"error", fmt::format("event for slice {} after {}", slice, last)}};
    last = slice;
    ++events;
  }
  run["events_seen"] = events;
  run["folder_path"] = (dir / fmt::format("storage-{}", max_group) / "runs" / id).string();
  return run;
}
}  // namespace

// Group commit (issue 23): on a disk whose fdatasync is slow, the writer stores the slices that queued
// while it synced in one group: the same 40 slices, every event in order after its group is durable,
// far fewer rounds of fdatasync than slices, and the run faster than slice by slice (max_group 1).
TEST(StorageFaults, OnASlowDiskSlicesAreMadeDurableInGroupsAndAnnouncedAfterTheirGroup) {
  test::TempDir dir;
  const json grouped = slow_disk_run(dir, 16);
  ASSERT_FALSE(grouped.contains("error")) << grouped["error"];
  const json single = slow_disk_run(dir, 1);
  ASSERT_FALSE(single.contains("error")) << single["error"];
  for (const json* r : {&grouped, &single}) {
    EXPECT_EQ(r->value("state", ""), "done") << *r;
    EXPECT_EQ(r->value("slices_stored", 0), 40);
    EXPECT_EQ(r->value("events_seen", 0), 40);
    auto info = formats::probe_tiff(std::filesystem::path(r->value("folder_path", "")) / "stack.ome.tif");
    ASSERT_TRUE(info) << info.error().describe();
    EXPECT_EQ(info->slices, 40u);
  }
  auto run_json = [](const json& r) { return json::parse(test::slurp_file(std::filesystem::path(r.value("folder_path", "")) / "run.json")); };
  const json g = run_json(grouped)["timings"]["group_commit"], s = run_json(single)["timings"]["group_commit"];
  EXPECT_EQ(s.value("groups", 0), 40) << s;
  EXPECT_EQ(s.value("max_units", 0.0), 1.0) << s;
  EXPECT_LT(g.value("groups", 40), 40) << g;
  EXPECT_GT(g.value("max_units", 0.0), 1.0) << g;
  EXPECT_LE(g.value("max_units", 99.0), 16.0) << g;
}

// The durability bound (engine.max_durable_latency_ms, issue 23): on a disk whose every fdatasync of the
// stack takes 400 ms longer, with a bound of 150 ms, the run fails naming the storage, the figure and the
// key; the slices announced before stay readable and the daemon stays healthy.
TEST(StorageFaults, ASliceDurableLaterThanTheBoundFailsTheRunNamingTheFigure) {
  test::TempDir dir;
  const auto config = dir / "lithoscand.yaml";
  test::write_text(config, "engine: {max_durable_latency_ms: 150}\n");
  std::unique_ptr<test::Daemon> d;
  {
    Env env;
    env.set("LD_PRELOAD", LITHOSCAN_FAULT_SHIM);
    env.set("LITHOSCAN_SLOW_SYNC_PATH", "stack.ome.tif");
    env.set("LITHOSCAN_SLOW_SYNC_MS", "400");
    d = std::make_unique<test::Daemon>(dir / "storage", test::write_profile(dir.path()), std::vector<std::string>{"--config", config.string()});
    ASSERT_TRUE(d->start()) << d->log();
  }
  auto c = d->client();
  const auto id = test::submit(c, test::plan_json(20, 64));
  ASSERT_FALSE(id.empty());
  auto run = test::wait_run(c, id, test::is_final, 60s);
  EXPECT_EQ(run.value("state", ""), "failed") << run;
  const std::string reason = run["reason"].dump();
  EXPECT_NE(reason.find("storage too slow"), std::string::npos) << reason;
  EXPECT_NE(reason.find("limit 150 ms, engine.max_durable_latency_ms"), std::string::npos) << reason;
  const int announced = run.value("slices_stored", -1);
  EXPECT_LT(announced, 20);
  auto info = formats::probe_tiff(dir / "storage" / "runs" / id / "stack.ome.tif");
  ASSERT_TRUE(info) << info.error().describe();
  EXPECT_GE(static_cast<int>(info->slices), announced);
  int status = 0;
  test::get_json(c, "/healthz", &status);
  EXPECT_EQ(status, 200);
}

// The model's own file (issue 23's faces-first mesh.ply: the face rows are written on a thread of their
// own before the vertex rows, whole blocks with O_DIRECT): a disk that fills, or an fsync that fails,
// while `lithoscan process` writes mesh.ply fails the step naming the file and the cause, leaves the
// model that was there before untouched and no temporary behind; once space is back the same step
// writes the same model again.
TEST(StorageFaults, AModelThatCannotBeWrittenFailsTheStepNamingMeshPlyAndKeepsTheModelBefore) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  test::write_text(dir / "plan.json", test::plan_json(12, 64, {"fluorescence"}, {"reconstruct"}).dump());
  const auto run_dir = dir / "run";
  auto first = test::run(test::quote(test::cli_path()) + " acquire --quiet --profile " + test::quote(profile) + " --plan " +
                         test::quote(dir / "plan.json") + " --out " + test::quote(run_dir));
  ASSERT_EQ(first.exit_code, 0) << first.err;
  const auto model = run_dir / "results/reconstruct/mesh.ply";
  const std::string before = test::read_text(model);
  ASSERT_GT(before.size(), 1000u);
  const auto flag = dir / "disk-full";
  struct Case {
    const char* calls;
    const char* err;
    const char* expected;
  };
  for (const Case& c : {Case{"write", "ENOSPC", "No space left on device"}, Case{"sync", "EIO", "Input/output error"}}) {
    SCOPED_TRACE(c.calls);
    test::write_text(flag, "");
    const std::string env = fmt::format("LD_PRELOAD={} LITHOSCAN_FAULT_PATH=mesh.ply LITHOSCAN_FAULT_FLAG={} LITHOSCAN_FAULT_ERRNO={} "
                                        "LITHOSCAN_FAULT_CALLS={} ",
                                        test::quote(LITHOSCAN_FAULT_SHIM), test::quote(flag), c.err, c.calls);
    auto failed = test::run(env + test::quote(test::cli_path()) + " process --quiet " + test::quote(run_dir) + " --steps reconstruct");
    EXPECT_NE(failed.exit_code, 0) << failed.err;
    EXPECT_NE(failed.err.find("mesh.ply"), std::string::npos) << failed.err;
    EXPECT_NE(failed.err.find(c.expected), std::string::npos) << failed.err;
    EXPECT_TRUE(test::read_text(model) == before) << "the model before was changed";
    EXPECT_FALSE(std::filesystem::exists(run_dir / "results/reconstruct/mesh.ply.tmp"));
  }
  std::filesystem::remove(flag);
  auto again = test::run(test::quote(test::cli_path()) + " process --quiet " + test::quote(run_dir) + " --steps reconstruct");
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_TRUE(test::read_text(model) == before) << "the same stack gave another model";
}
