// SPDX-License-Identifier: GPL-3.0-or-later
// The HTTP server's connections and their threads. cpp-httplib (0.11, Debian 12) serves each accepted
// connection on one task of its TaskQueue for the connection's whole life (keep-alive, event streams),
// and its own ThreadPool has a fixed number of threads and an unbounded queue: the 97th idle or
// half-sent connection made every later request wait, /healthz included. ConnectionPool replaces it:
//
//   - a connection is served at once by an idle thread, or by a new one while fewer than
//     `max_connections` are served; threads beyond `min_threads` end after `idle_exit` without work;
//   - a connection over the limit is answered by one of a few refusal threads: the request is read
//     (bounded by the server's read timeout) and answered 503 with Retry-After at once (`refusing()` on
//     that thread tells the pre-routing handler to do so), never queued behind the others;
//   - counters for /metrics: connections served now, the most at once, refused, threads.
//
// Threads: enqueue() from httplib's accept thread; counters() from any thread; shutdown() once, from
// the thread that stops the server (it waits for every connection's task to end).
#pragma once

#include <condition_variable>
#include <cstddef>
#include <chrono>
#include <deque>
#include <functional>
#include <mutex>

#include <httplib.h>

namespace lithoscan::daemon {

struct ConnectionCounters {
  std::size_t open = 0;          // connections being served now
  std::size_t high_water = 0;    // the most at once
  std::size_t limit = 0;         // max_connections
  std::size_t threads = 0;       // worker threads alive (busy or idle)
  std::uint64_t served = 0;      // connections accepted and served
  std::uint64_t refused = 0;     // connections answered 503 because the limit was reached
};

class ConnectionPool final : public httplib::TaskQueue {
 public:
  ConnectionPool(std::size_t min_threads, std::size_t max_connections, std::size_t refusal_threads = 2,
                 std::chrono::milliseconds idle_exit = std::chrono::seconds(30));
  ~ConnectionPool() override;
  ConnectionPool(const ConnectionPool&) = delete;
  ConnectionPool& operator=(const ConnectionPool&) = delete;

  void enqueue(std::function<void()> fn) override;
  void shutdown() override;

  [[nodiscard]] ConnectionCounters counters() const;
  // True on a refusal thread: the request on it is to be answered 503.
  [[nodiscard]] static bool refusing() noexcept;

 private:
  void worker(bool refusal);

  const std::size_t min_threads_, max_connections_;
  const std::chrono::milliseconds idle_exit_;
  mutable std::mutex mutex_;
  std::condition_variable work_, ended_;
  std::deque<std::function<void()>> jobs_, refusals_;
  std::size_t threads_ = 0, idle_ = 0, busy_ = 0, refusal_threads_ = 0, high_water_ = 0;
  std::uint64_t served_ = 0, refused_ = 0;
  bool shutdown_ = false;
};

}  // namespace lithoscan::daemon
