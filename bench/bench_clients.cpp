// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand with many clients (issue 19's target; a timed run, not Google Benchmark): a real daemon on a
// loopback port, and in this process
//   1. the baseline: N sequential GET /healthz on one keep-alive connection, nothing else open;
//   2. the same N while I idle TCP connections (connected, nothing sent), S event streams
//      (GET /api/v1/live/events, each on its own connection) and P pollers (GET /api/v1/runs, D ms apart)
//      are open;
//   3. the same again after a z-stack run has started (the streams and pollers stay).
// Prints /healthz p50/p99 of each phase, the daemon's threads and resident memory, and requests that
// failed. The target: p99 <= 50 ms in phase 2 with I = 200, S = 200, P = 50.
//
//   build/release/bench/bench_clients [--idle 200] [--streams 200] [--pollers 50] [--interval-ms 100]
//                                     [--requests 1000] [--repeat 3]
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <fstream>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "daemon_support.hpp"

using namespace lithoscan;
using Clock = std::chrono::steady_clock;

namespace {

struct Args {
  int idle = 200, streams = 200, pollers = 50, interval_ms = 100, requests = 1000, repeat = 3;
};

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5)];
}

long proc_status(pid_t pid, const std::string& field) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string key;
  while (in >> key) {
    if (key == field + ":") {
      long v = 0;
      in >> v;
      return v;
    }
    std::getline(in, key);
  }
  return -1;
}

struct Phase {
  std::vector<double> ms;
  int failed = 0;
};

Phase healthz(const test::Daemon& d, int n) {
  Phase p;
  auto c = d.client();
  c.set_keep_alive(true);
  for (int i = 0; i < n; ++i) {
    const auto t0 = Clock::now();
    auto r = c.Get("/healthz");
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (!r || r->status != 200) {
      ++p.failed;
      continue;
    }
    p.ms.push_back(ms);
  }
  return p;
}

}  // namespace

int main(int argc, char** argv) {
  Args a;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    const int v = std::atoi(argv[i + 1]);
    if (k == "--idle") a.idle = v;
    else if (k == "--streams") a.streams = v;
    else if (k == "--pollers") a.pollers = v;
    else if (k == "--interval-ms") a.interval_ms = v;
    else if (k == "--requests") a.requests = v;
    else if (k == "--repeat") a.repeat = v;
    else {
      fmt::print(stderr, "bench_clients: unknown option {}\n", k);
      return 2;
    }
  }
  test::TempDir dir;
  // The bench's clients all come from 127.0.0.1: the per-client stream limit is raised for it.
  test::write_text(dir / "lithoscand.yaml",
                   fmt::format("limits: {{max_connections: 1024, max_streams: {}, max_streams_per_client: {}}}\n",
                               std::max(256, a.streams + 16), std::max(256, a.streams + 16)));
  test::Daemon d(dir / "runs", test::write_profile(dir.path()), {"--config", (dir / "lithoscand.yaml").string()});
  if (!d.start()) {
    fmt::print(stderr, "bench_clients: the daemon did not start:\n{}\n", d.log());
    return 1;
  }
  std::vector<double> p99_base, p99_loaded, p99_run, p50_base, p50_loaded, p50_run;
  int failed = 0;
  long threads_loaded = 0, rss_loaded = 0;
  for (int rep = 0; rep < a.repeat; ++rep) {
    auto base = healthz(d, a.requests);
    failed += base.failed;
    p50_base.push_back(quantile(base.ms, 0.5));
    p99_base.push_back(quantile(base.ms, 0.99));

    std::vector<int> idle;
    for (int i = 0; i < a.idle; ++i) {
      if (int fd = test::loopback_connect(d.port()); fd >= 0) idle.push_back(fd);
    }
    std::atomic<bool> stop{false};
    std::atomic<int> streams_open{0}, poll_failed{0};
    std::vector<std::thread> clients;
    for (int s = 0; s < a.streams; ++s) {
      clients.emplace_back([&] {
        auto c = d.client();
        c.set_read_timeout(30, 0);
        bool counted = false;
        while (!stop.load()) {
          c.Get("/api/v1/live/events", [&](const char*, std::size_t) {
            if (!counted) {
              counted = true;
              streams_open.fetch_add(1);
            }
            return !stop.load();
          });
        }
      });
    }
    for (int p = 0; p < a.pollers; ++p) {
      clients.emplace_back([&] {
        auto c = d.client();
        c.set_keep_alive(true);
        while (!stop.load()) {
          auto r = c.Get("/api/v1/runs");
          if (!r || r->status != 200) poll_failed.fetch_add(1);
          std::this_thread::sleep_for(std::chrono::milliseconds(a.interval_ms));
        }
      });
    }
    for (int i = 0; i < 500 && streams_open.load() < a.streams; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(20));
    auto loaded = healthz(d, a.requests);
    failed += loaded.failed;
    p50_loaded.push_back(quantile(loaded.ms, 0.5));
    p99_loaded.push_back(quantile(loaded.ms, 0.99));
    threads_loaded = proc_status(d.pid(), "Threads");
    rss_loaded = proc_status(d.pid(), "VmRSS");

    // A run going beside them.
    auto c = d.client();
    const std::string id = test::submit(c, test::plan_json(400, 256, {"fluorescence", "reflection"}, {"summary"}, 0.0));
    auto during = healthz(d, a.requests);
    failed += during.failed;
    p50_run.push_back(quantile(during.ms, 0.5));
    p99_run.push_back(quantile(during.ms, 0.99));
    if (!id.empty()) test::wait_run(c, id, test::is_final);

    stop = true;
    for (int fd : idle) ::close(fd);
    for (auto& t : clients) t.join();
    fmt::print("repeat {}: streams open {}/{}, idle {}/{}, poller failures {}; healthz p50/p99 ms: alone {:.2f}/{:.2f}, "
               "loaded {:.2f}/{:.2f}, loaded + run {:.2f}/{:.2f}; daemon threads {}, RSS {} MiB\n",
               rep + 1, streams_open.load(), a.streams, idle.size(), a.idle, poll_failed.load(), p50_base.back(), p99_base.back(),
               p50_loaded.back(), p99_loaded.back(), p50_run.back(), p99_run.back(), threads_loaded, rss_loaded / 1024);
    std::fflush(stdout);
    std::this_thread::sleep_for(std::chrono::seconds(6));  // idle threads past keep-alive end
  }
  auto med = [](std::vector<double> v) { return quantile(std::move(v), 0.5); };
  fmt::print("bench_clients: {} repeats of {} /healthz; idle {}, streams {}, pollers {} every {} ms. Median p99: alone {:.2f} ms, "
             "loaded {:.2f} ms ({:.1f}x), loaded + run {:.2f} ms; median p50: {:.2f} / {:.2f} / {:.2f} ms; failed requests {}\n",
             a.repeat, a.requests, a.idle, a.streams, a.pollers, a.interval_ms, med(p99_base), med(p99_loaded),
             med(p99_loaded) / std::max(med(p99_base), 1e-9), med(p99_run), med(p50_base), med(p50_loaded), med(p50_run), failed);
  return failed == 0 ? 0 : 1;
}
