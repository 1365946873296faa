// SPDX-License-Identifier: GPL-3.0-or-later
// One run engine and one processing runner for every path: the same z-stack plan through `lithoscan
// acquire` and through lithoscand stores the same pixels and gives the same model, byte for byte;
// `lithoscan process` on either stored run gives the live outputs again; the CLI interrupts a run on
// SIGINT and `--resume` finishes it into the stack an uninterrupted run makes; a run folder an engine is
// writing is refused by `process`, naming the run; a step parameter the step does not have is refused
// before anything runs. The daemon is real (ephemeral loopback port), so is the CLI (a child process).
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <thread>

#include "daemon_support.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

std::string cli() { return test::cli_path().string(); }

// The pixels of every channel of a stored stack, slice after slice (the OME-XML differs by its dates).
std::string stack_pixels(const std::filesystem::path& stack, std::uint32_t channels) {
  std::string out;
  for (std::uint32_t c = 0; c < channels; ++c) {
    auto s = formats::read_tiff_channel(stack, c);
    if (!s) return "unreadable: " + s.error().message;
    for (const auto& f : s->slices()) {
      const auto d = f.data();
      out.append(reinterpret_cast<const char*>(d.data()), d.size());
    }
  }
  return out;
}

json zstack_plan(int slices, double time_scale = 0.0) {
  return test::plan_json(slices, 64, {"fluorescence", "reflection"}, {"summary", "reconstruct"}, time_scale);
}

// Starts `command` (argv) as a child; its pid. Output goes to `log`.
pid_t spawn(const std::vector<std::string>& command, const std::filesystem::path& log) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    std::FILE* f = std::fopen(log.c_str(), "w");
    if (f) {
      ::dup2(::fileno(f), 1);
      ::dup2(::fileno(f), 2);
    }
    std::vector<char*> argv;
    for (const auto& a : command) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  return pid;
}

int wait_exit(pid_t pid) {
  int status = 0;
  ::waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

// Lines of events.jsonl that are `event` documents (stored slices or sectors).
int stored_events(const std::filesystem::path& events) {
  const std::string text = test::read_text(events);
  int n = 0;
  for (std::size_t at = text.find("\"kind\":\"event\""); at != std::string::npos; at = text.find("\"kind\":\"event\"", at + 1)) ++n;
  return n;
}

}  // namespace

TEST(OneRunner, AZStackPlanGivesTheSameStackAndModelThroughTheCliAndTheDaemonAndAgainFromTheStoredRun) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  test::write_text(dir / "plan.json", zstack_plan(16).dump());
  auto r = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "plan.json").string() + " --out " +
                     (dir / "cli").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("results/reconstruct/mesh.ply"), std::string::npos) << r.out;
  test::Daemon d(dir / "storage", profile);
  ASSERT_TRUE(d.start()) << d.log();
  auto c = d.client();
  const std::string id = test::submit(c, zstack_plan(16));
  ASSERT_EQ(test::wait_run(c, id, test::is_final)["state"], "done") << d.log();
  const auto live = d.storage() / "runs" / id;
  const auto offline = dir / "cli";
  const std::string pixels = stack_pixels(offline / "stack.ome.tif", 2);
  ASSERT_GT(pixels.size(), 64u * 64u * 16u);
  EXPECT_TRUE(stack_pixels(live / "stack.ome.tif", 2) == pixels) << "the daemon stored other pixels";
  const std::string mesh = test::read_text(offline / "results/reconstruct/mesh.ply");
  ASSERT_FALSE(mesh.empty());
  EXPECT_TRUE(test::read_text(live / "results/reconstruct/mesh.ply") == mesh) << "the daemon's model differs";
  EXPECT_EQ(test::read_text(live / "results/summary/mip-reflection.png"), test::read_text(offline / "results/summary/mip-reflection.png"));
  // Again from the stored runs: the same model.
  for (const auto& run_dir : {live, offline}) {
    auto again = test::run(cli() + " process --quiet " + run_dir.string() + " --steps reconstruct");
    ASSERT_EQ(again.exit_code, 0) << again.err;
    EXPECT_TRUE(test::read_text(run_dir / "results/reconstruct/mesh.ply") == mesh) << run_dir;
  }
  // A step this build does not have: refused, listing the ones it has.
  auto bad = test::run(cli() + " process " + live.string() + " --steps summary,nope");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.err.find("'nope' is not available"), std::string::npos) << bad.err;
  // --set: one parameter of a step, checked by the step as a plan's are.
  auto typo = test::run(cli() + " process --quiet " + offline.string() + " --steps reconstruct --set reconstruct.tua=2");
  EXPECT_EQ(typo.exit_code, 2);
  EXPECT_NE(typo.err.find("unknown parameter 'tua'"), std::string::npos) << typo.err;
  auto elsewhere = test::run(cli() + " process --quiet " + offline.string() + " --steps reconstruct --set summary.x=1");
  EXPECT_EQ(elsewhere.exit_code, 2);
  EXPECT_NE(elsewhere.err.find("'summary' is not among the steps to run (reconstruct)"), std::string::npos) << elsewhere.err;
  EXPECT_TRUE(test::read_text(offline / "results/reconstruct/mesh.ply") == mesh) << "a refused --set changed the outputs";
  auto pruned = test::run(cli() + " process --quiet " + offline.string() + " --steps reconstruct --set reconstruct.min_component_faces=1000000");
  ASSERT_EQ(pruned.exit_code, 0) << pruned.err;
  const auto report = json::parse(test::read_text(offline / "results/reconstruct/report.json"));
  EXPECT_EQ(report["parameters"]["min_component_faces"], 1000000) << "--set did not reach the step";
  EXPECT_FALSE(test::read_text(offline / "results/reconstruct/mesh.ply") == mesh) << "a model without its small components is the same";
}

