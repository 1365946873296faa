// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan runs: the daemon's runs in submission order (id, state, slices stored of planned, name).
#include <fmt/format.h>

#include "client.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

const RegisterCommand registered_runs([](CLI::App& app, int& exit_code) {
  struct Options {
    ServerOptions server;
    std::string state;
    bool json = false;
  };
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("runs", "List the runs of lithoscand");
  o->server.add_to(*cmd);
  cmd->add_option("--state", o->state, "Only runs in this state (queued, running, paused, done, failed, aborted, interrupted)");
  cmd->add_flag("--json", o->json, "Print the daemon's JSON");
  cmd->callback([o, &exit_code] {
    ApiClient client(o->server);
    auto r = client.get(o->state.empty() ? "/api/v1/runs" : "/api/v1/runs?state=" + o->state);
    if (!r) {
      exit_code = report(r.error());
      return;
    }
    if (o->json) {
      fmt::print("{}\n", r->dump(2));
    } else {
      fmt::print("{:<22} {:<12} {:>15}  {}\n", "RUN", "STATE", "STORED", "NAME / REASON");
      for (const auto& run : (*r)["runs"]) {
        std::string note = run.value("name", "");
        if (run["reason"].is_object() && run["state"] != "done") {
          note += (note.empty() ? "" : ": ") + run["reason"].value("message", "");
        }
        // Laser scans count sectors.
        const bool laser = run.value("kind", "") == "laser_scan";
        fmt::print("{:<22} {:<12} {:>7} / {:<5}  {}\n", run.value("id", ""), run.value("state", ""),
                   run.value(laser ? "sectors_stored" : "slices_stored", 0), run.value(laser ? "sectors_planned" : "slices_planned", 0),
                   laser ? "(sectors) " + note : note);
      }
    }
    exit_code = kExitOk;
  });
});

}  // namespace
}  // namespace lithoscan::cli
