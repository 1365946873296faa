// SPDX-License-Identifier: GPL-3.0-or-later
// Shared pieces of the lithoscan commands: exit codes, error printing, opening an instrument from
// --profile or --sim, and a progress bar for long work (stderr; a line per 10 % when not a terminal).
#pragma once

#include <chrono>
#include <csignal>
#include <filesystem>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>

#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan::cli {

// Exit codes: 0 ok, 1 runtime failure, 2 bad input.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;
inline constexpr int kExitBadInput = 2;

// Prints "lithoscan: <message>" to stderr and returns the exit code for the error.
int report(const Error& error);

// A command registers its subcommand; its callback stores the exit code in `exit_code`.
using CommandAdder = std::function<void(CLI::App& app, int& exit_code)>;
std::vector<CommandAdder>& commands();
struct RegisterCommand {
  explicit RegisterCommand(CommandAdder adder) { commands().push_back(std::move(adder)); }
};

// Options shared by commands that open an instrument.
struct InstrumentOptions {
  std::string profile;
  bool sim = false;
  void add_to(CLI::App& cmd);
};
Result<acquisition::Instrument> open_instrument(const InstrumentOptions& options, bool initialize = true);

// While alive, SIGINT and SIGTERM call `on_interrupt` once (from a watcher thread, so it may lock and
// log); the previous handlers are restored on destruction. For commands that stop a run cleanly.
class InterruptWatcher {
 public:
  explicit InterruptWatcher(std::function<void()> on_interrupt);
  ~InterruptWatcher();
  InterruptWatcher(const InterruptWatcher&) = delete;
  InterruptWatcher& operator=(const InterruptWatcher&) = delete;

 private:
  using Handler = void (*)(int);
  Handler previous_int_ = SIG_DFL, previous_term_ = SIG_DFL;
  std::jthread watcher_;
};

// "  path (1.2 MB)" per file, after a "Wrote:" line.
void print_files(const std::vector<std::filesystem::path>& files);

class ProgressBar {
 public:
  ProgressBar(std::string label, std::uint64_t total, bool enabled = true);
  void update(std::uint64_t done, const std::string& detail = {});
  void finish(const std::string& detail = {});

 private:
  void draw(bool final, const std::string& detail);
  std::string label_;
  std::uint64_t total_;
  std::uint64_t done_ = 0;
  bool enabled_;
  bool tty_;
  int last_decile_ = -1;
  std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();
};

}  // namespace lithoscan::cli