TEST(OneRunner, AStepParameterIsTakenFromThePlanAndAnUnknownOneIsRefusedBeforeTheRunStarts) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  json plan = zstack_plan(8);
  plan["processing"] = json::array({json{{"reconstruct", {{"method", "mc"}, {"tau", 2.5}, {"no_subdivide", true}}}}});
  test::write_text(dir / "plan.json", plan.dump());
  auto r = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "plan.json").string() + " --out " +
                     (dir / "ok").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto report = json::parse(test::read_text(dir / "ok/results/reconstruct/report.json"));
  EXPECT_EQ(report["metrics"]["tau_um"], 2.5) << report["metrics"];
  // The same key misspelt: refused naming the step, the key and the allowed keys; nothing is written.
  plan["processing"][0]["reconstruct"]["tua"] = 2.5;
  test::write_text(dir / "bad.json", plan.dump());
  auto b = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "bad.json").string() + " --out " +
                     (dir / "bad").string());
  EXPECT_EQ(b.exit_code, 2) << b.err;
  EXPECT_NE(b.err.find("processing 'reconstruct': unknown parameter 'tua' (allowed: channel, method"), std::string::npos) << b.err;
  EXPECT_FALSE(std::filesystem::exists(dir / "bad"));
  // A step on the wrong kind of run: refused too.
  plan["processing"] = json::array({"tunnel"});
  test::write_text(dir / "wrong.json", plan.dump());
  auto w = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "wrong.json").string() + " --out " +
                     (dir / "wrong").string());
  EXPECT_EQ(w.exit_code, 2) << w.err;
  EXPECT_NE(w.err.find("processing 'tunnel' works on laser-scan runs"), std::string::npos) << w.err;
  // And the daemon: 400 with the same words.
  test::Daemon d(dir / "storage", profile);
  ASSERT_TRUE(d.start()) << d.log();
  auto c = d.client();
  plan["processing"] = json::array({json{{"reconstruct", {{"tua", 2.5}}}}});
  int status = 0;
  auto j = test::post_json(c, "/api/v1/runs", plan.dump(), &status);
  EXPECT_EQ(status, 400) << j;
  EXPECT_NE(j["error"].value("message", "").find("unknown parameter 'tua'"), std::string::npos) << j;
}

TEST(OneRunner, SigintInterruptsTheCliRunAndResumeFinishesItIntoTheStackAndModelOfAnUninterruptedRun) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  test::write_text(dir / "plan.json", zstack_plan(24, 0.0).dump());
  auto whole = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "plan.json").string() + " --out " +
                         (dir / "whole").string());
  ASSERT_EQ(whole.exit_code, 0) << whole.err;
  // Real timing (time_scale 1) so that the interrupt lands mid-stack.
  test::write_text(dir / "slow.json", zstack_plan(24, 1.0).dump());
  const auto run_dir = dir / "run";
  const pid_t pid = spawn({cli(), "acquire", "--quiet", "--profile", profile.string(), "--plan", (dir / "slow.json").string(), "--out", run_dir.string()},
                          dir / "first.log");
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (stored_events(run_dir / "events.jsonl") < 3 && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ::kill(pid, SIGINT);
  const int rc = wait_exit(pid);
  const std::string first = test::read_text(dir / "first.log");
  ASSERT_EQ(rc, 130) << first;
  EXPECT_NE(first.find("interrupted"), std::string::npos) << first;
  EXPECT_NE(first.find("--resume"), std::string::npos) << first;
  const int stored = stored_events(run_dir / "events.jsonl");
  ASSERT_LT(stored, 24) << "the interrupt came too late to test a resume";
  EXPECT_FALSE(std::filesystem::exists(run_dir / "results/reconstruct/mesh.ply"));
  // --resume: the plan from run.json (the flag makes it fast), the next slice on, processing re-fed.
  auto resumed = test::run(cli() + " acquire --quiet --resume --time-scale 0 --profile " + profile.string() + " --out " + run_dir.string());
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;
  EXPECT_EQ(stack_pixels(run_dir / "stack.ome.tif", 2), stack_pixels(dir / "whole/stack.ome.tif", 2));
  EXPECT_TRUE(test::read_text(run_dir / "results/reconstruct/mesh.ply") == test::read_text(dir / "whole/results/reconstruct/mesh.ply"));
  const auto run_json = json::parse(test::read_text(run_dir / "run.json"));
  EXPECT_EQ(run_json["state"], "done");
  EXPECT_EQ(run_json["counters"]["first_slice"].get<int>(), stored);
  // Nothing to resume: a clear refusal.
  auto none = test::run(cli() + " acquire --quiet --resume --profile " + profile.string() + " --out " + (dir / "nothing").string());
  EXPECT_EQ(none.exit_code, 2) << none.err;
  EXPECT_NE(none.err.find("nothing to resume"), std::string::npos) << none.err;
}

