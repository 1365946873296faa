// SPDX-License-Identifier: GPL-3.0-or-later
// The hand-off latencies a lithoscand run is made of, alone and beside neighbour processes (a timed
// run, not Google Benchmark): the throughput investigation of BENCHMARKS.md ("lithoscand under load").
//   1. condition-variable round trip between two threads (the engine's queues, the event hub);
//   2. write + fdatasync of a 256 KiB block (a slice of 256 x 256 x 2 channels x 16 bit) in the
//      storage folder;
//   3. parallel_for (core/parallel.hpp) of two blocks of ~8 ms of arithmetic, as the simulated
//      microscope renders a slice: about 8 ms when the second block gets the other core at once,
//      about 16 ms when it waits for it; and of two empty blocks (the hand-off alone);
// each back to back and with a pause between iterations (as in a run: the CPUs go idle between
// hand-offs), with --neighbour none | idle | busy | ticker (bench/neighbours.hpp).
//
//   build/release/bench/bench_wakeup [--neighbour idle] [--iterations 400] [--gap-us 2000] [--dir DIR]
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "lithoscan/core/parallel.hpp"
#include "neighbours.hpp"

namespace {

using Clock = std::chrono::steady_clock;

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5)];
}

void pause_for(int gap_us) {
  if (gap_us > 0) std::this_thread::sleep_for(std::chrono::microseconds(gap_us));
}

// Round trips ping -> pong -> ping through one mutex and two condition variables.
std::vector<double> ping_pong(int iterations, int gap_us) {
  std::mutex m;
  std::condition_variable to_b, to_a;
  int turn = 0;  // 0: nobody, 1: b's turn, 2: a's turn, -1: stop
  std::thread b([&] {
    std::unique_lock lock(m);
    while (true) {
      to_b.wait(lock, [&] { return turn == 1 || turn == -1; });
      if (turn == -1) return;
      turn = 2;
      to_a.notify_one();
    }
  });
  std::vector<double> out;
  for (int i = 0; i < iterations; ++i) {
    pause_for(gap_us);
    const auto t0 = Clock::now();
    {
      std::unique_lock lock(m);
      turn = 1;
      to_b.notify_one();
      to_a.wait(lock, [&] { return turn == 2; });
    }
    out.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
  }
  {
    std::lock_guard lock(m);
    turn = -1;
  }
  to_b.notify_one();
  b.join();
  return out;
}

std::vector<double> write_sync(const std::filesystem::path& dir, int iterations, int gap_us) {
  const auto file = dir / "bench_wakeup.tmp";
  const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
  if (fd < 0) {
    std::perror("bench_wakeup: open");
    std::exit(1);
  }
  std::vector<char> block(256 * 1024, 7);
  std::vector<double> out;
  for (int i = 0; i < iterations; ++i) {
    pause_for(gap_us);
    const auto t0 = Clock::now();
    if (::write(fd, block.data(), block.size()) != static_cast<ssize_t>(block.size()) || ::fdatasync(fd) != 0) {
      std::perror("bench_wakeup: write");
      std::exit(1);
    }
    out.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
  }
  ::close(fd);
  std::filesystem::remove(file);
  return out;
}

// ~8 ms of arithmetic on one core (calibrated once).
double spin(std::uint64_t n) {
  volatile double x = 1.0;
  for (std::uint64_t i = 0; i < n; ++i) x = x * 1.0000001 + 1e-9;
  return x;
}

double ms_of(std::uint64_t n) {
  const auto t0 = Clock::now();
  spin(n);
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// Iterations of spin() that take about 8 ms on one core (the fastest of five tries).
std::uint64_t calibrate() {
  std::uint64_t n = 1u << 16;
  while (ms_of(n) < 2.0) n *= 2;
  double best = 1e9;
  for (int i = 0; i < 5; ++i) best = std::min(best, ms_of(n));
  return static_cast<std::uint64_t>(static_cast<double>(n) * 8.0 / best);
}

std::vector<double> split_work(std::uint64_t n, int iterations, int gap_us) {
  std::vector<double> out;
  for (int i = 0; i < iterations; ++i) {
    pause_for(gap_us);
    const auto t0 = Clock::now();
    lithoscan::parallel_for(0, 2, [&](std::size_t) { spin(n); }, 2);
    out.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
  }
  return out;
}

void print(const char* what, const std::string& neighbour, int gap_us, const std::vector<double>& v) {
  fmt::print("{:<28} neighbour {:<6} gap {:>5} us: p50 {:8.1f} us  p90 {:8.1f} us  p99 {:8.1f} us  ({} samples)\n", what, neighbour,
             gap_us, quantile(v, 0.5), quantile(v, 0.9), quantile(v, 0.99), v.size());
}

}  // namespace

int main(int argc, char** argv) {
  std::string neighbour = "none";
  int iterations = 400, gap_us = 2000;
  std::filesystem::path dir = std::filesystem::temp_directory_path();
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--neighbour") neighbour = argv[i + 1];
    else if (k == "--iterations") iterations = std::atoi(argv[i + 1]);
    else if (k == "--gap-us") gap_us = std::atoi(argv[i + 1]);
    else if (k == "--dir") dir = argv[i + 1];
    else {
      fmt::print(stderr, "bench_wakeup: unknown option {}\n", k);
      return 2;
    }
  }
  if (!lithoscan::bench::is_neighbour_kind(neighbour) || iterations < 1) {
    fmt::print(stderr, "bench_wakeup: --neighbour none|idle|busy|ticker, --iterations >= 1\n");
    return 2;
  }
  lithoscan::bench::Neighbours neighbours(neighbour);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  print("condvar round trip", neighbour, 0, ping_pong(iterations, 0));
  print("condvar round trip", neighbour, gap_us, ping_pong(iterations, gap_us));
  print("write 256 KiB + fdatasync", neighbour, 0, write_sync(dir, iterations, 0));
  print("write 256 KiB + fdatasync", neighbour, gap_us, write_sync(dir, iterations, gap_us));
  const std::uint64_t n = calibrate();
  std::vector<double> one;
  for (int i = 0; i < iterations / 4; ++i) one.push_back(1000.0 * ms_of(n));
  print("one block of ~8 ms, 1 thread", neighbour, 0, one);
  print("parallel_for 2 x 8 ms", neighbour, 0, split_work(n, iterations / 4, 0));
  print("parallel_for 2 x 8 ms", neighbour, 10 * gap_us, split_work(n, iterations / 4, 10 * gap_us));
  print("parallel_for 2 x nothing", neighbour, 0, split_work(0, iterations, 0));
  return 0;
}
