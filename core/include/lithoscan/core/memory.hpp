// SPDX-License-Identifier: GPL-3.0-or-later
// The process's memory as the kernel counts it (/proc): what stages report and what size checks read.
#pragma once

#include <cstdint>

namespace lithoscan {

// The peak resident set of this process so far (VmHWM: what /usr/bin/time reports as its maximum), in
// bytes; 0 where /proc cannot be read.
std::uint64_t peak_rss_bytes();

// The resident set of this process now (VmRSS), in bytes; 0 where /proc cannot be read.
std::uint64_t resident_bytes();

// The memory the kernel can give without swapping (MemAvailable), in bytes; 0 where unknown.
std::uint64_t available_memory_bytes();

}  // namespace lithoscan
