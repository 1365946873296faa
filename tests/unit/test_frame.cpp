// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "lithoscan/core/frame.hpp"

using namespace lithoscan;

TEST(Frame, AllocatesZeroedPixelsOfTheRightSize) {
  auto f = Frame::allocate(7, 5, PixelType::u16);
  EXPECT_EQ(f.bytes(), 7u * 5u * 2u);
  EXPECT_EQ(f.pixels16().size(), 35u);
  for (auto v : f.pixels16()) EXPECT_EQ(v, 0);
  EXPECT_TRUE(f.validate());
}

TEST(Frame, AMovedFromFrameIsEmptyNotADanglingView) {
  auto f = Frame::allocate(4, 3, PixelType::u8);
  f.mutable_pixels8()[2] = 9;
  f.z_index = 5;
  Frame g = std::move(f);
  EXPECT_EQ(g.at(2, 0), 9.0);
  EXPECT_EQ(g.z_index, 5);
  EXPECT_EQ(g.width(), 4u);
  EXPECT_TRUE(f.empty());  // NOLINT(bugprone-use-after-move): the moved-from state is what is tested
  EXPECT_EQ(f.width(), 0u);
  EXPECT_TRUE(f.data().empty());
  Frame h;
  h = std::move(g);
  EXPECT_EQ(h.at(2, 0), 9.0);
  EXPECT_TRUE(g.empty());
}

TEST(Frame, CopiesSharePixels) {
  auto f = Frame::allocate(4, 4, PixelType::u8);
  Frame g = f;
  f.mutable_pixels8()[5] = 42;
  EXPECT_EQ(g.at(1, 1), 42.0);
}

TEST(Frame, TruncatedFrameFailsValidation) {
  auto f = Frame::allocate(16, 16, PixelType::u8);
  f.channel = "fluorescence";
  f.truncate(100);
  auto r = f.validate();
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::corrupted_data);
  EXPECT_NE(r.error().message.find("100 bytes, expected 256"), std::string::npos) << r.error().message;
}

TEST(ImageStack, RefusesASliceOfAnotherSize) {
  ImageStack s(VoxelSize{1, 1, 1}, "c");
  ASSERT_TRUE(s.append(Frame::allocate(8, 8, PixelType::u8)));
  auto r = s.append(Frame::allocate(8, 9, PixelType::u8));
  ASSERT_FALSE(r);
  EXPECT_EQ(s.depth(), 1u);
  EXPECT_FALSE(s.append(Frame::allocate(8, 8, PixelType::u16)));
}
