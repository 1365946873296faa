// SPDX-License-Identifier: GPL-3.0-or-later
// Plans with tiles: and timelapse: -- parsing, the layout of a grid, the refusals that need no
// instrument (located "plan.yaml:N"), and the round trip through run.json's plan.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/plan.hpp"

using namespace lithoscan;
using namespace lithoscan::acquisition;

namespace {
Result<ZStackPlan> parse(const std::string& text) {
  auto doc = parse_config(text, "plan.yaml");
  if (!doc) return fail(doc.error());
  return parse_zstack_plan(*doc, PlanLimits{{"summary"}, 100000});
}
const std::string kHead = "kind: zstack\nsettings: {format: 128}\nzstack: {start_um: 0, step_um: 1.0, slices: 8}\n";
}  // namespace

TEST(TilePlan, TheIssueExampleParsesToAGridAndATimeSeries) {
  auto p = parse(kHead + "tiles: {grid: [4, 3], overlap: 0.10, order: snake}\ntimelapse: {every_s: 600, count: 12}\n");
  ASSERT_TRUE(p) << p.error().message;
  ASSERT_TRUE(p->tiles);
  EXPECT_EQ(p->tiles->columns, 4u);
  EXPECT_EQ(p->tiles->rows, 3u);
  EXPECT_EQ(p->tile_count(), 12u);
  EXPECT_EQ(p->time_points(), 12u);
  EXPECT_EQ(p->stacks(), 144u);
  ASSERT_TRUE(p->timelapse);
  EXPECT_DOUBLE_EQ(p->timelapse->every_s, 600.0);
  EXPECT_EQ(p->tiles->location, "plan.yaml:4");
  // A plain z-stack is one stack, as before.
  auto plain = parse(kHead);
  ASSERT_TRUE(plain);
  EXPECT_FALSE(plain->multi_stack());
  EXPECT_EQ(plain->stacks(), 1u);
}

TEST(TilePlan, SnakeAndRasterVisitTheGridInTheirOrder) {
  TileSpec t;
  t.columns = 3;
  t.rows = 2;
  t.overlap = 0.2;
  t.centre_um = {100.0, -50.0};
  // field 100 um: neighbours 80 um apart, the grid centred on (100, -50).
  const auto snake = t.layout(100.0, 100.0);
  ASSERT_EQ(snake.size(), 6u);
  const std::vector<std::array<double, 2>> want_snake{{20, -90}, {100, -90}, {180, -90}, {180, -10}, {100, -10}, {20, -10}};
  for (std::size_t i = 0; i < 6; ++i) {
    EXPECT_NEAR(snake[i][0], want_snake[i][0], 1e-9) << i;
    EXPECT_NEAR(snake[i][1], want_snake[i][1], 1e-9) << i;
  }
  t.snake = false;
  const auto raster = t.layout(100.0, 100.0);
  EXPECT_NEAR(raster[3][0], 20.0, 1e-9);
  EXPECT_NEAR(raster[5][0], 180.0, 1e-9);
}

TEST(TilePlan, PositionsAreTakenAsGiven) {
  auto p = parse(kHead + "tiles:\n  positions: [[0, 0], [500, 0], [500, 400.5]]\n");
  ASSERT_TRUE(p) << p.error().message;
  EXPECT_EQ(p->tile_count(), 3u);
  const auto l = p->tiles->layout(778, 778);
  EXPECT_DOUBLE_EQ(l[2][1], 400.5);
}

