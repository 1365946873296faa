// SPDX-License-Identifier: GPL-3.0-or-later
// Helpers for tests: a temporary folder that removes itself, paths to the source tree and the CLI,
// running a command and capturing its output.
#pragma once

#include <filesystem>
#include <string>

#include <nlohmann/json_fwd.hpp>

namespace lithoscan::test {

class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }
  [[nodiscard]] std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

std::filesystem::path source_dir();
// A file of tests/data.
inline std::filesystem::path data_file(const std::string& name) { return source_dir() / "tests/data" / name; }
std::filesystem::path cli_path();

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};
// Runs `command` through /bin/sh (arguments are the test's own, never user data).
CommandResult run(const std::string& command);

void write_text(const std::filesystem::path& file, const std::string& text);
// The whole file as bytes (empty when it cannot be read).
std::string read_text(const std::filesystem::path& file);
// A JSON file, parsed (throws, failing the test, when it is not JSON).
nlohmann::json read_json(const std::filesystem::path& file);
// A path in single quotes for run()'s /bin/sh (the tests' own paths hold no single quote).
inline std::string quote(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

}  // namespace lithoscan::test
