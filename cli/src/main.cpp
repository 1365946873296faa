// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan: the command-line client. Instrument commands (devices, acquire) and, as processing lands,
// the offline processing commands; each lives in its own cmd_*.cpp and registers itself.
#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/core/huge_pages.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/version.hpp"

int main(int argc, char** argv) {
  using namespace lithoscan;
  log::init_from_environment();
  CLI::App app{"lithoscan: acquisition and 3D processing for rock imaging instruments"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string(kVersion));
  std::string level;
  app.add_option("--log-level", level, "trace, debug, info, warn, error or off (default: info, or LITHOSCAN_LOG_LEVEL)");
  app.parse_complete_callback([&] {
    if (!level.empty() && !log::set_level(level)) {
      throw CLI::ValidationError("--log-level", "unknown level '" + level + "'");
    }
    // The commands that process data re-execute once with huge pages for the allocator
    // (core/huge_pages.hpp); the client commands are short and would only pay a second start.
    for (const char* heavy : {"reconstruct", "tunnel", "traces", "sets", "scan", "acquire", "process", "convert", "stitch"}) {
      if (app.got_subcommand(heavy)) use_huge_pages(argv);
    }
  });
  int exit_code = cli::kExitOk;
  for (const auto& add : cli::commands()) add(app, exit_code);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? cli::kExitOk : cli::kExitBadInput;
  }
  return exit_code;
}
