// SPDX-License-Identifier: GPL-3.0-or-later
#include "connection_pool.hpp"

#include <thread>

#include "lithoscan/core/log.hpp"

namespace lithoscan::daemon {

namespace {
thread_local bool t_refusing = false;
}

ConnectionPool::ConnectionPool(std::size_t min_threads, std::size_t max_connections, std::size_t refusal_threads,
                               std::chrono::milliseconds idle_exit)
    : min_threads_(min_threads), max_connections_(std::max<std::size_t>(max_connections, 1)), idle_exit_(idle_exit) {
  std::lock_guard lock(mutex_);
  for (std::size_t i = 0; i < min_threads_; ++i) {
    ++threads_;
    std::thread([this] { worker(false); }).detach();
  }
  for (std::size_t i = 0; i < refusal_threads; ++i) {
    ++refusal_threads_;
    std::thread([this] { worker(true); }).detach();
  }
}

ConnectionPool::~ConnectionPool() { shutdown(); }

bool ConnectionPool::refusing() noexcept { return t_refusing; }

void ConnectionPool::enqueue(std::function<void()> fn) {
  std::unique_lock lock(mutex_);
  if (shutdown_) {
    // (httplib stops accepting before it shuts the queue down; a late socket still gets its task, on
    // a refusal thread if one is left, so that it is closed.)
    refusals_.push_back(std::move(fn));
    work_.notify_all();
    return;
  }
  if (busy_ + jobs_.size() >= max_connections_) {
    ++refused_;
    refusals_.push_back(std::move(fn));
    work_.notify_all();
    return;
  }
  ++served_;
  jobs_.push_back(std::move(fn));
  if (idle_ >= jobs_.size()) {
    work_.notify_all();
    return;
  }
  ++threads_;
  lock.unlock();
  std::thread([this] { worker(false); }).detach();
}

void ConnectionPool::worker(bool refusal) {
  t_refusing = refusal;
  std::unique_lock lock(mutex_);
  for (;;) {
    auto& queue = refusal ? refusals_ : jobs_;
    if (queue.empty()) {
      if (shutdown_) break;
      bool timed_out = false;
      if (refusal) {
        work_.wait(lock, [&] { return !queue.empty() || shutdown_; });
      } else {
        ++idle_;  // (only the workers of jobs_: enqueue() starts a thread when there are not enough)
        timed_out = !work_.wait_for(lock, idle_exit_, [&] { return !queue.empty() || shutdown_; });
        --idle_;
      }
      // A thread beyond the minimum that had nothing to do for idle_exit ends.
      if (timed_out && threads_ > min_threads_) break;
      continue;
    }
    auto fn = std::move(queue.front());
    queue.pop_front();
    if (!refusal) {
      ++busy_;
      high_water_ = std::max(high_water_, busy_);
    }
    lock.unlock();
    try {
      fn();
    } catch (const std::exception& e) {
      log::get("api")->error("a connection's task failed: {}", e.what());
    }
    lock.lock();
    if (!refusal) --busy_;
  }
  if (refusal) {
    --refusal_threads_;
  } else {
    --threads_;
  }
  ended_.notify_all();
}

void ConnectionPool::shutdown() {
  std::unique_lock lock(mutex_);
  shutdown_ = true;
  work_.notify_all();
  ended_.wait(lock, [&] { return threads_ == 0 && refusal_threads_ == 0; });
}

ConnectionCounters ConnectionPool::counters() const {
  std::lock_guard lock(mutex_);
  return ConnectionCounters{busy_, high_water_, max_connections_, threads_, served_, refused_};
}

}  // namespace lithoscan::daemon
