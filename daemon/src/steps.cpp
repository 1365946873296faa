// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/daemon/steps.hpp"

#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/processing/summary.hpp"

namespace lithoscan::daemon {
namespace {

Result<void> require_kind(const std::string& step, const StepContext& c, std::string_view kind) {
  if (c.kind == kind) return {};
  return fail(Errc::invalid_argument, "processing '{}' works on {} runs, not on a {} plan", step, kind == "zstack" ? "z-stack" : "laser-scan",
              c.kind == "zstack" ? "z-stack" : "laser-scan");
}

}  // namespace

void StepRegistry::add(std::string name, std::string description, StepFactory factory) {
  entries_.push_back({std::move(name), std::move(description), std::move(factory)});
}

void StepRegistry::add_slice_step(std::string name, std::string description, std::string channel,
                                  std::function<Result<std::unique_ptr<processing::SliceConsumer>>(const StepContext&)> make) {
  const std::string step = name;
  add(std::move(name), std::move(description),
      [step, channel, make = std::move(make)](const StepContext& c) -> Result<std::vector<StepBinding>> {
        LITHOSCAN_TRY(require_kind(step, c, "zstack"));
        if (c.channels.empty()) return fail(Errc::invalid_argument, "processing '{}': the run has no channels", step);
        std::size_t index = 0;
        if (!channel.empty()) {
          auto it = std::find(c.channels.begin(), c.channels.end(), channel);
          if (it == c.channels.end()) {
            return fail(Errc::invalid_argument, "processing '{}' needs the '{}' channel (the plan acquires: {})", step, channel,
                        fmt::join(c.channels, ", "));
          }
          index = static_cast<std::size_t>(it - c.channels.begin());
        }
        auto consumer = make(c);
        if (!consumer) return fail(consumer.error());
        std::vector<StepBinding> out;
        out.push_back({step, c.channels[index], index, std::move(*consumer), nullptr});
        return out;
      });
}

void StepRegistry::add_sector_step(std::string name, std::string description,
                                   std::function<Result<std::unique_ptr<processing::SectorConsumer>>(const StepContext&)> make) {
  const std::string step = name;
  add(std::move(name), std::move(description), [step, make = std::move(make)](const StepContext& c) -> Result<std::vector<StepBinding>> {
    LITHOSCAN_TRY(require_kind(step, c, "laser_scan"));
    auto consumer = make(c);
    if (!consumer) return fail(consumer.error());
    std::vector<StepBinding> out;
    out.push_back({step, "", 0, nullptr, std::move(*consumer)});
    return out;
  });
}

std::vector<std::string> StepRegistry::names() const {
  std::vector<std::string> out;
  for (const auto& e : entries_) out.push_back(e.name);
  return out;
}

std::string StepRegistry::description(std::string_view name) const {
  for (const auto& e : entries_) {
    if (e.name == name) return e.description;
  }
  return {};
}

Result<std::vector<StepBinding>> StepRegistry::bind(std::string_view name, const StepContext& context) const {
  for (const auto& e : entries_) {
    if (e.name == name) return e.factory(context);
  }
  return fail(Errc::not_found, "processing '{}' is not available (available: {})", name, fmt::join(names(), ", "));
}

void register_builtin_steps(StepRegistry& registry) {
  registry.add("summary", "per-slice intensity statistics and a maximum-intensity projection PNG of every channel",
               [](const StepContext& c) -> Result<std::vector<StepBinding>> {
                 LITHOSCAN_TRY(require_kind("summary", c, "zstack"));
                 std::vector<StepBinding> out;
                 for (std::size_t i = 0; i < c.channels.size(); ++i) {
                   out.push_back({"summary", c.channels[i], i,
                                  std::make_unique<processing::SummaryStep>(processing::SummaryParams{c.channels[i], c.voxel}), nullptr});
                 }
                 return out;
               });
}

}  // namespace lithoscan::daemon
