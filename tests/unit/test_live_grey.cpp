// SPDX-License-Identifier: GPL-3.0-or-later
// formats::frame_to_grey: the console's live stream (docs/console.md, GET /api/v1/live/frame.grey), a
// frame reduced by an integer bin, each output pixel the mean of its block (the partial blocks at the
// edges over the pixels they hold) through the contrast stretch of frame_to_png.
#include <gtest/gtest.h>

#include <vector>

#include "lithoscan/formats/png.hpp"

using namespace lithoscan;

namespace {
// 5 x 3, uint16: 0 left of column 3, 1000 from it on. The stretch (0.1 / 99.9 percentiles of the
// sampled pixels) maps 0 to 0 and 1000 to 255, linearly.
Frame live_grey_step_frame() {
  auto f = Frame::allocate(5, 3, PixelType::u16);
  auto px = f.mutable_pixels16();
  for (std::uint32_t y = 0; y < 3; ++y) {
    for (std::uint32_t x = 0; x < 5; ++x) px[y * 5 + x] = x >= 3 ? 1000 : 0;
  }
  return f;
}
std::vector<int> live_grey_row(const formats::GreyImage& g, std::uint32_t y) {
  std::vector<int> row;
  for (std::uint32_t x = 0; x < g.width; ++x) row.push_back(static_cast<unsigned char>(g.pixels[y * g.width + x]));
  return row;
}
}  // namespace

TEST(LiveGrey, BinsAverageTheirBlockAndThePartialBlocksAtTheEdgesTheirOwnPixels) {
  auto g = formats::frame_to_grey(live_grey_step_frame(), 2);
  ASSERT_TRUE(g) << g.error().describe();
  EXPECT_EQ(g->bin, 2u);
  ASSERT_EQ(g->width, 3u);   // columns 0-1, 2-3 and 4
  ASSERT_EQ(g->height, 2u);  // rows 0-1 and 2
  ASSERT_EQ(g->pixels.size(), 6u);
  // 0; the mean of 0 and 1000 (500: half of full scale); 1000 alone.
  EXPECT_EQ(live_grey_row(*g, 0), (std::vector<int>{0, 128, 255}));
  EXPECT_EQ(live_grey_row(*g, 1), (std::vector<int>{0, 128, 255}));
}

TEST(LiveGrey, BinOneIsEveryPixelStretchedAsThePngIs) {
  for (std::uint32_t bin : {0u, 1u}) {  // 0 is taken as 1
    auto g = formats::frame_to_grey(live_grey_step_frame(), bin);
    ASSERT_TRUE(g) << g.error().describe();
    EXPECT_EQ(g->bin, 1u);
    ASSERT_EQ(g->width, 5u);
    ASSERT_EQ(g->height, 3u);
    EXPECT_EQ(live_grey_row(*g, 2), (std::vector<int>{0, 0, 0, 255, 255}));
  }
}

TEST(LiveGrey, AnIncompleteFrameIsAnErrorNotARead) {
  auto f = live_grey_step_frame();
  f.truncate(10);
  auto g = formats::frame_to_grey(f, 2);
  ASSERT_FALSE(g);
}
