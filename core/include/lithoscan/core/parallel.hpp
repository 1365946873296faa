// SPDX-License-Identifier: GPL-3.0-or-later
// parallel_for: runs fn(i) for every i in [begin, end) over a few threads and waits for all. With two
// workers (the machines here) the caller and a helper thread kept for the purpose share the range from
// its two ends; with more, each thread gets a contiguous block.
// For per-row work in simulators and filters; results must not depend on the split (the callers write
// disjoint outputs and seed any randomness per index), so runs stay bit-identical.
#pragma once

#include <pthread.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <thread>
#include <type_traits>
#include <vector>

namespace lithoscan {

// Found once: glibc's hardware_concurrency() opens and reads /sys/devices/system/cpu/online on every
// call, and parallel_for asks on every call (6,200 times in a reconstruction of the paper's stack).
inline unsigned default_worker_count() {
  static const unsigned n = [] {
    const unsigned hw = std::thread::hardware_concurrency();
    return std::clamp(hw == 0 ? 1u : hw, 1u, 8u);
  }();
  return n;
}

namespace detail {

// A helper thread that parallel_for keeps to share its range with two workers (the machines here),
// instead of starting a thread per call (3,591 per reconstruction of the paper's stack, about 50 us
// each). One job at a time: a call that finds it busy (another thread's parallel_for, or one nested in
// the helper's own block) starts threads as before. Never destroyed (it lives until the process exits);
// a child after fork() gets a new one.
class ForHelper {
 public:
  static ForHelper& get() {
    static const bool registered = [] { return ::pthread_atfork(nullptr, nullptr, [] { instance().store(nullptr); }) == 0; }();
    (void)registered;
    ForHelper* h = instance().load(std::memory_order_acquire);
    if (h) return *h;
    // Two threads may get here at once: one helper wins, the other is deleted before it has a thread.
    auto* fresh = new ForHelper();
    if (instance().compare_exchange_strong(h, fresh, std::memory_order_acq_rel)) {
      std::thread([fresh] { fresh->loop(); }).detach();
      return *fresh;
    }
    delete fresh;
    return *h;
  }
  // Starts run(ctx) on the helper: the job's ticket, or 0 when the helper is busy.
  std::uint64_t start(void (*run)(void*), void* ctx) {
    std::unique_lock lock(mutex_);
    if (busy_) return 0;
    busy_ = true;
    run_ = run;
    ctx_ = ctx;
    const std::uint64_t ticket = ++started_;
    lock.unlock();
    wake_.notify_one();
    return ticket;
  }
  void wait(std::uint64_t ticket) {
    std::unique_lock lock(mutex_);
    done_cv_.wait(lock, [&] { return finished_ >= ticket; });
  }

 private:
  static std::atomic<ForHelper*>& instance() {
    static std::atomic<ForHelper*> h{nullptr};
    return h;
  }
  ForHelper() = default;
  void loop() {
    std::unique_lock lock(mutex_);
    for (;;) {
      wake_.wait(lock, [&] { return started_ != finished_; });
      auto* run = run_;
      auto* ctx = ctx_;
      lock.unlock();
      run(ctx);
      lock.lock();
      ++finished_;
      busy_ = false;
      done_cv_.notify_all();
    }
  }
  std::mutex mutex_;
  std::condition_variable wake_, done_cv_;
  bool busy_ = false;
  std::uint64_t started_ = 0, finished_ = 0;
  void (*run_)(void*) = nullptr;
  void* ctx_ = nullptr;
};

}  // namespace detail

template <class Fn>
void parallel_for(std::size_t begin, std::size_t end, Fn&& fn, unsigned workers = default_worker_count()) {
  if (end <= begin) return;
  const std::size_t n = end - begin;
  const std::size_t threads = std::min<std::size_t>(std::max(1u, workers), n);
  if (threads <= 1) {
    for (std::size_t i = begin; i < end; ++i) fn(i);
    return;
  }
  const std::size_t block = (n + threads - 1) / threads;
  if (threads == 2) {
    // Two-ended sharing: [begin, end) is cut into chunks; the caller takes them from the front and the
    // helper from the back until they meet. When both run at full speed each ends near the middle, as a
    // fixed split would (and from pass to pass each core keeps mostly the same indices in its caches);
    // when one shares its core with a third thread (a consumer, a reader), the other takes over its
    // chunks instead of waiting for it.
    struct Job {
      std::remove_reference_t<Fn>* fn;
      std::size_t begin, n, chunks;
      std::atomic<std::uint64_t> span;  // front chunk in the low 32 bits, back (one past) in the high
      std::size_t at(std::uint64_t c) const { return begin + static_cast<std::size_t>(c * n / chunks); }
      // Claims the next chunk from the front (or the back): its index, or -1 once the two ends meet.
      std::int64_t claim(bool front) {
        std::uint64_t s = span.load(std::memory_order_relaxed);
        for (;;) {
          const std::uint64_t f = s & 0xffffffffu, b = s >> 32;
          if (f >= b) return -1;
          const std::uint64_t next = front ? (b << 32) | (f + 1) : ((b - 1) << 32) | f;
          if (span.compare_exchange_weak(s, next, std::memory_order_relaxed)) return static_cast<std::int64_t>(front ? f : b - 1);
        }
      }
      void cancel() { span.store(0, std::memory_order_relaxed); }
      void run(bool front) {
        for (std::int64_t c; (c = claim(front)) >= 0;) {
          for (std::size_t i = at(static_cast<std::uint64_t>(c)), e = at(static_cast<std::uint64_t>(c) + 1); i < e; ++i) (*fn)(i);
        }
      }
    };
    const std::size_t chunks = std::min<std::size_t>(n, 128);
    Job job{&fn, begin, n, chunks, {static_cast<std::uint64_t>(chunks) << 32}};
    auto& helper = detail::ForHelper::get();
    if (const std::uint64_t ticket = helper.start([](void* p) { static_cast<Job*>(p)->run(false); }, &job)) {
      // The helper reads `job` and `fn`: wait for it even when the caller's chunk throws (and then leave
      // it no more chunks to take).
      struct Join {
        detail::ForHelper& h;
        std::uint64_t t;
        ~Join() { h.wait(t); }
      } join{helper, ticket};
      try {
        job.run(true);
      } catch (...) {
        job.cancel();
        throw;
      }
      return;
    }
  }
  std::vector<std::jthread> pool;
  pool.reserve(threads - 1);
  for (std::size_t t = 1; t < threads; ++t) {
    const std::size_t b = begin + t * block;
    const std::size_t e = std::min(end, b + block);
    if (b >= e) break;
    pool.emplace_back([&fn, b, e] {
      for (std::size_t i = b; i < e; ++i) fn(i);
    });
  }
  for (std::size_t i = begin; i < std::min(end, begin + block); ++i) fn(i);
}

}  // namespace lithoscan
