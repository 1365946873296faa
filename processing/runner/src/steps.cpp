// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/runner/steps.hpp"

#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/processing/summary.hpp"

namespace lithoscan::processing {
namespace {

std::string_view kind_words(std::string_view kind) { return kind == "zstack" ? "z-stack" : "laser-scan"; }

// A one-stack step after a FusedSource: the tiles' slices pass it by; the fused mosaic is fed to it.
class FusedFeed final : public SliceConsumer {
 public:
  FusedFeed(std::unique_ptr<SliceConsumer> inner, std::string source) : inner_(std::move(inner)), source_(std::move(source)) {}
  Result<void> consume(const Frame&, std::uint32_t) override { return {}; }
  Result<void> fused(const Frame& slice, std::uint32_t z) {
    ++fed_;
    return inner_->consume(slice, z);
  }
  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override {
    if (fed_ == 0) return fail(Errc::not_found, "no fused mosaic to work on ('{}' made none)", source_);
    return inner_->finish(out_dir, progress);
  }

 private:
  std::unique_ptr<SliceConsumer> inner_;
  std::string source_;
  std::uint32_t fed_ = 0;
};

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
  if (!context.tile_scan()) {
    for (const auto& step : steps) {
      auto b = bind(step, context);
      if (!b) return fail(b.error());
      for (auto& x : *b) bindings.push_back(std::move(x));
    }
    return bindings;
  }
  if (context.time_points > 1 && !steps.empty()) {
    return fail(Errc::invalid_argument, "{}{}processing '{}': a time series ({} time points) is not processed as it runs (one mosaic per "
                "time point is not built yet): run lithoscan stitch on one time point's tiles/tTTT_tile*.ome.tif",
                steps.front().location, steps.front().location.empty() ? "" : ": ", steps.front().name, context.time_points);
  }
  // The steps after a FusedSource see one z-stack: the fused mosaic (its depth not known before).
  StepContext fused = context;
  fused.tiles = 0;
  fused.tile_nominal_um.clear();
  fused.slices_planned = 0;
  fused.run_dir.clear();
  FusedSource* source = nullptr;
  std::string source_step;
  for (const auto& step : steps) {
    auto b = bind(step, context);
    if (!b) return fail(b.error());
    const bool tiled = std::all_of(b->begin(), b->end(), [](const StepBinding& x) { return dynamic_cast<TileStep*>(x.consumer.get()) != nullptr; });
    if (tiled) {
      for (auto& x : *b) {
        if (auto* s = dynamic_cast<FusedSource*>(x.consumer.get())) {
          source = s;
          source_step = x.step;
        }
        bindings.push_back(std::move(x));
      }
      continue;
    }
    const std::string where = step.location.empty() ? std::string() : step.location + ": ";
    if (source == nullptr) {
      return fail(Errc::invalid_argument, "{}processing '{}' works on one stack, not on the tiles of a tile scan: put 'stitch' before it "
                  "(it then works on the fused mosaic), e.g. processing: [stitch, {}]", where, step.name, step.name);
    }
    auto rebound = bind(step, fused);
    if (!rebound) return fail(rebound.error());
    for (auto& x : *rebound) {
      if (!x.consumer) return fail(Errc::invalid_argument, "{}processing '{}' does not take a z-stack (the fused mosaic)", where, step.name);
      if (x.channel_index != source->fused_channel()) {
        return fail(Errc::invalid_argument, "{}processing '{}' on channel '{}': after '{}' only the fused channel '{}' is one volume", where,
                    step.name, x.channel, source_step, context.channels.at(source->fused_channel()));
      }
      auto feed = std::make_unique<FusedFeed>(std::move(x.consumer), source_step);
      FusedFeed* raw = feed.get();
      source->add_fused_sink([raw](const Frame& f, std::uint32_t z) { return raw->fused(f, z); });
      x.consumer = std::move(feed);
      bindings.push_back(std::move(x));
    }
  }
  return bindings;
}

std::string tile_stack_file(std::uint32_t stack, std::uint32_t tiles) {
  return fmt::format("tiles/t{:03}_tile{:03}.ome.tif", stack / std::max(tiles, 1u), stack % std::max(tiles, 1u));
}

TileStep::TileStep(const StepContext& context)
    : slices_(std::max(context.slices_planned, 1u)), tiles_(std::max(context.tiles, 1u)), nominal_(context.tile_nominal_um) {}

Result<void> TileStep::consume(const Frame& slice, std::uint32_t index) {
  const std::uint32_t stack = index / slices_, z = index % slices_;
  if (!open_ || current_.stack != stack) {
    if (open_) {
      return fail(Errc::internal, "{}: stack {} ended after {} of {} slices (slice {} is of stack {})", current_.file.string(), current_.stack,
                  z, slices_, index, stack);
    }
    if (z != 0) return fail(Errc::internal, "tile scan: slice {} is slice {} of stack {}, its first slices were not fed", index, z, stack);
    current_ = TileInfo{};
    current_.stack = stack;
    current_.tile = stack % tiles_;
    current_.time_point = stack / tiles_;
    if (current_.tile < nominal_.size()) current_.nominal_um = {nominal_[current_.tile][0], nominal_[current_.tile][1], slice.z_um};
    else current_.nominal_um[2] = slice.z_um;
    current_.file = tile_stack_file(stack, tiles_);
    current_.slices = slices_;
    open_ = true;
    LITHOSCAN_TRY(begin_tile(current_));
  }
  LITHOSCAN_TRY(tile_slice(current_, slice, z));
  if (z + 1 == slices_) {
    open_ = false;
    LITHOSCAN_TRY(end_tile(current_));
  }
  return {};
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
