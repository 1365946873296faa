// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan submit PLAN.yaml: queues a plan on lithoscand and prints the run id (only the id, so that
// scripts can capture it). The daemon validates the plan against its instrument before queuing it.
#include <fmt/format.h>

#include "client.hpp"
#include "common.hpp"
#include "lithoscan/core/files.hpp"

namespace lithoscan::cli {
namespace {

const RegisterCommand registered_submit([](CLI::App& app, int& exit_code) {
  struct Options {
    ServerOptions server;
    std::string plan;
  };
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("submit", "Queue a plan (YAML or JSON) on lithoscand; prints the run id");
  o->server.add_to(*cmd);
  cmd->add_option("plan", o->plan, "Plan file, e.g. config/plans/demo-zstack.yaml")->required();
  cmd->callback([o, &exit_code] {
    auto text = read_file(o->plan);
    if (!text) {
      exit_code = report(Error{Errc::not_found, text.error().message});
      return;
    }
    const bool json = o->plan.size() > 5 && o->plan.substr(o->plan.size() - 5) == ".json";
    ApiClient client(o->server);
    auto r = client.post("/api/v1/runs", *text, json ? "application/json" : "application/yaml");
    if (!r) {
      exit_code = report(r.error().with_context(o->plan));
      return;
    }
    fmt::print("{}\n", (*r)["id"].get<std::string>());
    exit_code = kExitOk;
  });
});

}  // namespace
}  // namespace lithoscan::cli