TEST(TilePlan, BadTilesAndTimeSeriesAreRefusedNamingLineAndLimit) {
  struct Case {
    std::string yaml, words;
  };
  const std::vector<Case> cases{
      {"tiles: {grid: [2, 2], overlap: 0.7}\n", "plan.yaml:4: tiles.overlap: overlap 0.7 is out of range (limits: 0 to 0.5"},
      {"tiles: {grid: [2, 2], overlap: -0.1}\n", "limits: 0 to 0.5"},
      {"tiles: {grid: [2, 2], overlap: 0}\n", "the tiles would not overlap"},
      {"tiles: {grid: [0, 2]}\n", "expected [columns, rows], each 1 to 1000"},
      {"tiles: {grid: [2, 2], positions: [[0, 0]]}\n", "either grid"},
      {"tiles: {grid: [2, 2], order: spiral}\n", "'spiral' is not an order (allowed: snake, raster)"},
      {"tiles: {positions: [[0, 0], [1]]}\n", "tile 1: expected [x_um, y_um]"},
      {"tiles: {grid: [2, 2], spacing: 3}\n", "spacing: unknown key"},
      {"timelapse: {every_s: 0, count: 3}\n", "plan.yaml:4: timelapse.every_s: 0 s is out of range"},
      {"timelapse: {every_s: 10, count: 0}\n", "timelapse.count: 0 is out of range (limits: 1 to 100000)"},
      {"timelapse: {every_s: 10}\n", "count"},
      // (a tile scan's steps are the processing runner's to check: stitch, then one-stack steps)
      {"timelapse: {every_s: 10, count: 2}\nprocessing: [summary]\n", "processing during a time series is not supported yet"},
      {"tiles: {grid: [2, 2]}\noutput: [ome-tiff, ome-zarr]\n", "ome-zarr of a tile scan is its fused mosaic (results/stitch/fused.ome.zarr): add processing: [stitch]"},
      {"focus_map: {points: 5}\n", "plan.yaml:4: focus_map: a focus map needs tiles:"},
      {"tiles: {grid: [2, 2]}\nfocus_map: {method: autofocus}\n", "'autofocus' is not a method (allowed: reflection_peak)"},
      {"tiles: {grid: [2, 2]}\nfocus_map: {range_um: [10, -10]}\n", "below < above"},
      {"tiles: {grid: [2, 2]}\nfocus_map: {points: 0}\n", "focus_map.points: 0 is out of range (limits: 1 to 100)"},
  };
  for (const auto& c : cases) {
    auto p = parse(kHead + c.yaml);
    ASSERT_FALSE(p) << c.yaml;
    EXPECT_NE(p.error().message.find(c.words), std::string::npos) << c.yaml << " -> " << p.error().message;
  }
}

TEST(TilePlan, AFocusMapParsesWithItsDefaults) {
  auto p = parse(kHead + "tiles: {grid: [2, 2]}\nfocus_map: {method: reflection_peak, points: 5}\n");
  ASSERT_TRUE(p) << p.error().message;
  ASSERT_TRUE(p->focus_map);
  EXPECT_EQ(p->focus_map->points, 5u);
  EXPECT_DOUBLE_EQ(p->focus_map->range_um[0], -50.0);
  EXPECT_DOUBLE_EQ(p->focus_map->step_um, 2.0);
  auto doc = parse_config(to_json(*p).dump(), "run.json");
  ASSERT_TRUE(doc);
  auto q = parse_zstack_plan(*doc, PlanLimits{{"summary"}, 100000});
  ASSERT_TRUE(q) << q.error().message;
  ASSERT_TRUE(q->focus_map);
  EXPECT_EQ(q->focus_map->points, 5u);
}

TEST(TilePlan, EngineRefusalsPointAtTheTilesKey) {
  auto p = parse(kHead + "tiles: {grid: [2, 2]}\n");
  ASSERT_TRUE(p);
  const Error e = p->locate(Error{Errc::invalid_argument, "tiles: tile 3 at (900, 0) um leaves the stage travel"});
  EXPECT_EQ(e.message, "plan.yaml:4: tiles: tile 3 at (900, 0) um leaves the stage travel");
}

TEST(TilePlan, RunJsonsPlanParsesBackToTheSamePlan) {
  for (const std::string extra : {"tiles: {grid: [3, 2], overlap: 0.25, order: raster, centre_um: [10, 20]}\ntimelapse: {every_s: 90, count: 4}\n",
                                  "tiles: {positions: [[0, 0], [100, 50]]}\n"}) {
    auto p = parse(kHead + extra);
    ASSERT_TRUE(p) << p.error().message;
    auto doc = parse_config(to_json(*p).dump(), "run.json");
    ASSERT_TRUE(doc);
    auto q = parse_zstack_plan(*doc, PlanLimits{{"summary"}, 100000});
    ASSERT_TRUE(q) << q.error().message;
    ASSERT_TRUE(q->tiles);
    EXPECT_EQ(q->tiles->layout(100, 100), p->tiles->layout(100, 100));
    EXPECT_EQ(q->tile_count(), p->tile_count());
    EXPECT_EQ(q->time_points(), p->time_points());
    if (p->timelapse) {
      EXPECT_DOUBLE_EQ(q->timelapse->every_s, 90.0);
    }
  }
}
