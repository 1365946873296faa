// SPDX-License-Identifier: GPL-3.0-or-later
// The processing runner on a tile scan (issue 21): a TileStep is told where each tile's stack begins
// and ends (tile, time point, nominal position, file) as the slices come through the pipeline; a
// one-stack step is refused on a tile scan unless a FusedSource comes before it, and then it is fed the
// fused volume the source makes in its finish(); a time series is refused.
#include <gtest/gtest.h>

#include <fmt/format.h>

#include "lithoscan/processing/runner/pipeline.hpp"
#include "lithoscan/processing/runner/steps.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::processing;

namespace {

// Records what it is told; its finish() makes a "fused" volume of `fused_slices` slices for its sinks.
class RecordingTiles final : public TileStep, public FusedSource {
 public:
  RecordingTiles(const StepContext& c, std::vector<std::string>& log) : TileStep(c), log_(log) {}
  [[nodiscard]] std::size_t fused_channel() const override { return 0; }
  void add_fused_sink(std::function<Result<void>(const Frame&, std::uint32_t)> sink) override { sinks_.push_back(std::move(sink)); }
  Result<Outputs> finish(const std::filesystem::path&, const ProgressCallback&) override {
    for (std::uint32_t z = 0; z < 3; ++z) {
      Frame f = Frame::allocate(4, 4, PixelType::u8);
      for (auto& s : sinks_) LITHOSCAN_TRY(s(f, z));
    }
    log_.push_back("finish");
    return Outputs{};
  }

 protected:
  Result<void> begin_tile(const TileInfo& t) override {
    log_.push_back(fmt::format("begin {} t{} tile{} ({:g}, {:g}, {:g}) {}", t.stack, t.time_point, t.tile, t.nominal_um[0], t.nominal_um[1],
                               t.nominal_um[2], t.file.generic_string()));
    return {};
  }
  Result<void> tile_slice(const TileInfo& t, const Frame&, std::uint32_t z) override {
    log_.push_back(fmt::format("slice {} z{}", t.stack, z));
    return {};
  }
  Result<void> end_tile(const TileInfo& t) override {
    log_.push_back(fmt::format("end {}", t.stack));
    return {};
  }

 private:
  std::vector<std::string>& log_;
  std::vector<std::function<Result<void>(const Frame&, std::uint32_t)>> sinks_;
};

class OneStack final : public SliceConsumer {
 public:
  explicit OneStack(std::vector<std::string>& log) : log_(log) {}
  Result<void> consume(const Frame&, std::uint32_t index) override {
    log_.push_back(fmt::format("one-stack {}", index));
    return {};
  }
  Result<Outputs> finish(const std::filesystem::path&, const ProgressCallback&) override {
    log_.push_back("one-stack finish");
    return Outputs{};
  }

 private:
  std::vector<std::string>& log_;
};

std::string one_bound_as;  // how "one" was last bound

StepRegistry registry(std::vector<std::string>& log) {
  StepRegistry r;
  r.add("tiles", "records tiles", [&log](const StepContext& c, const StepSpec&) -> Result<std::vector<StepBinding>> {
    std::vector<StepBinding> out;
    out.push_back({"tiles", c.channels[0], 0, std::make_unique<RecordingTiles>(c, log), nullptr});
    return out;
  });
  r.add("one", "one stack", [&log](const StepContext& c, const StepSpec&) -> Result<std::vector<StepBinding>> {
    one_bound_as = fmt::format("tiles {} run_dir '{}'", c.tiles, c.run_dir.string());
    std::vector<StepBinding> out;
    out.push_back({"one", c.channels[0], 0, std::make_unique<OneStack>(log), nullptr});
    return out;
  });
  return r;
}

StepContext tile_context(const std::filesystem::path& dir) {
  StepContext c;
  c.channels = {"fluorescence"};
  c.voxel = {1, 1, 1};
  c.slices_planned = 2;
  c.run_dir = dir;
  c.tiles = 2;
  c.tile_nominal_um = {{-10, 0}, {10, 0}};
  return c;
}

}  // namespace

TEST(TileSteps, ATileStepIsToldWhereEachTileBeginsAndEndsAndTheOneStackStepGetsTheFusedVolume) {
  test::TempDir dir;
  std::vector<std::string> log;
  const auto reg = registry(log);
  auto bindings = reg.bind_all({StepSpec{"tiles", {}, ""}, StepSpec{"one", {}, ""}}, tile_context(dir.path()));
  ASSERT_TRUE(bindings) << bindings.error().message;
  EXPECT_EQ(one_bound_as, "tiles 0 run_dir ''");  // as for one z-stack (the fused volume): no tiles, no stored stack
  ProcessingPipeline pipeline(std::move(*bindings), dir.path(), 4, std::chrono::seconds(10), {});
  for (std::uint32_t k = 0; k < 4; ++k) {
    auto frames = std::make_shared<FrameSet>();
    Frame f = Frame::allocate(4, 4, PixelType::u8);
    f.z_um = 5.0 + (k % 2);
    frames->push_back(f);
    ASSERT_TRUE(pipeline.feed(k, frames));
  }
  pipeline.finish();
  for (const auto& r : pipeline.wait()) EXPECT_FALSE(r.error) << r.step << ": " << r.error->message;
  const std::vector<std::string> want{"begin 0 t0 tile0 (-10, 0, 5) tiles/t000_tile000.ome.tif", "slice 0 z0", "slice 0 z1", "end 0",
                                      "begin 1 t0 tile1 (10, 0, 5) tiles/t000_tile001.ome.tif", "slice 1 z0", "slice 1 z1", "end 1",
                                      "one-stack 0", "one-stack 1", "one-stack 2", "finish", "one-stack finish"};
  EXPECT_EQ(log, want);
}

TEST(TileSteps, OneStackStepsWithoutAFusedSourceAndTimeSeriesAreRefusedNamingTheStep) {
  std::vector<std::string> log;
  const auto reg = registry(log);
  auto c = tile_context({});
  auto refused = reg.bind_all({StepSpec{"one", {}, "plan.yaml:7"}, StepSpec{"tiles", {}, "plan.yaml:7"}}, c);
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, Errc::invalid_argument);
  EXPECT_NE(refused.error().message.find("plan.yaml:7: processing 'one' works on one stack, not on the tiles of a tile scan"), std::string::npos)
      << refused.error().message;
  c.time_points = 3;
  auto series = reg.bind_all({StepSpec{"tiles", {}, ""}}, c);
  ASSERT_FALSE(series);
  EXPECT_NE(series.error().message.find("a time series (3 time points) is not processed as it runs"), std::string::npos) << series.error().message;
  // Not a tile scan: the one-stack step binds as before.
  auto plain = reg.bind_all({StepSpec{"one", {}, ""}}, StepContext{{"fluorescence"}, {1, 1, 1}, 4, {}, "zstack", {}, 0, 1, {}});
  EXPECT_TRUE(plain) << plain.error().message;
}
