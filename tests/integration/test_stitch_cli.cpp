// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan stitch on tiles cut from the real bead z-stack (tests/data/Bead_Image1_crop.tif) at known
// positions, with noise, and nominal positions off by known stage errors: the refined positions are
// within 0.3 pixel RMS of the truth; the nominal layout from the OME-XML (Plane PositionX/Y/Z) or from
// --positions; bad input (no positions, mixed pixel sizes) exits 2 naming the file.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <random>
#include <sstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "test_support.hpp"

namespace lithoscan {
namespace {

namespace fs = std::filesystem;

struct CutTile {
  fs::path file;
  int true_px[3];        // where it was cut from the stack (voxels)
  double nominal_um[3];  // the stage position the file reports
};

const VoxelSize kBeadVoxel{0.022, 0.022, 0.125};

// Writes the box [o, o + n) of `stack` with noise as an OME-TIFF; `z_um` goes into PositionZ.
void write_tile(const ImageStack& stack, const fs::path& file, const int o[3], const int n[3], unsigned seed, double z_um,
                VoxelSize voxel = kBeadVoxel) {
  formats::OmeMetadata meta;
  meta.width = static_cast<std::uint32_t>(n[0]);
  meta.height = static_cast<std::uint32_t>(n[1]);
  meta.pixel_type = PixelType::u8;
  meta.voxel = voxel;
  meta.channels = {formats::OmeChannel{"fluorescence", std::nullopt}};
  auto w = formats::OmeTiffWriter::create(file, meta, static_cast<std::uint32_t>(n[2]), formats::TiffFlavour::automatic, false);
  ASSERT_TRUE(w.has_value()) << w.error().message;
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.5);
  for (int z = 0; z < n[2]; ++z) {
    Frame f = Frame::allocate(meta.width, meta.height, PixelType::u8);
    auto p = f.mutable_pixels8();
    const Frame& src = stack.slice(static_cast<std::size_t>(o[2] + z));
    for (int y = 0; y < n[1]; ++y)
      for (int x = 0; x < n[0]; ++x) {
        const double v = src.at(static_cast<std::uint32_t>(o[0] + x), static_cast<std::uint32_t>(o[1] + y)) + noise(rng);
        p[static_cast<std::size_t>(y * n[0] + x)] = static_cast<std::uint8_t>(std::clamp(std::round(v), 0.0, 255.0));
      }
    ASSERT_TRUE(w->append_slice(FrameSet{f}, z_um + z * voxel.z_um, 0.0).has_value());
  }
  ASSERT_TRUE(w->close().has_value());
}

// Adds PositionX/PositionY to the first Plane element of a file our writer made, in place: the XML
// sits in a region padded with spaces, so the inserted text takes the room of as many spaces.
void add_stage_xy(const fs::path& file, double x_um, double y_um) {
  std::string bytes = test::read_text(file);
  const std::size_t plane = bytes.find("<Plane ");
  ASSERT_NE(plane, std::string::npos);
  const std::string attrs = fmt::format("PositionX=\"{}\" PositionXUnit=\"µm\" PositionY=\"{}\" PositionYUnit=\"µm\" ", x_um, y_um);
  bytes.insert(plane + 7, attrs);
  std::size_t end = bytes.find("</OME>", plane) + 6;
  if (bytes[end] == '\n') ++end;
  ASSERT_EQ(bytes.substr(end, attrs.size()), std::string(attrs.size(), ' ')) << "no room in the XML region";
  bytes.erase(end, attrs.size());
  std::ofstream(file, std::ios::binary | std::ios::trunc) << bytes;
}

// A 2 x 2 grid of 96 x 96 x 34 tiles (about 46 pixels of overlap) from the bead stack (150 x 150 x 41).
std::vector<CutTile> cut_grid(const test::TempDir& dir, bool ome_positions) {
  auto stack = formats::read_tiff_channel(test::source_dir() / "tests/data/Bead_Image1_crop.tif", 0);
  EXPECT_TRUE(stack.has_value());
  // True cut positions (voxels) and stage errors (voxels, fractional) of each tile.
  const int truth[4][3] = {{2, 1, 0}, {53, 3, 4}, {0, 52, 6}, {51, 54, 2}};
  const double error[4][3] = {{0.0, 0.0, 0.0}, {2.6, -1.7, 1.4}, {-2.2, 2.9, -1.6}, {1.3, 2.4, 2.2}};
  const int n[3] = {96, 96, 34};
  std::vector<CutTile> tiles;
  for (int i = 0; i < 4; ++i) {
    CutTile t;
    t.file = dir / fmt::format("tile{}.ome.tif", i);
    const double v[3] = {kBeadVoxel.x_um, kBeadVoxel.y_um, kBeadVoxel.z_um};
    for (int k = 0; k < 3; ++k) {
      t.true_px[k] = truth[i][k];
      t.nominal_um[k] = (truth[i][k] + error[i][k]) * v[k];
    }
    write_tile(*stack, t.file, truth[i], n, 10u + static_cast<unsigned>(i), t.nominal_um[2]);
    if (ome_positions) add_stage_xy(t.file, t.nominal_um[0], t.nominal_um[1]);
    tiles.push_back(t);
  }
  return tiles;
}

std::string files_of(const std::vector<CutTile>& tiles) {
  std::string s;
  for (const auto& t : tiles) s += " " + t.file.string();
  return s;
}

// RMS over tiles and the worst tile of (refined - true) per axis, in voxels; tile 0 is the anchor at
// its nominal place, which is its true place here (its stage error is zero).
void expect_recovered(const fs::path& out, const std::vector<CutTile>& tiles) {
  std::istringstream csv(test::read_text(out / "positions.csv"));
  std::string line;
  std::getline(csv, line);
  ASSERT_EQ(line, "file,x_um,y_um,z_um");
  const double v[3] = {kBeadVoxel.x_um, kBeadVoxel.y_um, kBeadVoxel.z_um};
  double ss[3] = {0, 0, 0};
  for (std::size_t i = 0; i < tiles.size(); ++i) {
    ASSERT_TRUE(std::getline(csv, line));
    std::vector<std::string> f;
    std::stringstream ls(line);
    for (std::string c; std::getline(ls, c, ',');) f.push_back(c);
    ASSERT_EQ(f.size(), 4u) << line;
    EXPECT_EQ(f[0], tiles[i].file.string());
    for (int k = 0; k < 3; ++k) {
      const double e = std::stod(f[static_cast<std::size_t>(k) + 1]) / v[k] - tiles[i].true_px[k];
      EXPECT_LT(std::abs(e), 1.0) << "tile " << i << " axis " << k;
      ss[k] += e * e;
    }
  }
  for (int k = 0; k < 3; ++k) EXPECT_LT(std::sqrt(ss[k] / static_cast<double>(tiles.size())), 0.3) << "axis " << k;
  // The report: every link measured, none dropped here, residuals small; the fused volume readable.
  const auto report = nlohmann::json::parse(test::read_text(out / "report.json"));
  EXPECT_GE(report["links"].size(), 4u);
  EXPECT_EQ(report["links_dropped"], 0);
  EXPECT_LT(report["rms_residual_px"].get<double>(), 0.5);
  auto info = formats::probe_tiff(out / "fused.ome.tif");
  ASSERT_TRUE(info.has_value()) << info.error().message;
  EXPECT_GE(info->width, 96u + 49u);
  EXPECT_NEAR(info->voxel.x_um, kBeadVoxel.x_um, 1e-9);
}

TEST(StitchCli, RecoversKnownShiftsFromTheOmePositions) {
  test::TempDir dir;
  const auto tiles = cut_grid(dir, true);
  const auto r = test::run(fmt::format("{} stitch{} --out {} --max-shift 0.6", test::cli_path().string(), files_of(tiles), (dir / "out").string()));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_recovered(dir / "out", tiles);
}

TEST(StitchCli, TakesPositionsFromACsvAndRefusesFilesWithoutPositions) {
  test::TempDir dir;
  const auto tiles = cut_grid(dir, false);
  // No PositionX in the files: exit 2 naming the first one.
  auto r = test::run(fmt::format("{} stitch{} --out {}", test::cli_path().string(), files_of(tiles), (dir / "out").string()));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find(tiles[0].file.string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("PositionX"), std::string::npos) << r.err;
  std::string csv = "file,x_um,y_um,z_um\n";
  for (const auto& t : tiles) csv += fmt::format("{},{},{},{}\n", t.file.filename().string(), t.nominal_um[0], t.nominal_um[1], t.nominal_um[2]);
  test::write_text(dir / "positions.csv", csv);
  r = test::run(fmt::format("{} stitch{} --out {} --positions {} --max-shift 0.6", test::cli_path().string(), files_of(tiles),
                            (dir / "out").string(), (dir / "positions.csv").string()));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_recovered(dir / "out", tiles);
}

TEST(StitchCli, MixedPixelSizesExitTwoNamingTheFile) {
  test::TempDir dir;
  auto stack = formats::read_tiff_channel(test::source_dir() / "tests/data/Bead_Image1_crop.tif", 0);
  ASSERT_TRUE(stack.has_value());
  const int o[3] = {0, 0, 0}, n[3] = {64, 64, 8};
  write_tile(*stack, dir / "a.ome.tif", o, n, 1, 0.0);
  write_tile(*stack, dir / "b.ome.tif", o, n, 2, 0.0, VoxelSize{0.044, 0.044, 0.125});
  add_stage_xy(dir / "a.ome.tif", 0, 0);
  add_stage_xy(dir / "b.ome.tif", 1.0, 0);
  const auto r = test::run(fmt::format("{} stitch {} {} --out {}", test::cli_path().string(), (dir / "a.ome.tif").string(),
                                       (dir / "b.ome.tif").string(), (dir / "out").string()));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find((dir / "b.ome.tif").string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("pixel sizes"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir / "out" / "fused.ome.tif"));
}

TEST(StitchCli, ATexturelessOverlapIsReportedAndTheTileStaysAtItsNominalPlace) {
  test::TempDir dir;
  auto stack = formats::read_tiff_channel(test::source_dir() / "tests/data/Bead_Image1_crop.tif", 0);
  ASSERT_TRUE(stack.has_value());
  // Tile b is cut from the bead stack's empty corner (x, y >= 100: background and noise only) but
  // reported to the right of tile a, overlapping it by 40 pixels.
  const int oa[3] = {0, 60, 0}, ob[3] = {100, 100, 0}, n[3] = {50, 50, 20};
  write_tile(*stack, dir / "a.ome.tif", oa, n, 1, 0.0);
  write_tile(*stack, dir / "b.ome.tif", ob, n, 2, 0.0);
  add_stage_xy(dir / "a.ome.tif", 0, 0);
  add_stage_xy(dir / "b.ome.tif", 10 * kBeadVoxel.x_um, 0);
  const auto r = test::run(fmt::format("{} stitch {} {} --out {}", test::cli_path().string(), (dir / "a.ome.tif").string(),
                                       (dir / "b.ome.tif").string(), (dir / "out").string()));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("dropped"), std::string::npos) << r.out;
  const auto report = nlohmann::json::parse(test::read_text(dir / "out" / "report.json"));
  ASSERT_EQ(report["links"].size(), 1u);
  EXPECT_FALSE(report["links"][0]["used"].get<bool>());
  EXPECT_NE(report["links"][0]["dropped"].get<std::string>().find("no texture"), std::string::npos) << report.dump(1);
  EXPECT_EQ(report["links_dropped"], 1);
  EXPECT_NEAR(report["tiles"][1]["refined_um"][0].get<double>(), 10 * kBeadVoxel.x_um, 1e-4);
  auto info = formats::probe_tiff(dir / "out" / "fused.ome.tif");
  ASSERT_TRUE(info.has_value());
  EXPECT_EQ(info->width, 60u);
}

}  // namespace
}  // namespace lithoscan
