// SPDX-License-Identifier: GPL-3.0-or-later
// The OME-TIFF writer, read back with libtiff itself and with Lithoscan's reader.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <tiffio.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::formats;

namespace {

OmeMetadata meta(std::uint32_t w, std::uint32_t h, PixelType t, int channels) {
  OmeMetadata m;
  m.width = w;
  m.height = h;
  m.pixel_type = t;
  m.significant_bits = t == PixelType::u8 ? 8 : 12;
  m.voxel = VoxelSize{0.75, 0.75, 1.5};
  const char* names[] = {"fluorescence", "reflection", "transmission"};
  for (int c = 0; c < channels; ++c) m.channels.push_back({names[c], 488.0});
  m.objective_name = "20x";
  m.objective_na = 0.5;
  m.objective_magnification = 20;
  m.laser_nm = 488;
  m.annotations = {{"scan_hz", "400"}};
  return m;
}

// Deterministic pixel pattern: value depends on slice, channel and position.
FrameSet slice(const OmeMetadata& m, std::uint32_t z) {
  FrameSet out;
  for (std::size_t c = 0; c < m.channels.size(); ++c) {
    auto f = Frame::allocate(m.width, m.height, m.pixel_type);
    for (std::uint32_t y = 0; y < m.height; ++y)
      for (std::uint32_t x = 0; x < m.width; ++x) {
        const std::uint32_t v = (x * 7 + y * 13 + z * 31 + static_cast<std::uint32_t>(c) * 101) % 4096;
        const std::size_t i = static_cast<std::size_t>(y) * m.width + x;
        if (m.pixel_type == PixelType::u8) f.mutable_pixels8()[i] = static_cast<std::uint8_t>(v % 256);
        else f.mutable_pixels16()[i] = static_cast<std::uint16_t>(v);
      }
    out.push_back(f);
  }
  return out;
}

void expect_pages_match(const std::filesystem::path& file, const OmeMetadata& m, std::uint32_t slices) {
  TIFF* t = TIFFOpen(file.c_str(), "r");
  ASSERT_NE(t, nullptr);
  const std::size_t channels = m.channels.size();
  std::uint32_t page = 0;
  std::vector<std::uint8_t> line(static_cast<std::size_t>(TIFFScanlineSize(t)));
  do {
    std::uint32_t w = 0, h = 0;
    std::uint16_t bits = 0;
    TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
    TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
    TIFFGetField(t, TIFFTAG_BITSPERSAMPLE, &bits);
    ASSERT_EQ(w, m.width);
    ASSERT_EQ(h, m.height);
    ASSERT_EQ(bits, m.pixel_type == PixelType::u8 ? 8 : 16);
    const auto expected = slice(m, page / static_cast<std::uint32_t>(channels))[page % channels];
    for (std::uint32_t y = 0; y < h; y += 7) {
      ASSERT_EQ(TIFFReadScanline(t, line.data(), y, 0), 1);
      for (std::uint32_t x = 0; x < w; x += 3) {
        const double v = m.pixel_type == PixelType::u8 ? line[x] : reinterpret_cast<std::uint16_t*>(line.data())[x];
        ASSERT_EQ(v, expected.at(x, y)) << "page " << page << " at " << x << "," << y;
      }
    }
    ++page;
  } while (TIFFReadDirectory(t));
  TIFFClose(t);
  EXPECT_EQ(page, slices * channels);
}

}  // namespace

