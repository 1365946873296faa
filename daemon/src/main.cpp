// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand: the acquisition daemon. Operates one instrument, queues and runs plans unattended, stores
// every slice durably, processes slices as they are stored, and serves the HTTP/JSON API.
//   lithoscand --config config/lithoscand.yaml [--listen 127.0.0.1:PORT] [--storage DIR]
// SIGTERM or SIGINT: the slice (or laser-scan sector) in progress is finished and stored, the run is marked interrupted (and
// resumed at the next start), then the daemon exits 0.
#include <signal.h>
#include <sys/resource.h>

#include <csignal>

#include <cstdio>
#include <cstdlib>
#include <thread>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/core/crash_point.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/huge_pages.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/daemon/api.hpp"
#include "lithoscan/daemon/manager.hpp"
#include "watchdog.hpp"

namespace {

int die(const lithoscan::Error& e) {
  fmt::print(stderr, "lithoscand: {}\n", e.message);
  return lithoscan::exit_code(e.code) == 2 ? 2 : 1;
}

}  // namespace

namespace {
// Every connection is a file descriptor: limits.max_connections (1024 by default) and the run files
// need more than the usual soft limit of 1024, so the soft limit is raised to the hard one.
void raise_open_files_limit() {
  rlimit r{};
  if (::getrlimit(RLIMIT_NOFILE, &r) == 0 && r.rlim_cur < r.rlim_max) {
    r.rlim_cur = r.rlim_max;
    ::setrlimit(RLIMIT_NOFILE, &r);
  }
}
}  // namespace

int main(int argc, char** argv) {
  using namespace lithoscan;
  use_huge_pages(argv);  // may re-execute the program once (core/huge_pages.hpp)
  log::init_from_environment();
  if (!crash::arm_from_environment()) return 2;  // (tests only: core/crash_point.hpp)
  CLI::App app{"lithoscand: the Lithoscan acquisition daemon"};
  app.set_version_flag("--version", std::string(kVersion));
  std::string config_file, listen, storage, profile, port_file, level;
  app.add_option("--config", config_file, "Daemon configuration (YAML), e.g. config/lithoscand.yaml");
  app.add_option("--listen", listen, "host:port to serve the API on (port 0: any free port); overrides the file");
  app.add_option("--storage", storage, "Folder for run folders and the run store; overrides the file");
  app.add_option("--profile", profile, "Instrument profile (YAML); overrides the file");
  app.add_option("--port-file", port_file, "Write the port actually bound to this file (for --listen HOST:0)");
  app.add_option("--log-level", level, "trace, debug, info, warn, error or off");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  if (!level.empty() && !log::set_level(level)) return die(Error{Errc::invalid_argument, fmt::format("--log-level: unknown level '{}'", level)});

  daemon::DaemonConfig config;
  raise_open_files_limit();
  if (!config_file.empty()) {
    auto c = daemon::load_daemon_config(config_file);
    if (!c) return die(c.error());
    config = *c;
  }
  if (!listen.empty()) {
    auto hp = daemon::parse_listen(listen);
    if (!hp) return die(hp.error().with_context("--listen"));
    config.host = hp->first;
    config.port = hp->second;
  }
  if (!storage.empty()) config.storage = storage;
  if (!profile.empty()) config.profile = profile;
  if (const char* t = std::getenv("LITHOSCAND_TOKEN"); t && *t) config.token = t;
  if (auto ok = daemon::check_config(config); !ok) return die(ok.error());

  Result<ConfigNode> profile_doc = config.profile.empty()
                                       ? parse_config(acquisition::builtin_sim_confocal_profile(), "built-in sim-confocal profile")
                                       : load_config_file(config.profile);
  if (!profile_doc) return die(profile_doc.error());

  // Signals are taken by sigwait() below, never by a handler on some worker thread.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  std::signal(SIGPIPE, SIG_IGN);

  auto log = log::get("daemon");
  auto manager = daemon::RunManager::create(config, *profile_doc, processing::register_processing_steps);
  if (!manager) return die(manager.error());
  daemon::ApiServer api(**manager, config);
  auto port = api.bind();
  if (!port) return die(port.error());
  if (!port_file.empty()) {
    if (auto r = write_file_atomic(port_file, fmt::format("{}\n", *port)); !r) return die(r.error());
  }
  const bool v6 = config.host.find(':') != std::string::npos;
  fmt::print("lithoscand: listening on {}://{}{}{}:{} (storage {}){}\n", config.tls_cert.empty() ? "http" : "https", v6 ? "[" : "",
             config.host, v6 ? "]" : "", *port,
             config.storage.string(), config.token.empty() ? "" : ", bearer token required");
  std::fflush(stdout);
  (*manager)->start();
  std::thread server([&api] { api.listen(); });
  daemon::Watchdog::notify_ready();
  auto watchdog = std::make_unique<daemon::Watchdog>(**manager, config.host, *port, !config.tls_cert.empty());

  int sig = 0;
  sigwait(&signals, &sig);
  log->info("{} received: finishing the slice or sector in progress and stopping", sig == SIGTERM ? "SIGTERM" : "SIGINT");
  daemon::Watchdog::notify_stopping();
  watchdog.reset();
  (*manager)->shutdown();
  api.stop();
  server.join();
  manager->reset();
  log->info("stopped");
  return 0;
}