TEST(OneRunner, ProcessRefusesARunFolderThatAnEngineIsWritingNamingTheRun) {
  test::TempDir dir;
  const auto profile = test::write_profile(dir.path());
  test::write_text(dir / "plan.json", zstack_plan(6).dump());
  auto r = test::run(cli() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "plan.json").string() + " --out " +
                     (dir / "run").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto id = json::parse(test::read_text(dir / "run/run.json"))["run_id"].get<std::string>();
  {
    // What an engine holds while it writes (lithoscand or lithoscan acquire|scan).
    auto lock = try_lock_file(dir / "run/run.lock");
    ASSERT_TRUE(lock) << lock.error().message;
    auto busy = test::run(cli() + " process " + (dir / "run").string());
    EXPECT_EQ(busy.exit_code, 1) << busy.err;
    EXPECT_NE(busy.err.find("run " + id), std::string::npos) << busy.err;
    EXPECT_NE(busy.err.find("still being written"), std::string::npos) << busy.err;
  }
  EXPECT_EQ(test::run(cli() + " process --quiet " + (dir / "run").string()).exit_code, 0);
}

TEST(OneRunner, ASlopeScanWithItsTracesStepGivesTheSameTracesThroughTheCliTheDaemonAndAgainFromTheStoredRun) {
  test::TempDir dir;
  const auto profile = test::source_dir() / "config/sim-slope.yaml";
  // The profile's two stations at coarser steps, with the traces step and two of its parameters.
  const json plan{{"kind", "laser_scan"},
                  {"name", "slope"},
                  {"settings", {{"h_step_deg", 0.15}, {"v_step_deg", 0.15}}},
                  {"stations", json::array({{{"x", 662605.7527}, {"y", 5103295.4466}, {"z", 517.6398}, {"heading_deg", 80.2}},
                                            {{"x", 662614.6210}, {"y", 5103293.9126}, {"z", 517.6398}, {"heading_deg", 100.0}}})},
                  {"processing", json::array({json{{"traces", {{"image_size", 1024}, {"min_trace_length", 0.3}}}}})}};
  test::write_text(dir / "plan.json", plan.dump());
  auto r = test::run(cli() + " scan --quiet --profile " + profile.string() + " --plan " + (dir / "plan.json").string() + " --out " +
                     (dir / "cli").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string traces = test::read_text(dir / "cli/results/traces/traces.csv");
  ASSERT_FALSE(traces.empty()) << r.out;
  const auto report = json::parse(test::read_text(dir / "cli/results/traces/report.json"));
  EXPECT_EQ(report["parameters"]["image_size"], 1024) << "the step's parameters did not reach it";
  EXPECT_EQ(report["parameters"]["min_trace_length_m"], 0.3);
  test::Daemon d(dir / "storage", profile);
  ASSERT_TRUE(d.start()) << d.log();
  auto c = d.client();
  const std::string id = test::submit(c, plan);
  ASSERT_FALSE(id.empty()) << d.log();
  ASSERT_EQ(test::wait_run(c, id, test::is_final, std::chrono::seconds(300))["state"], "done") << d.log();
  const auto live = d.storage() / "runs" / id;
  EXPECT_TRUE(test::read_text(live / "results/traces/traces.csv") == traces) << "the daemon found other traces";
  auto again = test::run(cli() + " process --quiet " + live.string());
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_TRUE(test::read_text(live / "results/traces/traces.csv") == traces) << "process found other traces";
}