TEST(OmeTiff, WrittenStackReadsBackWithLibtiffPixelForPixel) {
  test::TempDir dir;
  const auto m = meta(67, 45, PixelType::u16, 3);
  auto w = OmeTiffWriter::create(dir / "s.ome.tif", m, 6);
  ASSERT_TRUE(w) << w.error().message;
  for (std::uint32_t z = 0; z < 6; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z * 1.5, z * 0.1));
  ASSERT_TRUE(w->close());
  expect_pages_match(dir / "s.ome.tif", m, 6);

  auto info = probe_tiff(dir / "s.ome.tif");
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(info->kind, TiffKind::ome);
  EXPECT_EQ(info->slices, 6u);
  EXPECT_EQ(info->channels, 3u);
  EXPECT_TRUE(info->voxel_known);
  EXPECT_DOUBLE_EQ(info->voxel.x_um, 0.75);
  EXPECT_DOUBLE_EQ(info->voxel.z_um, 1.5);
  EXPECT_EQ(info->channel_names, (std::vector<std::string>{"fluorescence", "reflection", "transmission"}));
  ASSERT_TRUE(info->ome);
  EXPECT_EQ(info->ome->planes.size(), 18u);
  EXPECT_DOUBLE_EQ(info->ome->planes[17].position_z_um, 7.5);
  EXPECT_EQ(info->ome->objective_name, "20x");
  ASSERT_TRUE(info->ome->channels[0].excitation_nm);
  EXPECT_DOUBLE_EQ(*info->ome->channels[0].excitation_nm, 488.0);
  EXPECT_NE(info->description.find("PhysicalSizeX=\"0.75\" PhysicalSizeXUnit=\"\xC2\xB5m\""), std::string::npos);

  auto stack = read_tiff_channel(dir / "s.ome.tif", 1);
  ASSERT_TRUE(stack);
  EXPECT_EQ(stack->depth(), 6u);
  EXPECT_EQ(stack->at(5, 4, 3), slice(m, 3)[1].at(5, 4));
  // The 12-bit digitiser depth comes back with each frame, so a stack read from the file is scaled as it
  // was live (full scale 4095, not 65535).
  std::uint32_t frames = 0;
  ASSERT_TRUE(for_each_tiff_slice(dir / "s.ome.tif", 0, true, [&](Frame f) -> Result<void> {
    EXPECT_EQ(f.significant_bits, 12);
    ++frames;
    return {};
  }));
  EXPECT_EQ(frames, 6u);
}

TEST(OmeTiff, BigTiffIsReadableToo) {
  test::TempDir dir;
  const auto m = meta(33, 21, PixelType::u8, 2);
  auto w = OmeTiffWriter::create(dir / "b.ome.tif", m, 4, TiffFlavour::big);
  ASSERT_TRUE(w);
  EXPECT_TRUE(w->big_tiff());
  for (std::uint32_t z = 0; z < 4; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0));
  ASSERT_TRUE(w->close());
  expect_pages_match(dir / "b.ome.tif", m, 4);
}

TEST(OmeTiff, XmlThatOutgrowsItsRoomMovesAndStaysValid) {
  test::TempDir dir;
  const auto m = meta(16, 16, PixelType::u8, 3);
  auto w = OmeTiffWriter::create(dir / "grow.ome.tif", m, 1);  // planned 1 slice, write 40
  ASSERT_TRUE(w);
  for (std::uint32_t z = 0; z < 40; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0)) << z;
  ASSERT_TRUE(w->close());
  expect_pages_match(dir / "grow.ome.tif", m, 40);
  auto info = probe_tiff(dir / "grow.ome.tif");
  ASSERT_TRUE(info);
  EXPECT_EQ(info->slices, 40u);
  EXPECT_EQ(info->ome->planes.size(), 120u);
}

TEST(OmeTiff, RefusesToOverwriteAndRefusesMismatchedFrames) {
  test::TempDir dir;
  const auto m = meta(8, 8, PixelType::u8, 1);
  auto w = OmeTiffWriter::create(dir / "x.ome.tif", m, 2);
  ASSERT_TRUE(w);
  EXPECT_FALSE(OmeTiffWriter::create(dir / "x.ome.tif", m, 2));
  FrameSet wrong{Frame::allocate(9, 8, PixelType::u8)};
  EXPECT_FALSE(w->append_slice(wrong, 0, 0));
  EXPECT_FALSE(w->append_slice(slice(meta(8, 8, PixelType::u8, 2), 0), 0, 0));
  auto truncated = slice(m, 0);
  truncated[0].truncate(10);
  auto r = w->append_slice(truncated, 0, 0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::corrupted_data);
  EXPECT_EQ(w->slices(), 0u);
}

