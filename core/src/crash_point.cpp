// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/crash_point.hpp"

#include <signal.h>
#include <unistd.h>

#include <array>
#include <charconv>
#include <cstdio>
#include <cstdlib>
#include <string>

#include <fmt/format.h>

namespace lithoscan::crash {
namespace detail {
std::atomic<bool> g_armed{false};
}  // namespace detail

namespace {

struct CrashPointInfo {
  std::string_view name;
  std::uint32_t seed_max;  // the largest hit a seed picks (0: LITHOSCAN_CRASH_MAX)
};
constexpr std::array<CrashPointInfo, kPointCount> kCrashPoints{{
    {"slice_write", 0},
    {"slice_fdatasync", 0},
    {"journal_commit", 0},
    {"processing_finish", 1},
    {"result_write", 1},
}};

std::atomic<std::uint8_t> g_crash_point{0};
std::atomic<std::uint32_t> g_crash_left{0};

// splitmix64 (Steele, Lea, Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014).
std::uint64_t crash_mix(std::uint64_t x) noexcept {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

template <class T>
bool crash_parse_number(std::string_view s, T& out) {
  const auto* end = s.data() + s.size();
  auto [p, ec] = std::from_chars(s.data(), end, out);
  return ec == std::errc{} && p == end;
}

// Written with write(2): no allocation, no stdio lock, safe from any thread just before SIGKILL.
void crash_say(const std::string& text) noexcept {
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(2, text.data() + done, text.size() - done);
    if (n <= 0) break;
    done += static_cast<std::size_t>(n);
  }
}

}  // namespace

std::string_view name(Point p) noexcept { return kCrashPoints[static_cast<std::size_t>(p)].name; }

std::optional<Point> parse(std::string_view n) noexcept {
  for (std::size_t i = 0; i < kCrashPoints.size(); ++i) {
    if (kCrashPoints[i].name == n) return static_cast<Point>(i);
  }
  return std::nullopt;
}

Armed from_seed(std::uint64_t seed, std::uint32_t max_count) noexcept {
  const std::uint64_t h = crash_mix(seed);
  const auto p = static_cast<std::size_t>(h % kPointCount);
  const std::uint32_t cap = kCrashPoints[p].seed_max ? kCrashPoints[p].seed_max : (max_count ? max_count : 1);
  const auto count = static_cast<std::uint32_t>(1 + (h >> 32) % cap);
  return {static_cast<Point>(p), count, seed};
}

void arm(const Armed& a) noexcept {
  g_crash_point.store(static_cast<std::uint8_t>(a.point), std::memory_order_relaxed);
  g_crash_left.store(a.count == 0 ? 1 : a.count, std::memory_order_relaxed);
  detail::g_armed.store(true, std::memory_order_release);
}

void disarm() noexcept { detail::g_armed.store(false, std::memory_order_release); }

bool arm_from_environment() {
  const char* spec = std::getenv("LITHOSCAN_CRASH");
  const char* seed_text = std::getenv("LITHOSCAN_CRASH_SEED");
  const char* max_text = std::getenv("LITHOSCAN_CRASH_MAX");
  if ((!spec || !*spec) && (!seed_text || !*seed_text)) return true;
  std::string names;
  for (const auto& i : kCrashPoints) names += (names.empty() ? "" : ", ") + std::string(i.name);
  Armed a{};
  if (seed_text && *seed_text) {
    std::uint64_t seed = 0;
    std::uint32_t max_count = 8;
    if (!crash_parse_number(seed_text, seed)) {
      crash_say(fmt::format("lithoscan: LITHOSCAN_CRASH_SEED='{}' is not a whole number; nothing armed\n", seed_text));
      return false;
    }
    if (max_text && *max_text && (!crash_parse_number(max_text, max_count) || max_count == 0)) {
      crash_say(fmt::format("lithoscan: LITHOSCAN_CRASH_MAX='{}' is not a whole number >= 1; nothing armed\n", max_text));
      return false;
    }
    a = from_seed(seed, max_count);
  } else {
    const std::string_view s(spec);
    const auto colon = s.find(':');
    const auto p = parse(s.substr(0, colon));
    if (!p) {
      crash_say(fmt::format("lithoscan: LITHOSCAN_CRASH='{}': unknown crash point (known: {}); nothing armed\n", spec, names));
      return false;
    }
    a = {*p, 1, std::nullopt};
    if (colon != std::string_view::npos && (!crash_parse_number(s.substr(colon + 1), a.count) || a.count == 0)) {
      crash_say(fmt::format("lithoscan: LITHOSCAN_CRASH='{}': the count after ':' must be a whole number >= 1; nothing armed\n", spec));
      return false;
    }
  }
  crash_say(fmt::format("lithoscan: crash point armed: {}:{}{}\n", name(a.point), a.count,
                        a.seed ? fmt::format(" (LITHOSCAN_CRASH_SEED={})", *a.seed) : std::string()));
  arm(a);
  return true;
}

void detail::hit_slow(Point p) noexcept {
  if (static_cast<Point>(g_crash_point.load(std::memory_order_relaxed)) != p) return;
  const std::uint32_t left = g_crash_left.fetch_sub(1, std::memory_order_acq_rel);
  if (left != 1) return;  // not yet (or already past: 0 wraps, never 1 again)
  try {
    crash_say(fmt::format("lithoscan: crash point {} reached: SIGKILL\n", name(p)));
  } catch (...) {
  }
  ::kill(::getpid(), SIGKILL);
  ::_exit(137);
}

}  // namespace lithoscan::crash
