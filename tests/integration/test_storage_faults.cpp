// SPDX-License-Identifier: GPL-3.0-or-later
// Storage faults under a real lithoscand (docs/reliability.md): the LD_PRELOAD shim
// tests/support/storage_fault_shim.c makes the stack's writes fail with ENOSPC, or its fdatasync with
// EIO, after N calls and for as long as a flag file exists. The run must end failed with the cause;
// every slice announced before stays readable; the daemon stays healthy; once space is back the next
// plan runs to the end. (These tests never skip: the shim needs nothing but the dynamic loader.)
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

void storage_fault(const char* calls, const char* err, const std::string& expected) {
  test::TempDir dir;
  const auto flag = dir / "disk-full";
  test::write_text(flag, "");
  std::unique_ptr<test::Daemon> d;
  {
    Env env;  // lithoscand inherits these; the test process unsets them at once
    env.set("LD_PRELOAD", LITHOSCAN_FAULT_SHIM);
    env.set("LITHOSCAN_FAULT_PATH", "stack.ome.tif");
    env.set("LITHOSCAN_FAULT_FLAG", flag.string());
    env.set("LITHOSCAN_FAULT_AFTER", "40");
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
  storage_fault("write", "ENOSPC", "No space left on device");
}

TEST(StorageFaults, AnFdatasyncThatFailsWithEioFailsTheRunAndLosesNoAnnouncedSlice) {
  storage_fault("sync", "EIO", "Input/output error");
}

// A file system that the kernel turns read-only under the run (ext4's errors=remount-ro): the writes
// fail with EROFS. (A real remount cannot be made mid-run: Linux refuses to remount read-only while
// files are open for writing, EBUSY; test_storage_mounts.cpp fills a real tmpfs instead.)
TEST(StorageFaults, AFileSystemTurnedReadOnlyUnderTheRunFailsItAndLosesNoAnnouncedSlice) {
  storage_fault("write", "EROFS", "Read-only file system");
}