// A crash can cut the file anywhere after the last acknowledged slice: reopening keeps exactly the
// acknowledged slices, the file stays readable, and appending continues.
TEST(OmeTiff, ReopeningAfterATornWriteKeepsEveryAcknowledgedSlice) {
  test::TempDir dir;
  const auto m = meta(40, 30, PixelType::u16, 2);
  const auto file = dir / "t.ome.tif";
  std::uintmax_t size_after_3 = 0, size_after_4 = 0;
  {
    auto w = OmeTiffWriter::create(file, m, 10);
    ASSERT_TRUE(w);
    for (std::uint32_t z = 0; z < 3; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0));
    size_after_3 = std::filesystem::file_size(file);
    ASSERT_TRUE(w->append_slice(slice(m, 3), 3, 0));
    size_after_4 = std::filesystem::file_size(file);
    ASSERT_TRUE(w->close());
  }
  const std::string pristine = [&] {
    std::ifstream in(file, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }();
  std::mt19937 rng(5);
  for (int trial = 0; trial < 12; ++trial) {
    // Cut somewhere inside the 4th slice's bytes (its planes were written but the write was torn).
    const auto cut = size_after_3 + (rng() % (size_after_4 - size_after_3));
    test::write_text(file, pristine.substr(0, cut));
    auto w = OmeTiffWriter::open_existing(file);
    ASSERT_TRUE(w) << w.error().message;
    ASSERT_EQ(w->slices(), 3u) << "cut at " << cut;
    ASSERT_TRUE(w->append_slice(slice(m, 3), 3, 0));
    ASSERT_TRUE(w->append_slice(slice(m, 4), 4, 0));
    ASSERT_TRUE(w->close());
    expect_pages_match(file, m, 5);
  }
}

TEST(OmeTiff, ReopeningACompleteFileContinuesAppending) {
  test::TempDir dir;
  const auto m = meta(12, 10, PixelType::u8, 3);
  const auto file = dir / "c.ome.tif";
  {
    auto w = OmeTiffWriter::create(file, m, 6);
    for (std::uint32_t z = 0; z < 2; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0));
  }
  auto w = OmeTiffWriter::open_existing(file);
  ASSERT_TRUE(w) << w.error().message;
  EXPECT_EQ(w->slices(), 2u);
  EXPECT_EQ(w->metadata().objective_name, "20x");
  for (std::uint32_t z = 2; z < 6; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0));
  ASSERT_TRUE(w->close());
  expect_pages_match(file, m, 6);
  auto info = probe_tiff(file);
  ASSERT_TRUE(info);
  EXPECT_EQ(info->ome->annotations.size(), 1u);
}

TEST(TiffReader, NamesTheProblemWithAFileThatIsNotATiff) {
  test::TempDir dir;
  test::write_text(dir / "junk.tif", "this is not a tiff");
  auto r = probe_tiff(dir / "junk.tif");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::parse_error);
  EXPECT_NE(r.error().message.find("junk.tif"), std::string::npos);
  EXPECT_EQ(probe_tiff(dir / "missing.tif").error().code, Errc::not_found);
}

TEST(TiffReader, ReadsImageJHyperstackMetadataOfARealConfocalStack) {
  const auto file = test::source_dir() / "tests/data/Bead_Image1_crop.tif";
  auto info = probe_tiff(file);
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(info->kind, TiffKind::imagej);
  EXPECT_EQ(info->width, 150u);
  EXPECT_EQ(info->height, 150u);
  EXPECT_EQ(info->slices, 41u);
  ASSERT_TRUE(info->voxel_known);
  EXPECT_NEAR(info->voxel.x_um, 0.022, 5e-4);
  EXPECT_NEAR(info->voxel.z_um, 0.125, 1e-6);
  auto stack = read_tiff_channel(file, 0);
  ASSERT_TRUE(stack);
  EXPECT_EQ(stack->depth(), 41u);
}

