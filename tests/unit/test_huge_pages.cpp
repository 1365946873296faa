// SPDX-License-Identifier: GPL-3.0-or-later
// core/huge_pages.hpp: the GLIBC_TUNABLES value the programs re-execute with.
#include <gtest/gtest.h>

#include "lithoscan/core/huge_pages.hpp"

using namespace lithoscan;

TEST(AllocatorTunables, AddsHugePagesOneArenaAndTheMmapThresholdButKeepsTheCallersOwnValues) {
  EXPECT_EQ(allocator_tunables(""), "glibc.malloc.hugetlb=1:glibc.malloc.arena_max=1:glibc.malloc.mmap_threshold=33554432");
  EXPECT_EQ(allocator_tunables("glibc.malloc.arena_max=4"),
            "glibc.malloc.arena_max=4:glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=33554432");
  EXPECT_EQ(allocator_tunables("glibc.malloc.mmap_threshold=1048576:glibc.pthread.rseq=0"),
            "glibc.malloc.mmap_threshold=1048576:glibc.pthread.rseq=0:glibc.malloc.hugetlb=1:glibc.malloc.arena_max=1");
}
