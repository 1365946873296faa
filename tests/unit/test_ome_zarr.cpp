// SPDX-License-Identifier: GPL-3.0-or-later
// The OME-Zarr writer and reader: round trips of every codec and both pixel types against the frames
// written and a slow 2 x 2 mean reference for the pyramid, a partial stack read while it is written,
// the rebuild from an OME-TIFF (resume), and refusals of bad stores naming the file.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/ome_zarr.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::formats;
namespace fs = std::filesystem;

namespace {

OmeMetadata zarr_meta(std::uint32_t w, std::uint32_t h, PixelType t, int channels) {
  OmeMetadata m;
  m.image_name = "zarr-test";
  m.width = w;
  m.height = h;
  m.pixel_type = t;
  m.significant_bits = t == PixelType::u8 ? 8 : 12;
  m.voxel = VoxelSize{0.5, 0.75, 2.0};
  const char* names[] = {"fluorescence", "reflection", "transmission"};
  for (int c = 0; c < channels; ++c) m.channels.push_back({names[c], 488.0});
  return m;
}

// Pseudo-random pixels (a hash of position, slice and channel), so every chunk differs.
std::uint32_t value(std::uint32_t x, std::uint32_t y, std::uint32_t z, std::uint32_t c) {
  std::uint32_t v = x * 73856093U ^ y * 19349663U ^ z * 83492791U ^ c * 2654435761U;
  v ^= v >> 13;
  v *= 0x5bd1e995U;
  return v ^ (v >> 15);
}

FrameSet zarr_slice(const OmeMetadata& m, std::uint32_t z) {
  FrameSet out;
  for (std::uint32_t c = 0; c < m.channels.size(); ++c) {
    auto f = Frame::allocate(m.width, m.height, m.pixel_type);
    for (std::uint32_t y = 0; y < m.height; ++y) {
      for (std::uint32_t x = 0; x < m.width; ++x) {
        const std::size_t i = std::size_t{y} * m.width + x;
        // Smooth plus noise, so that compression has something to do and is not trivial.
        const std::uint32_t v = (x + 2 * y + 3 * z) + value(x, y, z, c) % 16;
        if (m.pixel_type == PixelType::u8) f.mutable_pixels8()[i] = static_cast<std::uint8_t>(v % 256);
        else f.mutable_pixels16()[i] = static_cast<std::uint16_t>((v * 37) % 4096);
      }
    }
    out.push_back(f);
  }
  return out;
}

// The reference pyramid: level k+1 pixel = round(mean of the up to 2 x 2 pixels of level k), written
// out the slow way.
Frame reduce(const Frame& f) {
  const std::uint32_t w = (f.width() + 1) / 2, h = (f.height() + 1) / 2;
  Frame out = Frame::allocate(w, h, f.pixel_type());
  for (std::uint32_t y = 0; y < h; ++y) {
    for (std::uint32_t x = 0; x < w; ++x) {
      std::uint32_t sum = 0, n = 0;
      for (std::uint32_t dy = 0; dy < 2; ++dy) {
        for (std::uint32_t dx = 0; dx < 2; ++dx) {
          if (2 * x + dx < f.width() && 2 * y + dy < f.height()) {
            sum += static_cast<std::uint32_t>(f.at(2 * x + dx, 2 * y + dy));
            ++n;
          }
        }
      }
      const std::uint32_t v = (sum + n / 2) / n;
      const std::size_t i = std::size_t{y} * w + x;
      if (f.pixel_type() == PixelType::u8) out.mutable_pixels8()[i] = static_cast<std::uint8_t>(v);
      else out.mutable_pixels16()[i] = static_cast<std::uint16_t>(v);
    }
  }
  return out;
}

bool same_pixels(const Frame& a, const Frame& b) {
  return a.width() == b.width() && a.height() == b.height() && a.pixel_type() == b.pixel_type() && a.bytes() == b.bytes() &&
         std::memcmp(a.data().data(), b.data().data(), a.bytes()) == 0;
}

// Every channel of every level of `dir` equals the frames (level 0) and their reductions.
void expect_store_equals(const fs::path& dir, const OmeMetadata& m, const std::vector<FrameSet>& slices, std::uint32_t levels) {
  auto info = probe_ome_zarr(dir);
  ASSERT_TRUE(info) << info.error().message;
  ASSERT_EQ(info->levels.size(), levels);
  EXPECT_EQ(info->slices, slices.size());
  for (std::uint32_t c = 0; c < m.channels.size(); ++c) {
    std::vector<Frame> expected;
    for (const auto& s : slices) expected.push_back(s[c]);
    for (std::uint32_t k = 0; k < levels; ++k) {
      auto stack = read_ome_zarr(dir, c, k);
      ASSERT_TRUE(stack) << stack.error().message;
      ASSERT_EQ(stack->depth(), slices.size()) << "level " << k;
      EXPECT_EQ(stack->channel(), m.channels[c].name);
      EXPECT_DOUBLE_EQ(stack->voxel_size().x_um, m.voxel.x_um * (1 << k));
      EXPECT_DOUBLE_EQ(stack->voxel_size().y_um, m.voxel.y_um * (1 << k));
      EXPECT_DOUBLE_EQ(stack->voxel_size().z_um, m.voxel.z_um);
      for (std::size_t z = 0; z < slices.size(); ++z) {
        ASSERT_TRUE(same_pixels(stack->slice(z), expected[z])) << "channel " << c << " level " << k << " slice " << z;
      }
      for (auto& f : expected) f = reduce(f);
    }
  }
}

struct Case {
  ZarrCodec codec;
  PixelType type;
};

class OmeZarrRoundTrip : public ::testing::TestWithParam<Case> {};

}  // namespace

