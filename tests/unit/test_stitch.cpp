// SPDX-License-Identifier: GPL-3.0-or-later
// processing/stitch: the phase correlation recovers known sub-voxel shifts on real crops (the bead
// z-stack and the micro-CT cube of tests/data), a textureless overlap's link is dropped and its tile
// stays at its nominal place in the fused volume, the global fit rejects one bad link.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <random>

#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/processing/stitch.hpp"
#include "test_support.hpp"

namespace lithoscan::processing::stitch {
namespace {

// A dense float copy of a real stack (x fastest).
Volume load_beads() {
  auto s = formats::read_tiff_channel(test::source_dir() / "tests/data/Bead_Image1_crop.tif", 0);
  EXPECT_TRUE(s.has_value());
  return crop(*s, {0, 0, 0}, {s->width(), s->height(), s->depth()});
}
Volume load_microct() {
  std::ifstream in(test::source_dir() / "tests/data/drptemplate_data_raw_uint16_50cube.raw", std::ios::binary);
  std::vector<std::uint16_t> raw(50 * 50 * 50);
  in.read(reinterpret_cast<char*>(raw.data()), static_cast<std::streamsize>(raw.size() * 2));
  EXPECT_TRUE(in.good());
  Volume v(50, 50, 50);
  for (std::size_t i = 0; i < raw.size(); ++i) v.v[i] = raw[i];
  return v;
}

// The volume block-averaged by `f` in x and y (not z), starting at (ox, oy) of the fine grid: two such
// averages with origins differing by o are shifted by exactly o / f coarse voxels, with the same blur.
Volume block_average(const Volume& v, std::size_t f, std::size_t ox, std::size_t oy) {
  Volume out((v.nx - ox) / f, (v.ny - oy) / f, v.nz);
  for (std::size_t z = 0; z < out.nz; ++z)
    for (std::size_t y = 0; y < out.ny; ++y)
      for (std::size_t x = 0; x < out.nx; ++x) {
        float s = 0;
        for (std::size_t j = 0; j < f; ++j)
          for (std::size_t i = 0; i < f; ++i) s += v.at(ox + f * x + i, oy + f * y + j, z);
        out.at(x, y, z) = s / static_cast<float>(f * f);
      }
  return out;
}

Volume sub(const Volume& v, std::array<std::size_t, 3> o, std::array<std::size_t, 3> n) {
  Volume out(n[0], n[1], n[2]);
  for (std::size_t z = 0; z < n[2]; ++z)
    for (std::size_t y = 0; y < n[1]; ++y)
      for (std::size_t x = 0; x < n[0]; ++x) out.at(x, y, z) = v.at(o[0] + x, o[1] + y, o[2] + z);
  return out;
}

void add_noise(Volume& v, double sd, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, static_cast<float>(sd));
  for (auto& x : v.v) x += noise(rng);
}

// b(x) = a(x + s) by construction: a from the block average at fine origin (0, 0), b from the one at
// (fx, fy), cropped at the same coarse box but `dz` slices further in z, so s = (fx/f, fy/f, dz).
void expect_recovers(const Volume& fine, std::size_t f, std::size_t fx, std::size_t fy, std::size_t dz, double noise_sd,
                     std::array<std::size_t, 3> box, double tolerance) {
  const Volume ca = block_average(fine, f, 0, 0), cb = block_average(fine, f, fx, fy);
  Volume a = sub(ca, {2, 2, 0}, box);
  Volume b = sub(cb, {2, 2, dz}, box);
  add_noise(a, noise_sd, 1);
  add_noise(b, noise_sd, 2);
  CorrelationOptions o;
  o.max_shift = {8, 8, 4};
  const ShiftEstimate e = phase_correlate(a, b, o);
  const double want[3] = {static_cast<double>(fx) / static_cast<double>(f), static_cast<double>(fy) / static_cast<double>(f),
                          static_cast<double>(dz)};
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(e.shift[static_cast<std::size_t>(k)], want[k], tolerance) << "axis " << k << " for (" << fx << "/" << f << ", " << fy << "/" << f << ", " << dz << ")";
  }
  EXPECT_TRUE(e.textured);
  EXPECT_GT(e.ncc, 0.5);
}

TEST(StitchCorrelation, RecoversSubVoxelShiftsOnTheBeadStack) {
  const Volume beads = load_beads();  // 150 x 150 x 41, real confocal beads
  // Half- and quarter-pixel shifts (block averages by 2 and 4), with a z shift, under noise.
  expect_recovers(beads, 2, 3, 1, 2, 1.0, {64, 64, 36}, 0.1);
  expect_recovers(beads, 4, 5, 2, 1, 1.0, {32, 32, 36}, 0.1);
}

TEST(StitchCorrelation, RecoversSubVoxelShiftsOnTheMicroCtCube) {
  const Volume ct = load_microct();  // 50^3 uint16 rock micro-CT
  expect_recovers(ct, 2, 1, 3, 3, 20.0, {20, 20, 44}, 0.1);
}

TEST(StitchCorrelation, FlatWindowsHaveNoTexture) {
  Volume a(48, 48, 16), b(48, 48, 16);
  for (auto& x : a.v) x = 100;
  for (auto& x : b.v) x = 100;
  add_noise(a, 3.0, 5);
  add_noise(b, 3.0, 6);
  const ShiftEstimate e = phase_correlate(a, b);
  EXPECT_FALSE(e.textured);
  EXPECT_LT(e.ncc, 0.2);
}

