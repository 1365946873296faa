// SPDX-License-Identifier: GPL-3.0-or-later
// parallel_for: every index once, with two workers through the kept helper thread, also when calls
// overlap (from two threads, or nested in a block) and when the caller's block throws.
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
  std::atomic<int> helper_done{0};
  EXPECT_THROW(parallel_for(0, 2, [&](std::size_t i) {
                 if (i == 0) throw std::runtime_error("caller's block");
                 std::this_thread::sleep_for(std::chrono::milliseconds(20));
                 ++helper_done;
               }, 2),
               std::runtime_error);
  EXPECT_EQ(helper_done.load(), 1) << "parallel_for returned before the helper's block ended";
  std::vector<int> hits(100, 0);
  parallel_for(0, hits.size(), [&](std::size_t i) { ++hits[i]; }, 2);
  for (int h : hits) EXPECT_EQ(h, 1);
}
