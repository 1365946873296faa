// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/memory.hpp"

#include <fstream>
#include <sstream>
#include <string>

namespace lithoscan {
namespace {

// A "Key:   123 kB" line of a /proc file, in bytes.
std::uint64_t proc_value_kb(const char* file, const std::string& key) {
  std::ifstream in(file);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) == 0) {
      std::istringstream ls(line.substr(key.size()));
      std::uint64_t kb = 0;
      ls >> kb;
      return kb * 1024;
    }
  }
  return 0;
}

}  // namespace

std::uint64_t peak_rss_bytes() { return proc_value_kb("/proc/self/status", "VmHWM:"); }

std::uint64_t resident_bytes() { return proc_value_kb("/proc/self/status", "VmRSS:"); }

std::uint64_t available_memory_bytes() { return proc_value_kb("/proc/meminfo", "MemAvailable:"); }

}  // namespace lithoscan
