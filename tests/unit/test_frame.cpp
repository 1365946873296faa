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

TEST(FrameStore, CopiesKeepTheirPixelsAndMetadataAcrossBlocksAndOutliveTheSourceAndTheStore) {
  // Blocks of 1000 bytes: three 300-byte frames to a block, so ten frames fill four blocks.
  FrameStore store(1000);
  std::vector<const std::byte*> where;
  for (std::uint32_t i = 0; i < 10; ++i) {
    auto f = Frame::allocate(10, 15, PixelType::u16);  // 300 bytes
    auto px = f.mutable_pixels16();
    for (std::size_t k = 0; k < px.size(); ++k) px[k] = static_cast<std::uint16_t>(1000 * i + k);
    f.z_index = static_cast<std::int32_t>(i);
    f.z_um = 0.5 * i;
    f.channel = "fluorescence";
    f.significant_bits = 12;
    const Frame& c = store.add(f);
    EXPECT_NE(c.data().data(), f.data().data());  // a copy, not the producer's buffer
    where.push_back(c.data().data());
  }  // each source frame is gone here
  EXPECT_EQ(store.blocks(), 4u);
  ASSERT_EQ(store.size(), 10u);
  // Frames of one block are packed one after the other.
  EXPECT_EQ(where[1] - where[0], 300);
  EXPECT_EQ(where[2] - where[1], 300);
  std::vector<Frame> kept(store.size());
  for (std::size_t i = 0; i < store.size(); ++i) kept[i] = store[i];
  store.clear();
  EXPECT_TRUE(store.empty());
  for (std::uint32_t i = 0; i < 10; ++i) {
    const Frame& c = kept[i];
    ASSERT_TRUE(c.validate());
    EXPECT_EQ(c.width(), 10u);
    EXPECT_EQ(c.height(), 15u);
    EXPECT_EQ(c.pixel_type(), PixelType::u16);
    EXPECT_EQ(c.z_index, static_cast<std::int32_t>(i));
    EXPECT_DOUBLE_EQ(c.z_um, 0.5 * i);
    EXPECT_EQ(c.channel, "fluorescence");
    EXPECT_EQ(c.significant_bits, 12);
    const auto px = c.pixels16();
    for (std::size_t k = 0; k < px.size(); ++k) ASSERT_EQ(px[k], static_cast<std::uint16_t>(1000 * i + k)) << "frame " << i << " pixel " << k;
  }
}

TEST(FrameStore, AFrameLargerThanABlockGetsABlockOfItsOwn) {
  FrameStore store(100);
  auto big = Frame::allocate(20, 20, PixelType::u8);  // 400 bytes
  big.mutable_pixels8()[399] = 7;
  auto small = Frame::allocate(5, 5, PixelType::u8);
  small.mutable_pixels8()[0] = 3;
  store.add(small);
  store.add(big);
  store.add(small);
  EXPECT_EQ(store.blocks(), 3u);
  EXPECT_EQ(store[1].pixels8()[399], 7);
  EXPECT_EQ(store[0].pixels8()[0], 3);
  EXPECT_EQ(store[2].pixels8()[0], 3);
}
