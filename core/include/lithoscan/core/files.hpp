// SPDX-License-Identifier: GPL-3.0-or-later
// Durable file helpers: whole-file writes that survive a crash (write a temporary, fsync, rename, fsync
// the directory), so run.json and reports are either the old or the new version, never half of one.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>
#include <utility>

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
  // The next piece after those write() wrote before.
  Result<void> write(std::string_view bytes);
  // `bytes` at `offset` of the temporary (pwrite; the end of the file moves only if it grows): a file
  // whose layout is known from its counts can be written out of order. When `bytes` sits in memory at
  // the same place in a kDirectAlignment block as `offset` does in the file (DirectBuffer::place gives
  // such memory), the whole blocks inside it go straight to the device (O_DIRECT: no copy into the page
  // cache, and the fsync of commit() has them already) and only the partial blocks at its ends through
  // the page cache. Where the file system refuses O_DIRECT (tmpfs), everything goes through the cache.
  Result<void> write_at(std::uint64_t offset, std::string_view bytes);
  static constexpr std::size_t kDirectAlignment = 4096;
  // Bytes that went to the device with O_DIRECT so far.
  [[nodiscard]] std::uint64_t direct_bytes() const noexcept { return direct_bytes_; }
  // Asks the kernel to start writing [offset, offset + length) to the device now (sync_file_range's
  // SYNC_FILE_RANGE_WRITE): a hint that lets the device work while the caller computes what comes
  // next. It guarantees nothing (commit() does); it may block while the device queue is full.
  void start_writeback(std::uint64_t offset, std::uint64_t length);
  Result<void> commit();

 private:
  AtomicFile() = default;
  Result<void> pwrite_all(int fd, std::uint64_t offset, std::string_view bytes);
  std::filesystem::path file_, tmp_;
  int fd_ = -1;
  int direct_fd_ = -2;  // -2: not opened yet; -1: O_DIRECT refused
  std::uint64_t direct_bytes_ = 0;
  std::uint64_t appended_ = 0;  // where write()'s next piece goes
};

// Memory for rows meant for AtomicFile::write_at(offset, ...): `size` bytes from data(), placed so that
// data() is at offset's place in a kDirectAlignment block. Reused across calls to place().
class DirectBuffer {
 public:
  DirectBuffer() = default;
  DirectBuffer(const DirectBuffer&) = delete;
  DirectBuffer& operator=(const DirectBuffer&) = delete;
  ~DirectBuffer();
  char* place(std::uint64_t offset, std::size_t size);

 private:
  char* memory_ = nullptr;
  std::size_t capacity_ = 0;
};

// Reads a whole file.
Result<std::string> read_file(const std::filesystem::path& file);

// fsync of a directory (after creating or renaming entries in it).
Result<void> sync_directory(const std::filesystem::path& dir);

// Free bytes on the file system that holds `path` (or its nearest existing parent).
Result<std::uint64_t> free_disk_bytes(const std::filesystem::path& path);

// ISO 8601 UTC with milliseconds: 2026-12-14T17:09:00.123Z
std::string utc_timestamp(std::chrono::system_clock::time_point t);

// An exclusive advisory lock (flock) on a file, held while the object lives; the kernel drops it when
// the process dies, so a crashed writer never leaves a run locked. A run's engine holds <run>/run.lock
// while it writes; `lithoscan process` takes the same lock before re-running steps on the folder.
class FileLock {
 public:
  FileLock() = default;
  FileLock(FileLock&& other) noexcept : fd_(std::exchange(other.fd_, -1)) {}
  FileLock& operator=(FileLock&& other) noexcept;
  FileLock(const FileLock&) = delete;
  FileLock& operator=(const FileLock&) = delete;
  ~FileLock();
  [[nodiscard]] bool held() const noexcept { return fd_ >= 0; }

 private:
  friend Result<FileLock> try_lock_file(const std::filesystem::path& file);
  explicit FileLock(int fd) : fd_(fd) {}
  int fd_ = -1;
};
// Creates `file` if needed and locks it without waiting; Errc::busy when another process holds it.
Result<FileLock> try_lock_file(const std::filesystem::path& file);

}  // namespace lithoscan
