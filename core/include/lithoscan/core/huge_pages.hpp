// SPDX-License-Identifier: GPL-3.0-or-later
// Transparent huge pages for the allocator. A reconstruction touches gigabytes of fresh memory (slices,
// the growing mesh, its connectivity, the PLY buffer), and on a virtual machine each 4 KiB page fault is
// costly: it was a tenth of the CPU time of a reconstruction here (BENCHMARKS.md). glibc (2.35 and
// later) asks the kernel for huge pages on its heaps when GLIBC_TUNABLES has glibc.malloc.hugetlb=1,
// and tunables are read only at start-up, so the programs re-execute themselves once with it set (and
// with one arena and a fixed mmap threshold, so that freed memory is reused rather than faulted in again;
// huge_pages.cpp says why).
#pragma once

#include <string>
#include <string_view>

namespace lithoscan {

// GLIBC_TUNABLES as use_huge_pages sets it: `existing` with each of the three settings appended that it
// does not already name (the caller's own value of a tunable wins).
std::string allocator_tunables(std::string_view existing);

// Call before any work starts: lithoscand first in main(); lithoscan once its arguments name a command
// that processes data (a second start would double the time of a short client command). Re-executes
// the program (/proc/self/exe, the same argv) with glibc.malloc.hugetlb=1, glibc.malloc.arena_max=1 and
// glibc.malloc.mmap_threshold=33554432 added to GLIBC_TUNABLES (each unless it names that tunable),
// unless:
// - LITHOSCAN_HUGE_PAGES=0 is set, or GLIBC_TUNABLES already names glibc.malloc.hugetlb (also what
//   stops a second re-execution);
// - the kernel's transparent huge pages are off ("[never]", or the setting cannot be read);
// - the build has a sanitizer (its own allocator), the C library is not glibc 2.35 or later, or the
//   program runs under valgrind (the re-executed program would leave it).
// If the re-execution fails, the program goes on as it is. Returns only in that case or when skipped.
void use_huge_pages(char** argv) noexcept;

}  // namespace lithoscan
