// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan watch RUN: follows a run's event stream with a progress bar (stderr) until the run ends,
// then prints how it ended and its result files. The stream resumes after a dropped connection.
// Exit: 0 done, 1 failed or interrupted, 130 aborted.
#include <fmt/format.h>

#include "client.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

int watch(const ServerOptions& server, const std::string& run, bool quiet) {
  ApiClient client(server);
  auto info = client.get("/api/v1/runs/" + run);
  if (!info) return report(info.error());
  // A laser scan counts sectors, a z-stack slices.
  const bool laser = info->value("kind", "") == "laser_scan";
  const char* stored_key = laser ? "sectors_stored" : "slices_stored";
  const char* planned_key = laser ? "sectors_planned" : "slices_planned";
  ProgressBar bar(fmt::format("run {}", run), std::max(1u, info->value(planned_key, 1u)), !quiet);
  std::vector<std::string> files;
  nlohmann::json final_state;
  auto r = client.follow("/api/v1/runs/" + run + "/events", 0, [&](const StreamEvent& ev) {
    const auto& doc = ev.data.contains("doc") ? ev.data["doc"] : nlohmann::json::object();
    if (ev.event == "event") {
      // (documents version 2: an event's values are in its `data`, as the descriptor declares them)
      const auto& data = doc.contains("data") && doc["data"].is_object() ? doc["data"] : doc;
      if (laser) {
        bar.update(data.value(stored_key, 0u), fmt::format("station {} sector {}", data.value("station", 0u), data.value("sector", 0u)));
      } else {
        bar.update(data.value(stored_key, 0u), fmt::format("z = {:.2f} um", data.value("z_um", 0.0)));
      }
    } else if (ev.event == "result") {
      for (const auto& f : doc.value("files", nlohmann::json::array())) files.push_back(f.get<std::string>());
      if (doc.value("state", "") == "failed" && !quiet) {
        fmt::print(stderr, "\nlithoscan: processing {} failed: {}\n", doc.value("step", ""), doc["reason"].value("message", ""));
      }
    } else if (ev.event == "state") {
      const std::string state = doc.value("state", "");
      if (state == "done" || state == "failed" || state == "aborted" || state == "interrupted") {
        final_state = doc;
        return false;
      }
    }
    return true;
  });
  if (!r) return report(r.error());
  if (final_state.is_null()) {
    auto again = client.get("/api/v1/runs/" + run);
    if (!again) return report(again.error());
    final_state = *again;
  }
  bar.finish();
  const std::string state = final_state.value("state", "");
  auto folder = client.get("/api/v1/runs/" + run);
  fmt::print("Run {} {}: {} of {} {} stored\n", run, state, final_state.value(stored_key, 0u), final_state.value(planned_key, 0u),
             laser ? "sectors" : "slices");
  if (folder) fmt::print("  run folder (on the daemon's storage): {}\n", folder->value("folder", ""));
  if (!files.empty()) {
    fmt::print("Results (lithoscan fetch {} FILE):\n", run);
    for (const auto& f : files) fmt::print("  {}\n", f);
  }
  if (state == "done") return kExitOk;
  const std::string reason = final_state.contains("reason") && final_state["reason"].is_object()
                                 ? final_state["reason"].value("message", "")
                                 : "";
  fmt::print(stderr, "lithoscan: run {} {}{}\n", run, state, reason.empty() ? "" : ": " + reason);
  return state == "aborted" ? 130 : kExitFailure;
}

const RegisterCommand registered_watch([](CLI::App& app, int& exit_code) {
  struct Options {
    ServerOptions server;
    std::string run;
    bool quiet = false;
  };
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("watch", "Follow a run of lithoscand with a progress bar until it ends");
  o->server.add_to(*cmd);
  cmd->add_option("run", o->run, "Run id (from lithoscan submit or lithoscan runs)")->required();
  cmd->add_flag("--quiet", o->quiet, "No progress bar");
  cmd->callback([o, &exit_code] { exit_code = watch(o->server, o->run, o->quiet); });
});

}  // namespace
}  // namespace lithoscan::cli
