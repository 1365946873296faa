// SPDX-License-Identifier: GPL-3.0-or-later
// What the fuzz harnesses share: the thin adaptor that hands a reader taking a path the fuzzer's bytes
// (an anonymous memory file, reopened through /proc/self/fd: no disk I/O, no temporary file left behind),
// and the one-time set-up (Lithoscan's loggers off, so that a rejected input costs no formatting).
#pragma once

#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>

#include "lithoscan/core/log.hpp"

namespace lithoscan::fuzz {

class MemFile {
 public:
  MemFile() : fd_(memfd_create("lithoscan-fuzz", 0)) {
    if (fd_ < 0) std::abort();
  }
  MemFile(const MemFile&) = delete;
  MemFile& operator=(const MemFile&) = delete;
  ~MemFile() { close(fd_); }

  // Replaces the file's contents with data[0, size) and returns a path that opens it.
  std::filesystem::path hold(const std::uint8_t* data, std::size_t size) {
    if (ftruncate(fd_, 0) != 0) std::abort();
    std::size_t done = 0;
    while (done < size) {
      const ssize_t n = pwrite(fd_, data + done, size - done, static_cast<off_t>(done));
      if (n <= 0) std::abort();
      done += static_cast<std::size_t>(n);
    }
    return "/proc/self/fd/" + std::to_string(fd_);
  }

 private:
  int fd_;
};

// One MemFile per process (the harness runs one input at a time).
inline std::filesystem::path as_file(const std::uint8_t* data, std::size_t size) {
  static MemFile file;
  static const bool quiet = log::set_level("off");
  (void)quiet;
  return file.hold(data, size);
}

inline std::string_view as_text(const std::uint8_t* data, std::size_t size) {
  static const bool quiet = log::set_level("off");
  (void)quiet;
  return {reinterpret_cast<const char*>(data), size};
}

}  // namespace lithoscan::fuzz
