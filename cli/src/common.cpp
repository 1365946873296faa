// SPDX-License-Identifier: GPL-3.0-or-later
#include "common.hpp"

#include <unistd.h>

#include <cstdio>

#include <fmt/format.h>

#include "lithoscan/backends/register_all.hpp"

namespace lithoscan::cli {

int report(const Error& error) {
  fmt::print(stderr, "lithoscan: {}\n", error.message);
  return exit_code(error.code) == 2 ? kExitBadInput : kExitFailure;
}

std::vector<CommandAdder>& commands() {
  static std::vector<CommandAdder> list;
  return list;
}

void InstrumentOptions::add_to(CLI::App& cmd) {
  auto* p = cmd.add_option("--profile", profile, "Instrument profile (YAML), e.g. config/sim-confocal.yaml");
  auto* s = cmd.add_flag("--sim", sim, "Use the built-in simulated confocal microscope");
  p->excludes(s);
}

Result<acquisition::Instrument> open_instrument(const InstrumentOptions& options, bool initialize) {
  Result<ConfigNode> profile = options.profile.empty()
                                   ? parse_config(acquisition::builtin_sim_confocal_profile(), "built-in sim-confocal profile")
                                   : load_config_file(options.profile);
  if (!profile) return fail(profile.error());
  return acquisition::open_instrument(*profile, backends::builtin_registry(), initialize);
}

namespace {
volatile std::sig_atomic_t g_interrupted = 0;
extern "C" void on_interrupt_signal(int) { g_interrupted = 1; }
}  // namespace

InterruptWatcher::InterruptWatcher(std::function<void()> on_interrupt) {
  g_interrupted = 0;
  previous_int_ = std::signal(SIGINT, on_interrupt_signal);
  previous_term_ = std::signal(SIGTERM, on_interrupt_signal);
  watcher_ = std::jthread([fn = std::move(on_interrupt)](std::stop_token stop) {
    while (!stop.stop_requested()) {
      if (g_interrupted) {
        fn();
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  });
}

InterruptWatcher::~InterruptWatcher() {
  watcher_.request_stop();
  if (watcher_.joinable()) watcher_.join();
  std::signal(SIGINT, previous_int_);
  std::signal(SIGTERM, previous_term_);
}

void print_files(const std::vector<std::filesystem::path>& files) {
  fmt::print("Wrote:\n");
  for (const auto& f : files) {
    std::error_code ec;
    const auto size = std::filesystem::file_size(f, ec);
    fmt::print("  {} ({:.1f} MB)\n", f.string(), ec ? 0.0 : static_cast<double>(size) / 1e6);
  }
}

ProgressBar::ProgressBar(std::string label, std::uint64_t total, bool enabled)
    : label_(std::move(label)), total_(total == 0 ? 1 : total), enabled_(enabled), tty_(::isatty(STDERR_FILENO) == 1) {}

void ProgressBar::update(std::uint64_t done, const std::string& detail) {
  done_ = done;
  draw(false, detail);
}

void ProgressBar::finish(const std::string& detail) { draw(true, detail); }

void ProgressBar::draw(bool final, const std::string& detail) {
  if (!enabled_) return;
  const double fraction = std::min(1.0, static_cast<double>(done_) / static_cast<double>(total_));
  const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count();
  const double rate = elapsed > 0 ? static_cast<double>(done_) / elapsed : 0.0;
  const double eta = rate > 0 ? static_cast<double>(total_ - std::min(done_, total_)) / rate : 0.0;
  if (tty_) {
    constexpr int width = 30;
    const int filled = static_cast<int>(fraction * width);
    fmt::print(stderr, "\r{} [{}{}] {}/{} {:.1f}/s ETA {:.0f} s {}\x1b[K", label_, std::string(static_cast<std::size_t>(filled), '#'),
               std::string(static_cast<std::size_t>(width - filled), '.'), done_, total_, rate, eta, detail);
    if (final) fmt::print(stderr, "\n");
    std::fflush(stderr);
    return;
  }
  const int decile = static_cast<int>(fraction * 10);
  if (final && decile == last_decile_ && detail.empty()) return;  // already printed at 100 %
  if (decile != last_decile_ || final) {
    last_decile_ = decile;
    fmt::print(stderr, "{} {}/{} ({:.0f} %) {}\n", label_, done_, total_, 100 * fraction, detail);
  }
}

}  // namespace lithoscan::cli
