// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/huge_pages.hpp"

#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <string>
#include <string_view>

namespace lithoscan {
namespace {

constexpr std::string_view kTunable = "glibc.malloc.hugetlb";
// Added beside it (each unless GLIBC_TUNABLES already names it): one arena for every thread, whose heap
// glibc asks huge pages for (the threads' own 64 MiB arenas are not, and were faulted in and trimmed page
// by page), and a fixed 32 MiB mmap threshold, so that per-slice buffers (2.3 MB at 753 x 753, 16 MB at
// 2048 x 2048) are reused from the heap and only the large arrays are mapped on their own. On the
// paper's stack: 101 k -> 13 k page faults, 9.96 -> 9.50 s (BENCHMARKS.md "One arena").
constexpr std::string_view kBeside[] = {"glibc.malloc.arena_max=1", "glibc.malloc.mmap_threshold=33554432"};

bool sanitized() {
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
  return true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer) || __has_feature(memory_sanitizer)
  return true;
#else
  return false;
#endif
#else
  return false;
#endif
}

bool glibc_has_tunable() {
#if defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 35))
  return true;
#else
  return false;
#endif
}

// "always [madvise] never": huge pages are possible unless the bracketed choice is never.
bool kernel_allows_huge_pages() {
  std::ifstream in("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string line;
  if (!std::getline(in, line)) return false;
  return line.find("[never]") == std::string::npos && line.find('[') != std::string::npos;
}

std::string_view env(const char* name) {
  const char* v = std::getenv(name);
  return v ? std::string_view(v) : std::string_view{};
}

}  // namespace

std::string allocator_tunables(std::string_view existing) {
  std::string value(existing);
  auto add = [&](std::string_view setting) {
    if (existing.find(setting.substr(0, setting.find('=') + 1)) != std::string_view::npos) return;  // the caller's own
    if (!value.empty()) value += ':';
    value += setting;
  };
  add("glibc.malloc.hugetlb=1");
  for (auto setting : kBeside) add(setting);
  return value;
}

void use_huge_pages(char** argv) noexcept {
  try {
    if (env("LITHOSCAN_HUGE_PAGES") == "0" || sanitized() || !glibc_has_tunable()) return;
    const std::string tunables(env("GLIBC_TUNABLES"));  // a copy: setenv may free the original
    if (tunables.find(kTunable) != std::string::npos) return;
    if (env("LD_PRELOAD").find("vgpreload") != std::string_view::npos) return;  // valgrind
    if (!kernel_allows_huge_pages()) return;
    const std::string value = allocator_tunables(tunables);
    if (setenv("GLIBC_TUNABLES", value.c_str(), 1) != 0) return;
    execv("/proc/self/exe", argv);
    // Still here: the re-execution failed (no /proc, say). Go on without huge pages, with
    // GLIBC_TUNABLES as it was.
    if (tunables.empty()) {
      unsetenv("GLIBC_TUNABLES");
    } else {
      setenv("GLIBC_TUNABLES", tunables.c_str(), 1);
    }
  } catch (...) {
    // std::string allocation failed before anything changed: go on as we are.
  }
}

}  // namespace lithoscan