// Group commit: slices appended in groups give the same pages as one by one, and a file cut anywhere
// inside a group keeps every slice of the groups before it and of the group only the slices whose
// bytes are complete (a real crash before the group's link is written keeps none of them: nothing
// points at them yet); appending continues from there.
static void expect_groups_durable_together(const OmeMetadata& m) {
  test::TempDir dir;
  const auto file = dir / "g.ome.tif";
  std::vector<FrameSet> slices;
  for (std::uint32_t z = 0; z < 9; ++z) slices.push_back(slice(m, z));
  auto group = [&](std::uint32_t from, std::uint32_t to) {
    std::vector<OmeTiffWriter::SliceToWrite> g;
    for (std::uint32_t z = from; z < to; ++z) g.push_back({&slices[z], static_cast<double>(z), 0.1 * z, std::nullopt});
    return g;
  };
  std::uintmax_t size_after_2 = 0, size_after_7 = 0;
  {
    auto w = OmeTiffWriter::create(file, m, 12);
    ASSERT_TRUE(w);
    ASSERT_TRUE(w->append_slices(group(0, 2)));
    size_after_2 = std::filesystem::file_size(file);
    ASSERT_TRUE(w->append_slices(group(2, 7)));  // a group of 5
    size_after_7 = std::filesystem::file_size(file);
    EXPECT_EQ(w->slices(), 7u);
    EXPECT_EQ(w->counters().slices, 7u);
    ASSERT_TRUE(w->append_slices(group(7, 9)));
    ASSERT_TRUE(w->close());
  }
  expect_pages_match(file, m, 9);
  auto info = probe_tiff(file);
  ASSERT_TRUE(info && info->ome);
  ASSERT_EQ(info->ome->planes.size(), 18u);
  EXPECT_DOUBLE_EQ(info->ome->planes[2 * 6 + 1].position_z_um, 6.0);

  const std::string pristine = [&] {
    std::ifstream in(file, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }();
  std::mt19937 rng(11);
  for (int trial = 0; trial < 10; ++trial) {
    const auto cut = size_after_2 + (rng() % (size_after_7 - size_after_2));
    test::write_text(file, pristine.substr(0, cut));
    auto w = OmeTiffWriter::open_existing(file);
    ASSERT_TRUE(w) << w.error().message;
    const std::uint32_t kept = w->slices();
    ASSERT_GE(kept, 2u) << "cut at " << cut << ": an acknowledged group was lost";
    ASSERT_LT(kept, 7u) << "cut at " << cut << ": a torn slice was kept";
    ASSERT_TRUE(w->append_slices(group(kept, 9)));
    ASSERT_TRUE(w->close());
    expect_pages_match(file, m, 9);
  }
}

TEST(OmeTiff, GroupsOfSlicesAreDurableTogetherOrNotAtAll) { expect_groups_durable_together(meta(36, 28, PixelType::u16, 2)); }

// The same with planes of whole blocks and a tail, written past the page cache with holes before each
// block-aligned strip: a cut anywhere in a group, holes included, keeps the groups before it.
TEST(OmeTiff, GroupsOfDirectlyWrittenSlicesAreDurableTogetherOrNotAtAll) {
  expect_groups_durable_together(meta(300, 41, PixelType::u8, 2));  // 12,300 bytes: 3 blocks + 12
}

// A durable writer writes the whole 4 KiB blocks of page-aligned frames with O_DIRECT, each strip
// starting on a block boundary, and the rest of the strip (the tail past the last whole block), the
// IFDs and the XML through the page cache; a frame that is not page-aligned goes through the page
// cache whole. The file reads back the same either way, also after reopening.
TEST(OmeTiff, DurableStripsOfPageAlignedFramesSkipThePageCacheAndReadBackTheSame) {
  test::TempDir dir;
  const auto m = meta(1000, 333, PixelType::u16, 2);  // 666,000 bytes a plane: 162 whole blocks + 2,448
  const std::uint64_t plane = 1000u * 333u * 2u, whole = plane & ~std::uint64_t{4095};
  const auto file = dir / "d.ome.tif";
  std::vector<FrameSet> slices;
  for (std::uint32_t z = 0; z < 4; ++z) slices.push_back(slice(m, z));
  ASSERT_EQ(reinterpret_cast<std::uintptr_t>(slices[0][0].data().data()) % 4096, 0u) << "Frame::allocate page-aligns a frame of a page or more";
  {
    auto w = OmeTiffWriter::create(file, m, 8);
    ASSERT_TRUE(w) << w.error().message;
    std::vector<OmeTiffWriter::SliceToWrite> group;
    for (std::uint32_t z = 0; z < 3; ++z) group.push_back({&slices[z], static_cast<double>(z), 0.0, std::nullopt});
    ASSERT_TRUE(w->append_slices(group));
    ASSERT_TRUE(w->append_slice(slices[3], 3.0, 0.0));
    if (w->counters().direct_bytes == 0) {
      const int probe = ::open((dir / "probe").c_str(), O_CREAT | O_WRONLY | O_DIRECT | O_CLOEXEC, 0644);
      if (probe >= 0) ::close(probe);
      ASSERT_LT(probe, 0) << "the filesystem takes O_DIRECT, yet the writer did not use it";
      GTEST_SKIP() << "needs a filesystem that takes O_DIRECT for " << dir.path();
    }
    EXPECT_EQ(w->counters().direct_bytes, 4 * 2 * whole);
    EXPECT_EQ(w->counters().bytes, 4 * 2 * plane);
    ASSERT_TRUE(w->close());
  }
  expect_pages_match(file, m, 4);
  {
    TIFF* t = TIFFOpen(file.c_str(), "r");
    ASSERT_NE(t, nullptr);
    do {
      std::uint64_t* offsets = nullptr;
      ASSERT_TRUE(TIFFGetField(t, TIFFTAG_STRIPOFFSETS, &offsets));
      EXPECT_EQ(offsets[0] % 4096, 0u) << "page " << TIFFCurrentDirectory(t);
    } while (TIFFReadDirectory(t));
    TIFFClose(t);
  }
  // Reopened: channel 0 page-aligned (direct), channel 1 one byte off a page (the page cache whole).
  auto w = OmeTiffWriter::open_existing(file);
  ASSERT_TRUE(w) << w.error().message;
  ASSERT_EQ(w->slices(), 4u);
  const auto fifth = slice(m, 4);
  std::vector<std::byte> off_page(plane + 4096 + 1);
  auto* base = reinterpret_cast<std::byte*>((reinterpret_cast<std::uintptr_t>(off_page.data()) + 4095) & ~std::uintptr_t{4095}) + 1;
  std::memcpy(base, fifth[1].data().data(), plane);
  FrameSet mixed{fifth[0], Frame::wrap(m.width, m.height, m.pixel_type, base, plane, nullptr)};
  mixed[1].channel = fifth[1].channel;
  ASSERT_TRUE(w->append_slice(mixed, 4.0, 0.0));
  EXPECT_EQ(w->counters().direct_bytes, whole);
  ASSERT_TRUE(w->close());
  expect_pages_match(file, m, 5);
  auto stack = read_tiff_channel(file, 1);
  ASSERT_TRUE(stack);
  EXPECT_EQ(stack->at(999, 332, 4), fifth[1].at(999, 332));
}

TEST(OmeTiff, AWriterThatDoesNotSyncLeavesEveryByteToThePageCache) {
  test::TempDir dir;
  const auto m = meta(1024, 8, PixelType::u8, 1);  // two whole blocks a plane
  auto w = OmeTiffWriter::create(dir / "n.ome.tif", m, 2, TiffFlavour::automatic, false);
  ASSERT_TRUE(w);
  for (std::uint32_t z = 0; z < 2; ++z) ASSERT_TRUE(w->append_slice(slice(m, z), z, 0));
  EXPECT_EQ(w->counters().direct_bytes, 0u);
  ASSERT_TRUE(w->close());
  expect_pages_match(dir / "n.ome.tif", m, 2);
}
