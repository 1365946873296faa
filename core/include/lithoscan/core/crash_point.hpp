// SPDX-License-Identifier: GPL-3.0-or-later
// Named crash points: places where a test kills the process on purpose (as kill -9 would) to prove that
// what was made durable before survives and that the next start resumes or marks the run correctly.
//
// Armed once, at start-up, from the environment (lithoscand calls crash::arm_from_environment()):
//   LITHOSCAN_CRASH=NAME[:COUNT]   die at the COUNT-th (default 1st) hit of the point NAME
//   LITHOSCAN_CRASH_SEED=N         the seed picks the point and the hit (1..LITHOSCAN_CRASH_MAX, default 8;
//                                  1 for the points that are hit once a step); the same seed arms the same
//                                  moment, so a failing seed is replayed by setting it again
// The armed point and the seed are printed on stderr at start-up, the hit before the process dies with
// SIGKILL (no destructor, no atexit, no buffer flush: the state a power cut or kill -9 leaves).
// Unarmed, a hook is one relaxed atomic load.
#pragma once

#include <atomic>
#include <cstdint>
#include <optional>
#include <string_view>

namespace lithoscan::crash {

enum class Point : std::uint8_t {
  slice_write,        // a slice's planes written to the OME-TIFF, not yet fdatasync'd nor linked in
  slice_fdatasync,    // after each fdatasync of a group of slices (odd hits: the planes; even: the link and XML)
  journal_commit,     // the slice's journal row and event document inserted, before COMMIT
  processing_finish,  // every slice consumed by a step, before the step's finish() computes its result
  result_write,       // a step's result files written, before the run records the result and its state
};
inline constexpr std::size_t kPointCount = 5;

std::string_view name(Point p) noexcept;
std::optional<Point> parse(std::string_view name) noexcept;

struct Armed {
  Point point;
  std::uint32_t count;
  std::optional<std::uint64_t> seed;
};

// The moment seed N arms (the same on every machine: splitmix64 of N).
Armed from_seed(std::uint64_t seed, std::uint32_t max_count = 8) noexcept;

// Arms `a` (replacing what was armed).
void arm(const Armed& a) noexcept;
void disarm() noexcept;
// Reads LITHOSCAN_CRASH / LITHOSCAN_CRASH_SEED / LITHOSCAN_CRASH_MAX and arms; prints what it armed.
// An unreadable value is refused with a message naming the variable (returns false; nothing armed).
bool arm_from_environment();

namespace detail {
extern std::atomic<bool> g_armed;
void hit_slow(Point p) noexcept;
}  // namespace detail

// The hook: dies here if this is the armed point's armed hit.
inline void point(Point p) noexcept {
  if (detail::g_armed.load(std::memory_order_relaxed)) [[unlikely]] detail::hit_slow(p);
}

}  // namespace lithoscan::crash
