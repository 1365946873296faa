// SPDX-License-Identifier: GPL-3.0-or-later
// Storage faults for real (issue 19; docs/reliability.md): lithoscand's storage, run store included, on a
// small tmpfs that this test mounts. The disk fills mid-run: a filler file takes the free space after
// some slices are announced. The run ends failed with the cause, every slice announced before is in
// the stack and readable, the SQLite run store stays consistent (the run listed once, final), the
// daemon stays healthy, and when space is back the next plan runs to its end. Mounting needs root
// (CAP_SYS_ADMIN): elsewhere the test skips and says so; the LD_PRELOAD shim tests
// (test_storage_faults.cpp) cover the same faults without it.
#include <sys/mount.h>
#include <sys/statvfs.h>

#include <fstream>

#include <gtest/gtest.h>

#include "daemon_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;
using namespace std::chrono_literals;

namespace {

// A tmpfs of `bytes` on a fresh folder, unmounted at the end.
class Tmpfs {
 public:
  explicit Tmpfs(const std::filesystem::path& at, std::size_t bytes) : at_(at) {
    std::filesystem::create_directories(at_);
    const std::string options = "size=" + std::to_string(bytes);
    mounted_ = ::mount("lithoscan-test", at_.c_str(), "tmpfs", 0, options.c_str()) == 0;
    if (!mounted_) why_ = std::strerror(errno);
  }
  ~Tmpfs() {
    if (mounted_) ::umount2(at_.c_str(), MNT_DETACH);
  }
  Tmpfs(const Tmpfs&) = delete;
  Tmpfs& operator=(const Tmpfs&) = delete;
  [[nodiscard]] bool mounted() const { return mounted_; }
  [[nodiscard]] const std::string& why() const { return why_; }
  [[nodiscard]] std::uint64_t free_bytes() const {
    struct statvfs s{};
    return ::statvfs(at_.c_str(), &s) == 0 ? static_cast<std::uint64_t>(s.f_bavail) * s.f_frsize : 0;
  }

 private:
  std::filesystem::path at_;
  bool mounted_ = false;
  std::string why_;
};

// Fills the file system but for `leave` bytes.
void fill(const std::filesystem::path& file, std::uint64_t free, std::uint64_t leave) {
  std::ofstream out(file, std::ios::binary);
  const std::string block(65536, 'x');
  for (std::uint64_t left = free > leave ? free - leave : 0; left > 0 && out;) {
    const auto n = std::min<std::uint64_t>(left, block.size());
    out.write(block.data(), static_cast<std::streamsize>(n));
    left -= n;
  }
}

int announced_slices(httplib::Client& c, const std::string& id) {
  auto run = test::get_json(c, "/api/v1/runs/" + id);
  return run.is_object() ? run.value("slices_stored", 0) : 0;
}

void fill_mid_run() {
  test::TempDir dir;
  Tmpfs fs(dir / "storage", 24u << 20);
  if (!fs.mounted()) GTEST_SKIP() << "needs root to mount a tmpfs (" << fs.why() << "); the LD_PRELOAD tests cover the fault without";
  const auto profile = test::write_profile(dir.path());
  test::Daemon d(dir / "storage", profile);
  ASSERT_TRUE(d.start()) << d.log();
  auto c = d.client();
  // 400 slices of 128 x 128 x 2 channels: 13 MB, it fits when it starts. Slowed by the simulator's
  // time scale so that the fault lands mid-run.
  json plan = test::plan_json(400, 128, {"fluorescence", "reflection"}, {"summary"}, 0.02);
  const auto id = test::submit(c, plan);
  ASSERT_FALSE(id.empty());
  for (int i = 0; i < 1000 && announced_slices(c, id) < 10; ++i) std::this_thread::sleep_for(10ms);
  ASSERT_GE(announced_slices(c, id), 10);
  fill(dir / "storage" / "filler", fs.free_bytes(), 4096);
  auto run = test::wait_run(c, id, test::is_final, 120s);
  EXPECT_EQ(run.value("state", ""), "failed") << run;
  EXPECT_NE(run["reason"].dump().find("No space left on device"), std::string::npos) << run["reason"];
  const int announced = run.value("slices_stored", -1);
  EXPECT_GE(announced, 10);
  EXPECT_LT(announced, 400);
  // Every slice announced is in the stack and readable.
  const auto stack = dir / "storage" / "runs" / id / "stack.ome.tif";
  for (std::uint32_t ch = 0; ch < 2; ++ch) {
    auto channel = formats::read_tiff_channel(stack, ch);
    ASSERT_TRUE(channel) << channel.error().describe();
    EXPECT_GE(static_cast<int>(channel->depth()), announced);
  }
  // The daemon answers, and its run store lists the run once, final.
  int status = 0;
  test::get_json(c, "/healthz", &status);
  EXPECT_EQ(status, 200);
  auto runs = test::get_json(c, "/api/v1/runs");
  int listed = 0;
  for (const auto& r : runs["runs"]) listed += r.value("id", "") == id ? 1 : 0;
  EXPECT_EQ(listed, 1) << runs;
  // Space is back: the next plan runs to its end.
  std::filesystem::remove(dir / "storage" / "filler");
  const auto next = test::submit(c, test::plan_json(10));
  ASSERT_FALSE(next.empty()) << d.log();
  auto done = test::wait_run(c, next, test::is_final, 60s);
  EXPECT_EQ(done.value("state", ""), "done") << done << d.log();
  EXPECT_EQ(done.value("slices_stored", 0), 10);
  EXPECT_EQ(d.terminate(), 0);
}

}  // namespace

