// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <numeric>
#include <thread>
#include <vector>

#include "lithoscan/core/bounded_queue.hpp"

using namespace lithoscan;
using namespace std::chrono_literals;

TEST(BoundedQueue, FullQueueMakesTheProducerWaitThenTimeOut) {
  BoundedQueue<int> q(2);
  EXPECT_EQ(q.push(1, 0ms), QueueStatus::ok);
  EXPECT_EQ(q.push(2, 0ms), QueueStatus::ok);
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(q.push(3, 30ms), QueueStatus::timeout);
  EXPECT_GE(std::chrono::steady_clock::now() - t0, 25ms);
  const auto c = q.counters();
  EXPECT_EQ(c.pushed, 2u);
  EXPECT_EQ(c.push_timeouts, 1u);
  EXPECT_EQ(c.dropped, 0u);
  EXPECT_EQ(c.depth, 2u);
  EXPECT_EQ(c.high_water, 2u);
}

TEST(BoundedQueue, AProducerThatTimesOutStillHoldsItsItemAndCanRetry) {
  // A frame read from a file was lost (freed while still queued as a dangling view) when a timed-out
  // push had already taken it: the retry loop of `lithoscan reconstruct` then queued an empty husk.
  BoundedQueue<std::unique_ptr<int>> q(1);
  ASSERT_EQ(q.push(std::make_unique<int>(1), 0ms), QueueStatus::ok);
  auto item = std::make_unique<int>(2);
  EXPECT_EQ(q.push(std::move(item), 10ms), QueueStatus::timeout);
  ASSERT_NE(item, nullptr);
  EXPECT_EQ(*item, 2);
  std::unique_ptr<int> out;
  ASSERT_EQ(q.pop(out, 0ms), QueueStatus::ok);
  EXPECT_EQ(q.push(std::move(item), 0ms), QueueStatus::ok);
  EXPECT_EQ(item, nullptr);
  ASSERT_EQ(q.pop(out, 0ms), QueueStatus::ok);
  EXPECT_EQ(*out, 2);
  q.close();
  auto late = std::make_unique<int>(3);
  EXPECT_EQ(q.push(std::move(late), 0ms), QueueStatus::closed);
  EXPECT_NE(late, nullptr);
}

TEST(BoundedQueue, BlockedProducerResumesWhenAConsumerPops) {
  BoundedQueue<int> q(1);
  ASSERT_EQ(q.push(1, 0ms), QueueStatus::ok);
  std::thread consumer([&] {
    std::this_thread::sleep_for(20ms);
    int v = 0;
    EXPECT_EQ(q.pop(v, 1s), QueueStatus::ok);
    EXPECT_EQ(v, 1);
  });
  EXPECT_EQ(q.push(2, 2s), QueueStatus::ok);
  consumer.join();
  int v = 0;
  EXPECT_EQ(q.pop(v, 0ms), QueueStatus::ok);
  EXPECT_EQ(v, 2);
}

TEST(BoundedQueue, DropOldestKeepsTheNewestAndCountsDrops) {
  BoundedQueue<int> q(2, Overflow::drop_oldest);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(q.push(i, 0ms), QueueStatus::ok);
  EXPECT_EQ(q.counters().dropped, 3u);
  int v = 0;
  q.pop(v, 0ms);
  EXPECT_EQ(v, 3);
  q.pop(v, 0ms);
  EXPECT_EQ(v, 4);
}

TEST(BoundedQueue, CloseDrainsThenReportsClosed) {
  BoundedQueue<int> q(4);
  q.push(1, 0ms);
  q.close();
  EXPECT_EQ(q.push(2, 0ms), QueueStatus::closed);
  int v = 0;
  EXPECT_EQ(q.pop(v, 0ms), QueueStatus::ok);
  EXPECT_EQ(q.pop(v, 10ms), QueueStatus::closed);
}

TEST(BoundedQueue, CloseWakesAWaitingConsumer) {
  BoundedQueue<int> q(1);
  std::thread closer([&] {
    std::this_thread::sleep_for(20ms);
    q.close();
  });
  int v = 0;
  EXPECT_EQ(q.pop(v, 5s), QueueStatus::closed);
  closer.join();
}

TEST(BoundedQueue, ManyProducersAndConsumersLoseNothing) {
  BoundedQueue<int> q(3);
  constexpr int kPerProducer = 2000;
  std::atomic<long long> sum{0};
  std::atomic<int> received{0};
  std::vector<std::thread> threads;
  for (int p = 0; p < 3; ++p) {
    threads.emplace_back([&, p] {
      for (int i = 0; i < kPerProducer; ++i) ASSERT_EQ(q.push(p * kPerProducer + i, 5s), QueueStatus::ok);
    });
  }
  std::vector<std::thread> consumers;
  for (int c = 0; c < 2; ++c) {
    consumers.emplace_back([&] {
      int v = 0;
      while (q.pop(v, 5s) == QueueStatus::ok) {
        sum += v;
        ++received;
      }
    });
  }
  for (auto& t : threads) t.join();
  q.close();
  for (auto& t : consumers) t.join();
  const long long n = 3 * kPerProducer;
  EXPECT_EQ(received.load(), n);
  EXPECT_EQ(sum.load(), n * (n - 1) / 2);
  const auto c = q.counters();
  EXPECT_EQ(c.pushed, static_cast<std::uint64_t>(n));
  EXPECT_EQ(c.popped, static_cast<std::uint64_t>(n));
  EXPECT_LE(c.high_water, 3u);
}