TEST_P(OmeZarrRoundTrip, EveryLevelEqualsTheSlicesAndTheirMeans) {
  test::TempDir tmp;
  const auto m = zarr_meta(75, 50, GetParam().type, 2);  // odd width: edge chunks and an odd last column
  OmeZarrOptions o;
  o.codec = GetParam().codec;
  o.chunk_z = 4;
  o.chunk_xy = 32;
  o.levels = 3;
  o.sync = false;
  auto w = OmeZarrWriter::create(tmp / "s.ome.zarr", m, 10, o);
  ASSERT_TRUE(w) << w.error().message;
  std::vector<FrameSet> slices;
  for (std::uint32_t z = 0; z < 10; ++z) {
    slices.push_back(zarr_slice(m, z));
    ASSERT_TRUE(w->append_slice(slices.back()));
  }
  ASSERT_TRUE(w->finish());
  EXPECT_EQ(w->counters().chunks, 2u * 3u * (3u * 2u + 2u * 1u + 1u * 1u));  // channels x z-rows x (chunks of levels 0, 1, 2)
  if (o.codec != ZarrCodec::none) {
    EXPECT_LT(w->counters().stored_bytes, w->counters().raw_bytes);
  }
  auto info = probe_ome_zarr(tmp / "s.ome.zarr");
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(info->compressor, zarr_codec_name(o.codec));
  EXPECT_TRUE(info->complete);
  EXPECT_EQ(info->width, 75u);
  EXPECT_EQ(info->height, 50u);
  EXPECT_EQ(info->channels, 2u);
  EXPECT_EQ(info->pixel_type, m.pixel_type);
  EXPECT_EQ(info->channel_names, (std::vector<std::string>{"fluorescence", "reflection"}));
  EXPECT_TRUE(info->voxel_known);
  EXPECT_EQ(info->levels[1].width, 38u);
  EXPECT_EQ(info->levels[2].height, 13u);
  EXPECT_EQ(info->levels[2].chunk[2], 19u);  // the chunk is clipped to a level smaller than it
  expect_store_equals(tmp / "s.ome.zarr", m, slices, 3);
}

INSTANTIATE_TEST_SUITE_P(Codecs, OmeZarrRoundTrip,
                         ::testing::Values(Case{ZarrCodec::blosc_zstd, PixelType::u16}, Case{ZarrCodec::blosc_lz4, PixelType::u8},
                                           Case{ZarrCodec::zstd, PixelType::u16}, Case{ZarrCodec::none, PixelType::u8}),
                         [](const auto& i) {
                           std::string n(zarr_codec_name(i.param.codec));
                           for (auto& ch : n) if (ch == '-') ch = '_';
                           return n + (i.param.type == PixelType::u8 ? "_u8" : "_u16");
                         });

TEST(OmeZarr, AutomaticLevelsHalveToAtMost64Pixels) {
  test::TempDir tmp;
  const auto m = zarr_meta(300, 130, PixelType::u8, 1);
  auto w = OmeZarrWriter::create(tmp / "a.ome.zarr", m, 1, OmeZarrOptions{.sync = false});
  ASSERT_TRUE(w) << w.error().message;
  EXPECT_EQ(w->levels(), 4u);  // 300 -> 150 -> 75 -> 38
}

