// SPDX-License-Identifier: GPL-3.0-or-later
// The chainage tiler's plan (processing/tunnel/tiler.hpp): tile lengths from the point density and the
// memory budget, the overlap against the stages' neighbourhoods, memory sizes as users write them.
#include <gtest/gtest.h>

#include "lithoscan/processing/tunnel/tiler.hpp"

using namespace lithoscan;
namespace tun = lithoscan::processing::tunnel;

TEST(TunnelTilePlan, MemorySizesAsUsersWriteThem) {
  EXPECT_EQ(*tun::parse_memory_size("2G"), 2ull << 30);
  EXPECT_EQ(*tun::parse_memory_size("512M"), 512ull << 20);
  EXPECT_EQ(*tun::parse_memory_size("1.5GB"), 3ull << 29);
  EXPECT_EQ(*tun::parse_memory_size("64KiB"), 64ull << 10);
  EXPECT_EQ(*tun::parse_memory_size("1000"), 1000u);
  for (const char* bad : {"", "lots", "-1G", "2X", "0"}) {
    auto r = tun::parse_memory_size(bad);
    ASSERT_FALSE(r) << bad;
    EXPECT_NE(r.error().message.find("--max-memory"), std::string::npos) << r.error().message;
  }
}

TEST(TunnelTilePlan, OverlapCoversEveryNeighbourhood) {
  tun::TunnelParams p;
  const double o = tun::tile_overlap_m(p);
  EXPECT_GE(o, p.hole_max_m + 2.0 * std::sqrt(3.0) * p.voxel_m);  // a filled hole and a voxel's points
  EXPECT_GE(o, 4.0 * p.alpha_m);
  p.hole_max_m = 10.0;
  EXPECT_GE(tun::tile_overlap_m(p), 10.0);
}

TEST(TunnelTilePlan, TilesFollowTheDensityAndCoverTheDesign) {
  // 100 m in 0.5 m bins: 1000 points a bin, 5000 in the bins of [40, 50) m.
  std::vector<std::uint64_t> hist(200, 1000);
  for (int b = 80; b < 100; ++b) hist[static_cast<std::size_t>(b)] = 5000;
  const double overlap = 2.0;
  const std::uint64_t budget = static_cast<std::uint64_t>(60000 * tun::kTileBytesPerPoint);
  auto plan = tun::plan_tiles(hist, 0.5, 100.0, overlap, budget, 0.0, "x");
  ASSERT_TRUE(plan) << plan.error().message;
  ASSERT_GE(plan->tiles.size(), 3u);
  double covered = 0.0, dense_len = 1e9, sparse_len = 0.0;
  for (std::size_t k = 0; k < plan->tiles.size(); ++k) {
    const auto& t = plan->tiles[k];
    EXPECT_LE(t.points, 60000u);
    if (k > 0) {
      EXPECT_DOUBLE_EQ(t.own_start, plan->tiles[k - 1].own_end);  // no gap, no overlap in ownership
    }
    covered += t.own_end - t.own_start;
    const double len = t.own_end - t.own_start;
    if (t.own_start >= 40.0 && t.own_end <= 50.0) dense_len = std::min(dense_len, len);
    if (t.own_end <= 38.0) sparse_len = std::max(sparse_len, len);
  }
  EXPECT_DOUBLE_EQ(plan->tiles.front().own_start, 0.0);
  EXPECT_DOUBLE_EQ(covered, 100.0);
  EXPECT_LT(dense_len, sparse_len);  // shorter tiles where the scan is denser
  // Fixed lengths.
  plan = tun::plan_tiles(hist, 0.5, 100.0, overlap, 0, 10.0, "x");
  ASSERT_TRUE(plan);
  EXPECT_EQ(plan->tiles.size(), 10u);
  // 93 m in 10 m tiles: the last 3 m go to the ninth tile rather than a sliver of their own.
  plan = tun::plan_tiles(std::span(hist).first(186), 0.5, 93.0, overlap, 0, 10.0, "x");
  ASSERT_TRUE(plan);
  ASSERT_EQ(plan->tiles.size(), 9u);
  EXPECT_DOUBLE_EQ(plan->tiles.back().own_end, 93.0);
  // Too small for the densest tile: refused, naming the option and where.
  auto r = tun::plan_tiles(hist, 0.5, 100.0, overlap, 1000 * static_cast<std::uint64_t>(tun::kTileBytesPerPoint), 0.0, "1 MB");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::invalid_argument);
  EXPECT_NE(r.error().message.find("--max-memory 1 MB: too small for one tile: chainage"), std::string::npos) << r.error().message;
}