ImageStack to_stack(const Volume& v, VoxelSize voxel) {
  ImageStack s(voxel, "c");
  for (std::size_t z = 0; z < v.nz; ++z) {
    Frame f = Frame::allocate(static_cast<std::uint32_t>(v.nx), static_cast<std::uint32_t>(v.ny), PixelType::u16);
    auto p = f.mutable_pixels16();
    for (std::size_t y = 0; y < v.ny; ++y)
      for (std::size_t x = 0; x < v.nx; ++x) p[y * v.nx + x] = static_cast<std::uint16_t>(std::clamp(std::round(v.at(x, y, z)), 0.0f, 65535.0f));
    EXPECT_TRUE(s.append(std::move(f)).has_value());
  }
  return s;
}

TEST(Stitcher, TexturelessOverlapIsDroppedAndTheTileKeepsItsNominalPlace) {
  const Volume ct = load_microct();
  // Tile A: the micro-CT x in [0, 40); tile B: flat, at x = 8 (32 voxels of overlap), noise only.
  Volume a = sub(ct, {0, 0, 0}, {40, 50, 40});
  Volume b(40, 50, 40);
  for (auto& x : b.v) x = 4300;
  add_noise(a, 20, 3);
  add_noise(b, 20, 4);
  Stitcher s;
  ASSERT_TRUE(s.add_tile("a", to_stack(a, {}), {0, 0, 0}).has_value());
  ASSERT_TRUE(s.add_tile("flat", to_stack(b, {}), {8.4, 0.2, 0}).has_value());
  ASSERT_EQ(s.links().size(), 1u);
  std::size_t slices = 0;
  std::array<std::size_t, 3> box{};
  FusedSink sink{[&](const std::array<std::int64_t, 3>&, const std::array<std::size_t, 3>& size) -> Result<void> {
                   box = size;
                   return {};
                 },
                 [&](const Frame& f, std::size_t z) -> Result<void> {
                   EXPECT_EQ(z, slices);
                   EXPECT_EQ(f.width(), 48u);
                   // Beyond tile A (x >= 40) only the flat tile: its level, not zero.
                   EXPECT_NEAR(f.at(45, 25), 4300.0, 100.0);
                   ++slices;
                   return {};
                 }};
  auto r = s.finish(sink);
  ASSERT_TRUE(r.has_value());
  ASSERT_EQ(r->links.size(), 1u);
  EXPECT_FALSE(r->links[0].used);
  EXPECT_NE(r->links[0].dropped.find("no texture"), std::string::npos) << r->links[0].dropped;
  EXPECT_EQ(r->dropped, 1u);
  EXPECT_NEAR(r->refined[1][0], 8.4, 1e-3);
  EXPECT_NEAR(r->refined[1][1], 0.2, 1e-3);
  EXPECT_EQ(slices, 40u);
  EXPECT_EQ(box[0], 48u);
}

TEST(StitchFit, OneBadLinkIsRejected) {
  // A 3 x 3 grid, true positions = nominal + errors; links measure the truth with small noise, one of
  // them is off by 9 voxels in x.
  std::vector<Vec3> nominal, truth;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> err(-5, 5);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      nominal.push_back({c * 100.0, r * 100.0, 0});
      truth.push_back({nominal.back()[0] + err(rng), nominal.back()[1] + err(rng), err(rng) / 5});
    }
  for (std::size_t k = 0; k < 3; ++k) truth[0][k] = nominal[0][k];  // the anchor
  std::vector<Link> links;
  std::normal_distribution<double> noise(0, 0.05);
  auto link = [&](std::size_t a, std::size_t b) {
    Link l;
    l.a = a;
    l.b = b;
    for (std::size_t k = 0; k < 3; ++k) {
      l.nominal[k] = nominal[b][k] - nominal[a][k];
      l.estimate.shift[k] = (truth[b][k] - truth[a][k]) - l.nominal[k] + noise(rng);
    }
    l.estimate.ncc = 0.8;
    links.push_back(l);
  };
  for (std::size_t r = 0; r < 3; ++r)
    for (std::size_t c = 0; c < 3; ++c) {
      if (c + 1 < 3) link(r * 3 + c, r * 3 + c + 1);
      if (r + 1 < 3) link(r * 3 + c, (r + 1) * 3 + c);
    }
  links[5].estimate.shift[0] += 9.0;
  const StitchResult fit = fit_positions(nominal, links, StitchOptions{});
  std::size_t dropped = 0;
  for (std::size_t i = 0; i < fit.links.size(); ++i) {
    if (!fit.links[i].used) {
      ++dropped;
      EXPECT_EQ(i, 5u) << fit.links[i].dropped;
      EXPECT_NE(fit.links[i].dropped.find("residual"), std::string::npos);
    }
  }
  EXPECT_EQ(dropped, 1u);
  for (std::size_t i = 0; i < truth.size(); ++i)
    for (std::size_t k = 0; k < 3; ++k) EXPECT_NEAR(fit.refined[i][k], truth[i][k], 0.15) << "tile " << i << " axis " << k;
  EXPECT_LT(fit.rms_residual, 0.2);
}

TEST(Stitcher, RefusesAMixedVoxelSize) {
  Stitcher s;
  Volume v(8, 8, 2);
  ASSERT_TRUE(s.add_tile("a", to_stack(v, {0.5, 0.5, 1}), {0, 0, 0}).has_value());
  auto r = s.add_tile("b", to_stack(v, {0.4, 0.5, 1}), {4, 0, 0});
  ASSERT_FALSE(r.has_value());
  EXPECT_NE(r.error().message.find("b:"), std::string::npos) << r.error().message;
}

}  // namespace
}  // namespace lithoscan::processing::stitch