TEST(OmeZarr, APartialStackShowsItsCompleteZRowsOnly) {
  test::TempDir tmp;
  const auto m = zarr_meta(40, 30, PixelType::u16, 3);
  OmeZarrOptions o;
  o.chunk_z = 4;
  o.chunk_xy = 16;
  o.levels = 2;
  auto w = OmeZarrWriter::create(tmp / "p.ome.zarr", m, 12, o);
  ASSERT_TRUE(w) << w.error().message;
  std::vector<FrameSet> slices;
  for (std::uint32_t z = 0; z < 3; ++z) {
    slices.push_back(zarr_slice(m, z));
    ASSERT_TRUE(w->append_slice(slices.back()));
  }
  auto empty = probe_ome_zarr(tmp / "p.ome.zarr");
  ASSERT_TRUE(empty) << empty.error().message;
  EXPECT_FALSE(empty->complete);
  EXPECT_EQ(empty->slices, 0u);  // no z-row is complete yet
  for (std::uint32_t z = 3; z < 7; ++z) {
    slices.push_back(zarr_slice(m, z));
    ASSERT_TRUE(w->append_slice(slices.back()));
  }
  // 7 slices appended: one complete z-row of 4 is durable and described; the next is in memory.
  const std::vector<FrameSet> first_row(slices.begin(), slices.begin() + 4);
  expect_store_equals(tmp / "p.ome.zarr", m, first_row, 2);
  EXPECT_FALSE(fs::exists(tmp / "p.ome.zarr/0/0/0/1"));
  ASSERT_TRUE(w->finish());
  expect_store_equals(tmp / "p.ome.zarr", m, slices, 2);
  auto done = probe_ome_zarr(tmp / "p.ome.zarr");
  ASSERT_TRUE(done);
  EXPECT_TRUE(done->complete);
  EXPECT_FALSE(w->append_slice(zarr_slice(m, 7)));
}

TEST(OmeZarr, RebuiltFromTheOmeTiffAndContinued) {
  test::TempDir tmp;
  const auto m = zarr_meta(33, 20, PixelType::u16, 2);
  auto tiff = OmeTiffWriter::create(tmp / "stack.ome.tif", m, 9, TiffFlavour::automatic, false);
  ASSERT_TRUE(tiff) << tiff.error().message;
  std::vector<FrameSet> slices;
  for (std::uint32_t z = 0; z < 6; ++z) {
    slices.push_back(zarr_slice(m, z));
    ASSERT_TRUE(tiff->append_slice(slices.back(), z, 0));
  }
  // What a killed writer leaves: a stray partial store.
  fs::create_directories(tmp / "stack.ome.zarr/0/0/0/0/0");
  test::write_text(tmp / "stack.ome.zarr/0/0/0/0/0/0", "torn");
  OmeZarrOptions o;
  o.chunk_z = 4;
  o.chunk_xy = 16;
  o.levels = 2;
  o.sync = false;
  auto w = rebuild_ome_zarr_from_tiff(tmp / "stack.ome.tif", tmp / "stack.ome.zarr", m, 9, o);
  ASSERT_TRUE(w) << w.error().message;
  EXPECT_EQ(w->slices(), 6u);
  for (std::uint32_t z = 6; z < 9; ++z) {
    slices.push_back(zarr_slice(m, z));
    ASSERT_TRUE(w->append_slice(slices.back()));
  }
  ASSERT_TRUE(w->finish());
  expect_store_equals(tmp / "stack.ome.zarr", m, slices, 2);
  // A TIFF of another size is refused, naming it.
  auto other = rebuild_ome_zarr_from_tiff(tmp / "stack.ome.tif", tmp / "other.ome.zarr", zarr_meta(32, 20, PixelType::u16, 2), 9, o);
  ASSERT_FALSE(other);
  EXPECT_NE(other.error().message.find("stack.ome.tif"), std::string::npos) << other.error().message;
}