TEST(StorageMounts, ATmpfsThatFillsMidRunFailsTheRunAndLosesNoAnnouncedSlice) { fill_mid_run(); }

// The up-front size check (acquisition/src/run_skeleton.hpp): a plan whose bytes exceed the free space is
// refused before anything moves or is written, naming both figures; a plan that fits then runs.
TEST(StorageMounts, APlanThatCannotFitIsRefusedBeforeItStartsAndWritesNothing) {
  test::TempDir dir;
  Tmpfs fs(dir / "storage", 24u << 20);
  if (!fs.mounted()) GTEST_SKIP() << "needs root to mount a tmpfs (" << fs.why() << "); nothing else gives a known free space";
  test::Daemon d(dir / "storage", test::write_profile(dir.path()));
  ASSERT_TRUE(d.start()) << d.log();
  auto c = d.client();
  // 60 slices of 512 x 512 x 2 channels: over 30 MB, more than the 24 MB there are.
  const auto id = test::submit(c, test::plan_json(60, 512, {"fluorescence", "reflection"}));
  ASSERT_FALSE(id.empty()) << d.log();
  auto run = test::wait_run(c, id, test::is_final, 60s);
  EXPECT_EQ(run.value("state", ""), "failed") << run;
  const std::string reason = run["reason"].dump();
  EXPECT_NE(reason.find("the run needs"), std::string::npos) << reason;
  EXPECT_NE(reason.find("MB are free"), std::string::npos) << reason;
  EXPECT_EQ(run.value("slices_stored", -1), 0) << run;
  EXPECT_FALSE(std::filesystem::exists(dir / "storage" / "runs" / id / "stack.ome.tif"));
  int status = 0;
  test::get_json(c, "/healthz", &status);
  EXPECT_EQ(status, 200);
  const auto next = test::submit(c, test::plan_json(10));
  auto done = test::wait_run(c, next, test::is_final, 60s);
  EXPECT_EQ(done.value("state", ""), "done") << done << d.log();
  EXPECT_EQ(d.terminate(), 0);
}

// (A read-only remount mid-run cannot be made here: Linux refuses to remount a file system read-only
// while files are open for writing (EBUSY), and the run store and the stack are. What the kernel does
// on its own after errors (ext4's errors=remount-ro) is what the EROFS case of the LD_PRELOAD shim
// rehearses: StorageFaults.AFileSystemTurnedReadOnlyUnderTheRunFailsItAndLosesNoAnnouncedSlice.)
