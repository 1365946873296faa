// SPDX-License-Identifier: GPL-3.0-or-later
// What console-like stream clients cost an acquisition (issue 18's target: ten loopback stream clients at
// the frame rate cost a z-stack at time scale 0 no more than 5 % of its throughput). A timed run, not
// Google Benchmark: a real lithoscand on a loopback port runs the same z-stack plan, alternately with no
// client and with N clients. Each client does what the console does during a run: it follows the run's
// event stream (GET /api/v1/runs/ID/events) and, for every stored slice announced, fetches the newest
// slice as PNG (GET /api/v1/live.png), one fetch at a time, the newest announcement winning while one
// is in flight. The throughput is the run's slices over its acquisition wall time (run.json's
// wall_s); the figure is the median over the repeats of each, and their ratio. The clients share the
// daemon's 2 cores, so their own CPU counts: --reader says how they read the PNGs (see FrameArgs).
//
//   build/release/bench/bench_frame_clients [--clients 10] [--slices 200] [--format 512] [--repeat 3]
//                                           [--reader lean|httplib]
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <charconv>
#include <mutex>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "daemon_support.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

struct FrameArgs {
  int clients = 10, slices = 200, format = 512, repeat = 3;
  // --reader lean (the default): the fetches on a plain socket that reads what it has, 256 kB at a time,
  // as a browser's network stack does; --reader httplib: cpp-httplib's client.
  bool lean = true;
};