TEST(OmeZarr, WriterRefusesBadInput) {
  test::TempDir tmp;
  const auto m = zarr_meta(20, 20, PixelType::u8, 2);
  OmeZarrOptions o;
  o.sync = false;
  o.chunk_z = 0;
  EXPECT_FALSE(OmeZarrWriter::create(tmp / "a.zarr", m, 1, o));
  o.chunk_z = 2;
  auto w = OmeZarrWriter::create(tmp / "a.zarr", m, 4, o);
  ASSERT_TRUE(w) << w.error().message;
  EXPECT_FALSE(OmeZarrWriter::create(tmp / "a.zarr", m, 1, o)) << "an existing directory must not be overwritten";
  auto wrong = zarr_slice(zarr_meta(21, 20, PixelType::u8, 2), 0);
  auto r = w->append_slice(wrong);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("a.zarr"), std::string::npos) << r.error().message;
  EXPECT_FALSE(w->append_slice(FrameSet{zarr_slice(m, 0)[0]}));  // one frame for two channels
  ASSERT_TRUE(w->append_plane(0, zarr_slice(m, 0)[0]));
  EXPECT_FALSE(w->finish()) << "channel 1 has fewer slices than channel 0";
}

namespace {

// A finished two-level store of 6 slices (chunk_z 4) to damage.
fs::path good_store(const test::TempDir& tmp) {
  const auto m = zarr_meta(24, 20, PixelType::u16, 1);
  OmeZarrOptions o;
  o.chunk_z = 4;
  o.chunk_xy = 16;
  o.levels = 2;
  o.sync = false;
  const fs::path dir = tmp / "bad.ome.zarr";
  auto w = OmeZarrWriter::create(dir, m, 6, o);
  EXPECT_TRUE(w);
  for (std::uint32_t z = 0; z < 6; ++z) EXPECT_TRUE(w->append_slice(zarr_slice(m, z)));
  EXPECT_TRUE(w->finish());
  EXPECT_TRUE(read_ome_zarr(dir));
  return dir;
}

void expect_refused(const fs::path& dir, const std::string& names, const std::string& says) {
  auto r = read_ome_zarr(dir, 0, 1);
  ASSERT_FALSE(r) << "a damaged store was read";
  EXPECT_EQ(r.error().code, Errc::parse_error);
  EXPECT_NE(r.error().message.find(names), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find(says), std::string::npos) << r.error().message;
}

void replace_in(const fs::path& file, const std::string& from, const std::string& to) {
  std::string text = test::read_text(file);
  const auto at = text.find(from);
  ASSERT_NE(at, std::string::npos) << from << " not in " << file;
  text.replace(at, from.size(), to);
  test::write_text(file, text);
}

}  // namespace

TEST(OmeZarr, ReaderRefusesDamagedStoresNamingTheFile) {
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    fs::remove(dir / "1/0/0/1/0/0");
    expect_refused(dir, "bad.ome.zarr/1/0/0/1/0/0", "missing chunk");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    const auto chunk = dir / "1/0/0/0/0/0";
    std::string bytes = test::read_text(chunk);
    test::write_text(chunk, bytes.substr(0, bytes.size() / 2));
    expect_refused(dir, "bad.ome.zarr/1/0/0/0/0/0", "blosc");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    replace_in(dir / "1/.zarray", "\"<u2\"", "\"<f4\"");
    expect_refused(dir, "bad.ome.zarr/1/.zarray", "dtype '<f4'");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    replace_in(dir / "1/.zarray", "\"chunks\": [\n    1,\n    1,\n    4,", "\"chunks\": [\n    1,\n    1,\n    2,");
    expect_refused(dir, "bad.ome.zarr/1/0/0/0/0/0", "chunk shape needs");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    replace_in(dir / ".zattrs", "\"multiscales\"", "\"multiscalez\"");
    expect_refused(dir, "bad.ome.zarr/.zattrs", "multiscales");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    test::write_text(dir / "0/.zarray", "{\"zarr_format\": 2, \"shape\": [1, 1,");
    expect_refused(dir, "bad.ome.zarr/0/.zarray", "not JSON");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    // A shape that would need terabytes is refused before anything is allocated.
    replace_in(dir / "1/.zarray", "\"shape\": [\n    1,\n    1,\n    6,\n    10,\n    12", "\"shape\": [\n    1,\n    1,\n    6,\n    9000000,\n    9000000");
    expect_refused(dir, "bad.ome.zarr/1/.zarray", "limit");
  }
  {
    test::TempDir tmp;
    const auto dir = good_store(tmp);
    fs::remove(dir / "1/.zarray");
    expect_refused(dir, "bad.ome.zarr/1/.zarray", "missing");
  }
  test::TempDir tmp;
  auto none = read_ome_zarr(tmp / "nothing.ome.zarr");
  ASSERT_FALSE(none);
  EXPECT_EQ(none.error().code, Errc::not_found);
}
