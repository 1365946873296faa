// SPDX-License-Identifier: GPL-3.0-or-later
// Durable file helpers: whole-file writes that survive a crash (write a temporary, fsync, rename, fsync
// the directory), so run.json and reports are either the old or the new version, never half of one.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

// Replaces `file` atomically with `contents`.
Result<void> write_file_atomic(const std::filesystem::path& file, std::string_view contents);

// The same for contents written piece by piece (a large model from a reused buffer): the pieces go to
// FILE.tmp; commit() fsyncs it, renames it over `file` and fsyncs the directory. Destroyed without
// commit(), the temporary is removed and `file` is untouched.
class AtomicFile {
 public:
  static Result<AtomicFile> create(const std::filesystem::path& file);
  AtomicFile(AtomicFile&& other) noexcept;
  AtomicFile& operator=(AtomicFile&&) = delete;
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile();
  Result<void> write(std::string_view bytes);
  Result<void> commit();

 private:
  AtomicFile() = default;
  std::filesystem::path file_, tmp_;
  int fd_ = -1;
};

// Reads a whole file.
Result<std::string> read_file(const std::filesystem::path& file);

// fsync of a directory (after creating or renaming entries in it).
Result<void> sync_directory(const std::filesystem::path& dir);

// Free bytes on the file system that holds `path` (or its nearest existing parent).
Result<std::uint64_t> free_disk_bytes(const std::filesystem::path& path);

// ISO 8601 UTC with milliseconds: 2026-12-14T17:09:00.123Z
std::string utc_timestamp(std::chrono::system_clock::time_point t);

}  // namespace lithoscan
