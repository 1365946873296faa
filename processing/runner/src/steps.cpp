// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/runner/steps.hpp"

#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/processing/summary.hpp"

namespace lithoscan::processing {
namespace {

std::string_view kind_words(std::string_view kind) { return kind == "zstack" ? "z-stack" : "laser-scan"; }

}  // namespace

std::filesystem::path resolve_path(const StepContext& context, const std::string& file) {
  const std::filesystem::path p(file);
  return p.is_absolute() || context.base_dir.empty() ? p : context.base_dir / p;
}

Result<std::size_t> resolve_channel(std::string_view step, const StepContext& c, const std::string& wanted) {
  if (c.channels.empty()) return fail(Errc::invalid_argument, "processing '{}': the run has no channels", step);
  if (wanted.empty()) return std::size_t{0};
  auto it = std::find(c.channels.begin(), c.channels.end(), wanted);
  if (it == c.channels.end()) {
    return fail(Errc::invalid_argument, "processing '{}' needs the '{}' channel (the plan acquires: {})", step, wanted, fmt::join(c.channels, ", "));
  }
  return static_cast<std::size_t>(it - c.channels.begin());
}

Result<void> require_kind(std::string_view step, const StepContext& c, std::string_view kind) {
  if (c.kind == kind) return {};
  return fail(Errc::invalid_argument, "processing '{}' works on {} runs, not on a {} plan", step, kind_words(kind), kind_words(c.kind));
}

void StepRegistry::add(std::string name, std::string description, StepFactory factory, std::vector<std::string> file_params) {
  entries_.push_back({std::move(name), std::move(description), std::move(factory), std::move(file_params)});
}

void StepRegistry::add_sector_step(std::string name, std::string description,
                                   std::function<Result<std::unique_ptr<SectorConsumer>>(const StepContext&, const StepSpec&)> make,
                                   std::vector<std::string> file_params) {
  const std::string step = name;
  add(std::move(name), std::move(description),
      [step, make = std::move(make)](const StepContext& c, const StepSpec& spec) -> Result<std::vector<StepBinding>> {
        LITHOSCAN_TRY(require_kind(step, c, "laser_scan"));
        auto consumer = make(c, spec);
        if (!consumer) return fail(consumer.error());
        std::vector<StepBinding> out;
        out.push_back({step, "", 0, nullptr, std::move(*consumer)});
        return out;
      },
      std::move(file_params));
}

void StepRegistry::absolute_files(std::vector<StepSpec>& steps, const std::filesystem::path& base_dir) const {
  for (auto& step : steps) {
    const auto e = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& x) { return x.name == step.name; });
    if (e == entries_.end()) continue;  // (bind refuses it, naming the steps there are)
    for (auto& [key, value] : step.params) {
      std::string option = key;
      std::replace(option.begin(), option.end(), '-', '_');  // a plan may write either
      const bool file = std::find(e->file_params.begin(), e->file_params.end(), option) != e->file_params.end();
      if (file && !value.empty() && !std::filesystem::path(value).is_absolute()) {
        value = std::filesystem::absolute(base_dir / value).lexically_normal().string();
      }
    }
  }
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

Result<std::vector<StepBinding>> StepRegistry::bind(const StepSpec& step, const StepContext& context) const {
  for (const auto& e : entries_) {
    if (e.name == step.name) return e.factory(context, step);
  }
  return fail(Errc::not_found, "processing '{}' is not available (available: {})", step.name, fmt::join(names(), ", "));
}

Result<std::vector<StepBinding>> StepRegistry::bind_all(const std::vector<StepSpec>& steps, const StepContext& context) const {
  std::vector<StepBinding> bindings;
  for (const auto& step : steps) {
    auto b = bind(step, context);
    if (!b) return fail(b.error());
    for (auto& x : *b) bindings.push_back(std::move(x));
  }
  return bindings;
}

void register_builtin_steps(StepRegistry& registry) {
  registry.add("summary", "per-slice intensity statistics and a maximum-intensity projection PNG of every channel",
               [](const StepContext& c, const StepSpec& spec) -> Result<std::vector<StepBinding>> {
                 LITHOSCAN_TRY(require_kind("summary", c, "zstack"));
                 if (!spec.params.empty()) {
                   return fail(Errc::invalid_argument, "{}{}processing 'summary' takes no parameters (got '{}')", spec.location,
                               spec.location.empty() ? "" : ": ", spec.params.front().first);
                 }
                 std::vector<StepBinding> out;
                 for (std::size_t i = 0; i < c.channels.size(); ++i) {
                   out.push_back({"summary", c.channels[i], i, std::make_unique<SummaryStep>(SummaryParams{c.channels[i], c.voxel}), nullptr});
                 }
                 return out;
               });
}

}  // namespace lithoscan::processing
