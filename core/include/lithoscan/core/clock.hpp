// SPDX-License-Identifier: GPL-3.0-or-later
// Timings: seconds since a steady-clock time point, for the reports' timings.
#pragma once

#include <chrono>

namespace lithoscan {

inline double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace lithoscan
