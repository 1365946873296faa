// SPDX-License-Identifier: GPL-3.0-or-later
// Neighbour processes for the throughput investigation of bench_daemon and bench_wakeup: one per online
// core, started for the lifetime of the object and killed (by their pids) at its end. `idle` spins at
// SCHED_IDLE (it runs only when nothing else wants the core: the vCPU never halts, yet the benchmark
// loses no CPU time to it), `busy` spins at normal priority (it competes), `ticker` sleeps 1 ms in a
// loop (frequent short wake-ups without work). Called from the benchmark's main thread.
#pragma once

#include <sched.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

namespace lithoscan::bench {

inline bool is_neighbour_kind(const std::string& kind) {
  return kind == "none" || kind == "idle" || kind == "busy" || kind == "ticker";
}

class Neighbours {
 public:
  explicit Neighbours(const std::string& kind) {
    if (kind == "none") return;
    const long cores = std::max(1L, ::sysconf(_SC_NPROCESSORS_ONLN));
    for (long i = 0; i < cores; ++i) {
      const pid_t pid = ::fork();
      if (pid == 0) {
        if (kind == "idle") {
          sched_param p{};
          p.sched_priority = 0;
          if (::sched_setscheduler(0, SCHED_IDLE, &p) != 0) std::_Exit(3);
        }
        volatile std::uint64_t spin = 0;
        while (true) {
          if (kind == "ticker") std::this_thread::sleep_for(std::chrono::milliseconds(1));
          else spin = spin + 1;
        }
      }
      if (pid > 0) pids_.push_back(pid);
    }
  }
  ~Neighbours() {
    for (pid_t p : pids_) ::kill(p, SIGKILL);
    for (pid_t p : pids_) ::waitpid(p, nullptr, 0);
  }
  Neighbours(const Neighbours&) = delete;
  Neighbours& operator=(const Neighbours&) = delete;

 private:
  std::vector<pid_t> pids_;
};

}  // namespace lithoscan::bench
