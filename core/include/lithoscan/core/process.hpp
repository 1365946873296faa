// SPDX-License-Identifier: GPL-3.0-or-later
// Running another program and waiting for it: posix_spawn (PATH searched for a bare name), stdout and
// stderr captured into strings or appended to a log file, an optional deadline after which the child
// is killed. Used by the batch module (sbatch, squeue, scontrol and the task processes).
#pragma once

#include <chrono>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

struct CommandOptions {
  // When set, stdout and stderr are appended to this file instead of being captured.
  std::optional<std::filesystem::path> log_file;
  // Killed (SIGKILL) when it runs longer; zero = no limit.
  std::chrono::milliseconds timeout{0};
  // Extra environment entries NAME=value (the rest is inherited).
  std::vector<std::string> environment;
};

struct CommandResult {
  int exit_code = -1;    // the child's exit status, or -1 when killed by a signal
  int signal = 0;        // the signal that ended it (SIGKILL on a timeout)
  bool timed_out = false;
  std::string out, err;  // captured when no log_file
  double seconds = 0;
  [[nodiscard]] bool ok() const noexcept { return exit_code == 0; }
};

// Runs argv[0] (a path, or a name searched in PATH) with argv and waits. An error only when it could
// not be started (not found, not executable: Errc::not_found); a non-zero exit is a result.
Result<CommandResult> run_command(const std::vector<std::string>& argv, const CommandOptions& options = {});

// The program's path in PATH (or the path itself when it contains a '/'), if it exists and is executable.
std::optional<std::filesystem::path> find_program(const std::string& name);

// The last `lines` lines of a text (for log tails in messages).
std::string last_lines(const std::string& text, std::size_t lines);

}  // namespace lithoscan
