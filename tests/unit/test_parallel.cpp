// SPDX-License-Identifier: GPL-3.0-or-later
// parallel_for: every index once, with two workers through the kept helper thread, also when calls
// overlap (from two threads, or nested in a block), when the caller's block throws and when one side
// is slow (the other takes its chunks).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <thread>
#include <vector>

#include "lithoscan/core/parallel.hpp"

using namespace lithoscan;

TEST(ParallelFor, EveryIndexRunsOnceWithTwoWorkersCallAfterCall) {
  for (std::size_t n : {2u, 3u, 17u, 1000u}) {
    for (int round = 0; round < 50; ++round) {
      std::vector<int> hits(n, 0);
      parallel_for(0, n, [&](std::size_t i) { ++hits[i]; }, 2);
      for (std::size_t i = 0; i < n; ++i) ASSERT_EQ(hits[i], 1) << "n " << n << " index " << i;
    }
  }
}

TEST(ParallelFor, CallsFromTwoThreadsAndNestedCallsEachCoverTheirRange) {
  // Only one call can have the helper; the others start their own threads. None may lose an index.
  auto nested = [](std::vector<std::atomic<int>>& hits) {
    parallel_for(0, 8, [&](std::size_t outer) {
      parallel_for(0, 64, [&](std::size_t inner) { ++hits[outer * 64 + inner]; }, 2);
    }, 2);
  };
  std::vector<std::atomic<int>> a(8 * 64), b(8 * 64);
  for (int round = 0; round < 20; ++round) {
    for (auto& h : a) h = 0;
    for (auto& h : b) h = 0;
    std::thread other([&] { nested(b); });
    nested(a);
    other.join();
    for (std::size_t i = 0; i < a.size(); ++i) {
      ASSERT_EQ(a[i].load(), 1) << i;
      ASSERT_EQ(b[i].load(), 1) << i;
    }
  }
}

TEST(ParallelFor, AThrowInTheCallersBlockWaitsForTheHelperAndLeavesItUsable) {
  // Index 0 is the caller's first chunk; it throws only once the helper has begun index 1 (its first
  // chunk, from the other end), so parallel_for has a running helper to wait for.
  std::atomic<int> helper_started{0}, helper_done{0};
  EXPECT_THROW(parallel_for(0, 2, [&](std::size_t i) {
                 if (i == 0) {
                   const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
                   while (helper_started.load() == 0 && std::chrono::steady_clock::now() < until) std::this_thread::yield();
                   throw std::runtime_error("caller's block");
                 }
                 ++helper_started;
                 std::this_thread::sleep_for(std::chrono::milliseconds(20));
                 ++helper_done;
               }, 2),
               std::runtime_error);
  ASSERT_EQ(helper_started.load(), 1) << "index 1 did not start within 5 s";
  EXPECT_EQ(helper_done.load(), 1) << "parallel_for returned before the helper's block ended";
  std::vector<int> hits(100, 0);
  parallel_for(0, hits.size(), [&](std::size_t i) { ++hits[i]; }, 2);
  for (int h : hits) EXPECT_EQ(h, 1);
}

TEST(ParallelFor, WhenOneSideIsSlowTheOtherTakesOverItsShare) {
  // The helper's first chunk (the last index) stalls until the caller has passed the middle; the caller
  // (which starts only once the helper has begun) takes every other chunk from the front instead of
  // stopping at the middle, as a fixed split would.
  constexpr std::size_t n = 128;
  std::vector<std::thread::id> who(n);
  std::atomic<bool> helper_began{false}, release{false};
  const auto caller = std::this_thread::get_id();
  auto wait_for = [](const std::atomic<bool>& flag) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (!flag.load() && std::chrono::steady_clock::now() < until) std::this_thread::yield();
  };
  parallel_for(0, n, [&](std::size_t i) {
    who[i] = std::this_thread::get_id();
    if (i == 0) wait_for(helper_began);
    if (i == n - 1) {
      helper_began = true;
      wait_for(release);
    }
    if (i == n - 2) release = true;
  }, 2);
  ASSERT_TRUE(helper_began.load());
  EXPECT_NE(who[n - 1], caller);
  std::size_t by_caller = 0;
  for (const auto& id : who) by_caller += id == caller;
  EXPECT_EQ(by_caller, n - 1) << "the caller stopped short of the stalled helper's chunk";
}
