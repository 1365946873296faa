// SPDX-License-Identifier: GPL-3.0-or-later
// BoundedQueue: the only way data crosses threads in Lithoscan. Science data uses Overflow::block
// (back-pressure: a full queue makes the producer wait, up to a deadline, and a missed deadline is an
// error the producer reports); only previews use Overflow::drop_oldest (newest wins, drops are counted).
// Thread-safe: any number of producers and consumers. close() wakes every waiter; after close, push
// fails and pop drains what is left, then reports closed.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <mutex>
#include <optional>
#include <utility>

namespace lithoscan {

enum class Overflow { block, drop_oldest };

struct QueueCounters {
  std::uint64_t pushed = 0;      // items accepted
  std::uint64_t popped = 0;      // items handed to consumers
  std::uint64_t dropped = 0;     // items discarded (drop_oldest only; always 0 for science data)
  std::uint64_t push_timeouts = 0;  // producers that gave up waiting for space
  std::size_t depth = 0;         // items waiting now
  std::size_t high_water = 0;    // largest depth seen
  std::size_t capacity = 0;
};

enum class QueueStatus { ok, timeout, closed };

template <class T>
class BoundedQueue {
 public:
  explicit BoundedQueue(std::size_t capacity, Overflow overflow = Overflow::block)
      : capacity_(capacity == 0 ? 1 : capacity), overflow_(overflow) {}

  BoundedQueue(const BoundedQueue&) = delete;
  BoundedQueue& operator=(const BoundedQueue&) = delete;

  // Blocks while full (Overflow::block) until `timeout`; with drop_oldest never blocks. The item is moved
  // in only when it is accepted: after timeout or closed the caller still holds it and may try again.
  template <class Rep, class Period>
  QueueStatus push(T&& item, std::chrono::duration<Rep, Period> timeout) {
    return push_impl(std::move(item), timeout);
  }
  template <class Rep, class Period>
  QueueStatus push(const T& item, std::chrono::duration<Rep, Period> timeout) {
    return push_impl(item, timeout);
  }

  // Waits up to `timeout` for an item. Returns closed only once the queue is closed and empty.
  template <class Rep, class Period>
  QueueStatus pop(T& out, std::chrono::duration<Rep, Period> timeout) {
    std::unique_lock lock(mutex_);
    if (!not_empty_.wait_for(lock, timeout, [&] { return closed_ || !items_.empty(); })) {
      return QueueStatus::timeout;
    }
    if (items_.empty()) return QueueStatus::closed;
    out = std::move(items_.front());
    items_.pop_front();
    ++counters_.popped;
    lock.unlock();
    not_full_.notify_one();
    return QueueStatus::ok;
  }

  std::optional<T> try_pop() {
    std::unique_lock lock(mutex_);
    if (items_.empty()) return std::nullopt;
    T out = std::move(items_.front());
    items_.pop_front();
    ++counters_.popped;
    lock.unlock();
    not_full_.notify_one();
    return out;
  }

  void close() {
    {
      std::lock_guard lock(mutex_);
      closed_ = true;
    }
    not_empty_.notify_all();
    not_full_.notify_all();
  }

  [[nodiscard]] bool closed() const {
    std::lock_guard lock(mutex_);
    return closed_;
  }

  [[nodiscard]] QueueCounters counters() const {
    std::lock_guard lock(mutex_);
    QueueCounters c = counters_;
    c.depth = items_.size();
    c.capacity = capacity_;
    return c;
  }

 private:
  template <class U, class Rep, class Period>
  QueueStatus push_impl(U&& item, std::chrono::duration<Rep, Period> timeout) {
    std::unique_lock lock(mutex_);
    if (closed_) return QueueStatus::closed;
    if (items_.size() >= capacity_) {
      if (overflow_ == Overflow::drop_oldest) {
        items_.pop_front();
        ++counters_.dropped;
      } else if (!not_full_.wait_for(lock, timeout, [&] { return closed_ || items_.size() < capacity_; })) {
        ++counters_.push_timeouts;
        return QueueStatus::timeout;
      }
      if (closed_) return QueueStatus::closed;
    }
    items_.push_back(std::forward<U>(item));
    ++counters_.pushed;
    if (items_.size() > counters_.high_water) counters_.high_water = items_.size();
    lock.unlock();
    not_empty_.notify_one();
    return QueueStatus::ok;
  }

  const std::size_t capacity_;
  const Overflow overflow_;
  mutable std::mutex mutex_;
  std::condition_variable not_empty_;
  std::condition_variable not_full_;
  std::deque<T> items_;
  QueueCounters counters_;
  bool closed_ = false;
};

}  // namespace lithoscan