// One keep-alive connection that GETs a path and reads the whole answer with large reads (httplib's
// client reads 4 kB at a time with a poll before each: on this VM its syscalls, not the daemon, were
// most of what ten clients cost). True for a 200 with its body read to the end.
class LeanGetter {
 public:
  explicit LeanGetter(int port) : port_(port), buffer_(256 * 1024) {}
  ~LeanGetter() { close_socket(); }
  LeanGetter(const LeanGetter&) = delete;
  LeanGetter& operator=(const LeanGetter&) = delete;
  bool get(const std::string& path) {
    if (fd_ < 0 && !connect_socket()) return false;
    const std::string request = "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: keep-alive\r\n\r\n";
    if (::send(fd_, request.data(), request.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(request.size())) return fail();
    std::string head;
    std::size_t body_have = 0;
    for (;;) {
      const ssize_t n = ::recv(fd_, buffer_.data(), buffer_.size(), 0);
      if (n <= 0) return fail();
      head.append(buffer_.data(), static_cast<std::size_t>(n));
      if (const auto end = head.find("\r\n\r\n"); end != std::string::npos) {
        body_have = head.size() - end - 4;
        head.resize(end);
        break;
      }
    }
    const bool ok = head.compare(0, 12, "HTTP/1.1 200") == 0;
    std::size_t length = 0;
    for (auto& c : head) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    const auto at = head.find("content-length:");
    if (at == std::string::npos) return fail();
    const char* p = head.c_str() + at + 15;
    while (*p == ' ') ++p;
    std::from_chars(p, head.c_str() + head.size(), length);
    while (body_have < length) {
      const ssize_t n = ::recv(fd_, buffer_.data(), std::min(buffer_.size(), length - body_have), 0);
      if (n <= 0) return fail();
      body_have += static_cast<std::size_t>(n);
    }
    return ok;
  }

 private:
  bool connect_socket() {
    fd_ = test::loopback_connect(port_);
    return fd_ >= 0;
  }
  bool fail() {
    close_socket();
    return false;
  }
  void close_socket() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  int port_;
  int fd_ = -1;
  std::vector<char> buffer_;
};

double frame_median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

struct RunFigures {
  double slices_per_s = 0.0;
  long pngs = 0, png_failed = 0, announced = 0;
  int stored = 0;
  std::string state;
};

// One run of the plan with `clients` console-like clients following it.
RunFigures frame_run(const test::Daemon& d, const FrameArgs& a, int clients) {
  auto c = d.client();
  c.set_read_timeout(120, 0);
  RunFigures f;
  const std::string id = test::submit(c, test::plan_json(a.slices, a.format, {"fluorescence"}, {"summary"}, 0.0));
  if (id.empty()) return f;
  std::atomic<bool> stop{false};
  std::atomic<long> pngs{0}, failed{0}, announced{0};
  std::vector<std::thread> threads;
  for (int i = 0; i < clients; ++i) {
    threads.emplace_back([&] {
      // The fetcher: newest announcement wins while a fetch is in flight.
      std::mutex m;
      std::condition_variable cv;
      long wanted = 0, fetched = 0;
      bool ended = false;
      std::thread fetcher([&] {
        auto pc = d.client();
        pc.set_keep_alive(true);
        LeanGetter lean(d.port());
        const std::string path = "/api/v1/live.png?channel=fluorescence";
        while (true) {
          {
            std::unique_lock lock(m);
            cv.wait(lock, [&] { return wanted > fetched || ended; });
            if (wanted <= fetched) return;
            fetched = wanted;
          }
          bool got = false;
          if (a.lean) {
            got = lean.get(path);
          } else {
            auto r = pc.Get(path);
            got = r && r->status == 200;
          }
          (got ? pngs : failed).fetch_add(1);
        }
      });
      auto sc = d.client();
      sc.set_read_timeout(120, 0);
      std::string buffer;
      sc.Get("/api/v1/runs/" + id + "/events", [&](const char* data, std::size_t n) {
        buffer.append(data, n);
        for (std::size_t p; (p = buffer.find("\n\n")) != std::string::npos;) {
          const std::string message = buffer.substr(0, p);
          buffer.erase(0, p + 2);
          if (message.find("event: event") != std::string::npos) {
            announced.fetch_add(1);
            std::lock_guard lock(m);
            ++wanted;
            cv.notify_one();
          }
        }
        return !stop.load();
      });
      {
        std::lock_guard lock(m);
        ended = true;
      }
      cv.notify_one();
      fetcher.join();
    });
  }
  const auto run = test::wait_run(c, id, test::is_final, std::chrono::seconds(600));
  stop = true;
  for (auto& t : threads) t.join();
  f.state = run.value("state", "");
  f.stored = run.value("slices_stored", 0);
  const auto run_json = json::parse(test::slurp_file(d.storage() / "runs" / id / "run.json"), nullptr, false);
  const double wall = run_json.is_object() ? run_json.value("wall_s", 0.0) : 0.0;
  f.slices_per_s = wall > 0.0 ? f.stored / wall : 0.0;
  f.pngs = pngs.load();
  f.png_failed = failed.load();
  f.announced = announced.load();
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  FrameArgs a;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--reader") {
      const std::string reader = argv[i + 1];
      if (reader != "lean" && reader != "httplib") {
        fmt::print(stderr, "bench_frame_clients: --reader takes lean or httplib, not '{}'\n", reader);
        return 2;
      }
      a.lean = reader == "lean";
      continue;
    }
    const int v = std::atoi(argv[i + 1]);
    if (k == "--clients") a.clients = v;
    else if (k == "--slices") a.slices = v;
    else if (k == "--format") a.format = v;
    else if (k == "--repeat") a.repeat = v;
    else {
      fmt::print(stderr, "bench_frame_clients: unknown option {}\n", k);
      return 2;
    }
  }
  test::TempDir dir;
  test::Daemon d(dir / "runs", test::write_profile(dir.path()));
  if (!d.start()) {
    fmt::print(stderr, "bench_frame_clients: the daemon did not start:\n{}\n", d.log());
    return 1;
  }
  std::vector<double> alone, with;
  bool ok = true;
  for (int rep = 0; rep < a.repeat; ++rep) {
    for (int clients : {0, a.clients}) {
      const auto f = frame_run(d, a, clients);
      ok = ok && f.state == "done" && f.stored == a.slices && f.png_failed == 0;
      (clients == 0 ? alone : with).push_back(f.slices_per_s);
      fmt::print("repeat {} with {:2} clients: {} {} of {} slices, {:.1f} slices/s; {} slices announced to the clients, {} PNGs fetched, "
                 "{} failed\n",
                 rep + 1, clients, f.state, f.stored, a.slices, f.slices_per_s, f.announced, f.pngs, f.png_failed);
      std::fflush(stdout);
    }
  }
  const double m0 = frame_median(alone), m1 = frame_median(with);
  fmt::print("bench_frame_clients: {} slices of {} x {} at time scale 0, {} repeats; median {:.1f} slices/s alone, {:.1f} with {} clients: "
             "{:.1f} % of the throughput lost (target <= 5 %; {} reader)\n",
             a.slices, a.format, a.format, a.repeat, m0, m1, a.clients, m0 > 0 ? 100.0 * (1.0 - m1 / m0) : 0.0, a.lean ? "lean" : "httplib");
  return ok ? 0 : 1;
}
