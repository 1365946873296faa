// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan retention [--apply]: what lithoscand's retention policy would delete (or deletes), and why.
// lithoscan archive RUN: move a finished run's folder to the daemon's archive folder.
#include <fmt/format.h>

#include <nlohmann/json.hpp>

#include "client.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

int run_retention(ServerOptions& server, bool apply) {
  ApiClient client(server);
  auto r = apply ? client.post("/api/v1/retention/apply", "{}", "application/json") : client.get("/api/v1/retention");
  if (!r) return report(r.error());
  const auto& doomed = (*r)["delete"];
  fmt::print("{} {} run(s):\n", apply ? "Deleted" : "Would delete (dry run; --apply deletes)", doomed.size());
  for (const auto& e : doomed) {
    fmt::print("  {}  {:.1f} MB  {}{}\n", e.value("run_id", ""), e.value("bytes", 0.0) / 1e6, e.value("why", ""),
               e.contains("error") ? " (FAILED: " + e.value("error", "") + ")" : "");
  }
  const auto& kept = (*r)["kept_unfetched"];
  if (!kept.empty()) {
    fmt::print("Kept, as nobody has downloaded or archived them (retention: unfetched: keep):\n");
    for (const auto& e : kept) fmt::print("  {}  {:.1f} MB  {}\n", e.value("run_id", ""), e.value("bytes", 0.0) / 1e6, e.value("why", ""));
  }
  return kExitOk;
}

const RegisterCommand registered_lifecycle([](CLI::App& app, int& exit_code) {
  struct Options {
    ServerOptions server;
    bool apply = false;
    std::string run;
  };
  auto o = std::make_shared<Options>();
  auto* retention = app.add_subcommand("retention", "What lithoscand's retention policy would delete, and why (--apply deletes)");
  o->server.add_to(*retention);
  retention->add_flag("--apply", o->apply, "Delete them");
  retention->callback([o, &exit_code] { exit_code = run_retention(o->server, o->apply); });

  auto a = std::make_shared<Options>();
  auto* archive = app.add_subcommand("archive", "Move a finished run of lithoscand to its archive folder (retention.archive_to)");
  a->server.add_to(*archive);
  archive->add_option("run", a->run, "Run id")->required();
  archive->callback([a, &exit_code] {
    ApiClient client(a->server);
    auto r = client.post("/api/v1/runs/" + a->run + "/archive", "{}", "application/json");
    if (!r) {
      exit_code = report(r.error());
      return;
    }
    fmt::print("Run {} archived to {}\n", a->run, r->value("archived_to", ""));
    exit_code = kExitOk;
  });
});

}  // namespace
}  // namespace lithoscan::cli
