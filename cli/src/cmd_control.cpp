// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan abort|pause|resume RUN: control a run of lithoscand. Abort stops after the slice in
// progress (stored slices stay); pause holds the run between slices until resume.
#include <fmt/format.h>

#include "client.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

void add_control(CLI::App& app, int& exit_code, const std::string& action, const std::string& help) {
  struct Options {
    ServerOptions server;
    std::string run;
  };
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand(action, help);
  o->server.add_to(*cmd);
  cmd->add_option("run", o->run, "Run id")->required();
  cmd->callback([o, action, &exit_code] {
    ApiClient client(o->server);
    auto r = client.post("/api/v1/runs/" + o->run + "/" + action, "", "application/json");
    if (!r) {
      exit_code = report(r.error());
      return;
    }
    fmt::print("Run {}: {} requested (state {}, {} of {} slices stored)\n", o->run, action, r->value("state", ""),
               r->value("slices_stored", 0u), r->value("slices_planned", 0u));
    exit_code = kExitOk;
  });
}

const RegisterCommand registered_control([](CLI::App& app, int& exit_code) {
  add_control(app, exit_code, "abort", "Abort a run of lithoscand after the slice in progress");
  add_control(app, exit_code, "pause", "Pause a running run of lithoscand between slices");
  add_control(app, exit_code, "resume", "Resume a paused run of lithoscand");
});

}  // namespace
}  // namespace lithoscan::cli
