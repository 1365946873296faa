// SPDX-License-Identifier: GPL-3.0-or-later
// What fresh memory costs on this machine: maps --mib MiB of anonymous memory (with MADV_HUGEPAGE or
// MADV_NOHUGEPAGE), times the first write over it (every page faulted in) and a second write (the
// pages present), and unmaps it; --rounds times in one process, so the later rounds may get pages the
// kernel has just had back. A timed run, not Google Benchmark (BENCHMARKS.md, "One arena").
//   build/release/bench/bench_fresh_memory [--mib 1024] [--rounds 3]
#include <sys/mman.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <string>

#include <fmt/core.h>

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

int run(std::size_t bytes, int rounds, bool huge) {
  for (int r = 0; r < rounds; ++r) {
    void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) {
      std::perror("bench_fresh_memory: mmap");
      return 1;
    }
    madvise(p, bytes, huge ? MADV_HUGEPAGE : MADV_NOHUGEPAGE);
    auto t0 = std::chrono::steady_clock::now();
    std::memset(p, 1, bytes);
    const double first = seconds_since(t0);
    t0 = std::chrono::steady_clock::now();
    std::memset(p, 2, bytes);
    const double second = seconds_since(t0);
    const double gib = static_cast<double>(bytes) / (1024.0 * 1024.0 * 1024.0);
    fmt::print("{:<11} round {}: first write {:.3f} s ({:.2f} s per GiB), second write {:.3f} s\n", huge ? "huge pages" : "4 KiB pages", r + 1,
               first, first / gib, second);
    munmap(p, bytes);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::size_t mib = 1024;
  int rounds = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--mib") {
      mib = std::strtoul(argv[i + 1], nullptr, 10);
    } else if (k == "--rounds") {
      rounds = std::atoi(argv[i + 1]);
    } else {
      fmt::print(stderr, "bench_fresh_memory: unknown option {}\n", k);
      return 2;
    }
  }
  if (mib == 0 || rounds < 1) {
    fmt::print(stderr, "bench_fresh_memory: --mib >= 1, --rounds >= 1\n");
    return 2;
  }
  const std::size_t bytes = mib * 1024 * 1024;
  if (const int rc = run(bytes, rounds, true); rc != 0) return rc;
  return run(bytes, rounds, false);
}
