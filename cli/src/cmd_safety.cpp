// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan stop: stop-all on lithoscand (live off, the run aborted, the queue held, every device in its
// safe state before the answer).
// lithoscan safe-state --profile P: puts an instrument in its safe state from outside the daemon, for
// when lithoscand has died (systemd's ExecStopPost= runs it; docs/safety.md). It opens the devices
// with their safe values already stored, so initialisation itself writes them, then stops what moves.
#include <map>

#include <fmt/format.h>

#include <nlohmann/json.hpp>

#include "client.hpp"
#include "lithoscan/daemon/config.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

int run_stop(ServerOptions& server) {
  ApiClient client(server);
  auto r = client.post("/api/v1/stop", "{}", "application/json");
  if (!r) return report(r.error());
  for (const auto& s : r->value("stopped", nlohmann::json::array())) fmt::print("{}\n", s.get<std::string>());
  int failed = 0;
  for (const auto& d : r->value("safe_state", nlohmann::json::array())) {
    if (!d.value("ok", true)) {
      ++failed;
      fmt::print(stderr, "lithoscan: {}: safe state failed: {}\n", d.value("device", ""), d.value("error", ""));
    }
  }
  return failed == 0 ? kExitOk : kExitFailure;
}

struct SafeStateOptions {
  InstrumentOptions instrument;
  std::string config;  // lithoscand's configuration: its profile
  bool json = false;
};

int run_safe_state(SafeStateOptions o) {
  if (!o.config.empty()) {
    auto config = daemon::load_daemon_config(o.config);
    if (!config) return report(config.error());
    o.instrument.profile = config->profile;
  }
  auto inst = open_instrument(o.instrument, /*initialize=*/false);
  if (!inst) return report(inst.error());
  auto& devices = *inst->devices;
  // 1. Store the safe values before anything is connected: initialisation pushes them, and never the
  //    profile's settings (a laser enabled by the profile stays closed).
  (void)devices.apply_safe_state();
  // 2. Connect each device on its own: one that cannot be reached does not keep the others unsafe.
  std::map<std::string, std::string> unreachable;
  for (const auto& d : devices.devices()) {
    if (auto r = d->initialize(); !r) unreachable[d->name()] = r.error().describe();
  }
  // 3. Now connected: stop what moves and write every value again.
  const auto reports = devices.apply_safe_state();
  nlohmann::json out = nlohmann::json::array();
  int failed = 0;
  for (const auto& r : reports) {
    std::string error;
    if (auto it = unreachable.find(r.device); it != unreachable.end()) error = it->second;
    else if (r.error) error = r.error->describe();
    if (!error.empty()) ++failed;
    if (o.json) {
      out.push_back({{"device", r.device}, {"ok", error.empty()}, {"summary", r.describe()}, {"error", error}});
    } else if (error.empty()) {
      fmt::print("{}\n", r.describe());
    } else {
      fmt::print(stderr, "lithoscan: {}: NOT SAFE: {}\n", r.device, error);
    }
  }
  if (o.json) fmt::print("{}\n", nlohmann::json{{"instrument", inst->name}, {"devices", out}, {"failed", failed}}.dump(2));
  return failed == 0 ? kExitOk : kExitFailure;
}

const RegisterCommand registered_safety([](CLI::App& app, int& exit_code) {
  auto server = std::make_shared<ServerOptions>();
  auto* stop = app.add_subcommand("stop", "Stop all on lithoscand: live off, the run aborted, the queue held, the safe state");
  server->add_to(*stop);
  stop->callback([server, &exit_code] { exit_code = run_stop(*server); });

  auto o = std::make_shared<SafeStateOptions>();
  auto* safe = app.add_subcommand("safe-state", "Put an instrument in its safe state without lithoscand (after a crash)");
  o->instrument.add_to(*safe);
  safe->add_option("--config", o->config, "lithoscand's configuration file: use its profile (systemd's ExecStopPost=)")
      ->check(CLI::ExistingFile);
  safe->add_flag("--json", o->json, "Print JSON");
  safe->callback([o, &exit_code] { exit_code = run_safe_state(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
