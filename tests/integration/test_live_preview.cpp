// SPDX-License-Identifier: GPL-3.0-or-later
// The growing model of reconstruct (issue 18): preview.bin read back, the incremental vertex clustering
// against clustering afresh, the budget, the orientation, and generations written while a marching-cubes
// surface grows slab by slab (processing/confocal/live_preview.hpp).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>

#include <Eigen/Geometry>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/mesh_preview.hpp"
#include "lithoscan/processing/confocal/live_preview.hpp"
#include "lithoscan/processing/marching_cubes.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using processing::confocal::LivePreview;
using processing::confocal::LivePreviewParams;
using processing::confocal::VertexClustering;

namespace {

constexpr VoxelSize kVoxel{0.5, 0.5, 0.8};
constexpr std::uint32_t kSide = 48, kSlices = 40;

// Slice z of a field with two pores (spheres) and a tube: positive inside.
std::vector<float> pores_slice(std::uint32_t z) {
  std::vector<float> v(std::size_t{kSide} * kSide);
  const Eigen::Vector3d a(8.0, 9.0, 12.0), b(15.0, 14.0, 20.0);
  for (std::uint32_t y = 0; y < kSide; ++y) {
    for (std::uint32_t x = 0; x < kSide; ++x) {
      const Eigen::Vector3d p(x * kVoxel.x_um, y * kVoxel.y_um, z * kVoxel.z_um);
      const double tube = 2.0 - std::hypot(p.x() - 17.0, p.y() - 6.0);
      const double s = std::max({6.0 - (p - a).norm(), 5.0 - (p - b).norm(), tube});
      v[std::size_t{y} * kSide + x] = static_cast<float>(s);
    }
  }
  return v;
}

// The triangles of a snapshot as sorted triples of rounded positions (independent of the numbering).
std::multiset<std::array<long, 9>> triangle_positions(const VertexClustering::Snapshot& s) {
  std::multiset<std::array<long, 9>> out;
  for (std::size_t t = 0; t < s.indices.size() / 3; ++t) {
    std::array<std::array<long, 3>, 3> c{};
    for (int k = 0; k < 3; ++k) {
      for (int a = 0; a < 3; ++a) c[k][a] = std::lround(1e4 * static_cast<double>(s.positions[3 * s.indices[3 * t + k] + a]));
    }
    std::sort(c.begin(), c.end());
    out.insert({c[0][0], c[0][1], c[0][2], c[1][0], c[1][1], c[1][2], c[2][0], c[2][1], c[2][2]});
  }
  return out;
}

}  // namespace

TEST(MeshPreview, TheFileReadsBackAndBadFilesAreRefusedWithTheReason) {
  formats::MeshPreview p;
  p.header.flags = formats::kMeshPreviewFinal | formats::kMeshPreviewColours;
  p.header.generation = 7;
  p.header.slices = 12;
  p.header.slices_planned = 40;
  p.header.cell_um = 1.5f;
  p.header.volume_um = {10.f, 20.f, 30.f};
  p.positions = {0, 0, 0, 1, 0, 0, 0, 2, 3};  // 3 vertices: colours take 9 bytes, so the indices need padding
  p.colours = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  p.indices = {0, 1, 2};
  const std::string bytes = formats::encode_mesh_preview(p);
  EXPECT_EQ(bytes.size(), 80u + 36u + 12u + 12u);  // 9 colour bytes padded to 12
  auto back = formats::decode_mesh_preview(bytes, "preview.bin");
  ASSERT_TRUE(back) << back.error().message;
  EXPECT_EQ(back->header.generation, 7u);
  EXPECT_EQ(back->header.flags, p.header.flags);
  EXPECT_EQ(back->header.slices, 12u);
  EXPECT_EQ(back->header.slices_planned, 40u);
  EXPECT_EQ(back->header.vertices, 3u);
  EXPECT_EQ(back->header.triangles, 1u);
  EXPECT_EQ(back->header.volume_um[2], 30.f);
  EXPECT_EQ(back->header.hi[1], 2.f);
  EXPECT_EQ(back->header.hi[2], 3.f);
  EXPECT_EQ(back->positions, p.positions);
  EXPECT_EQ(back->colours, p.colours);
  EXPECT_EQ(back->indices, p.indices);

  auto cut = formats::decode_mesh_preview(bytes.substr(0, bytes.size() - 4), "preview.bin");
  ASSERT_FALSE(cut);
  EXPECT_NE(cut.error().message.find("preview.bin"), std::string::npos) << cut.error().message;
  std::string wrong = bytes;
  wrong[0] = 'X';
  EXPECT_FALSE(formats::decode_mesh_preview_header(wrong, "x"));
  p.indices = {0, 1, 3};  // no vertex 3
  auto bad = formats::decode_mesh_preview(formats::encode_mesh_preview(p), "preview.bin");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("vertex 3"), std::string::npos) << bad.error().message;
}

TEST(LivePreview, IncrementalClusteringKeepsItsBudgetAndEqualsClusteringAfreshOnItsGrid) {
  processing::mesh::StreamingMarchingCubes mc(kSide, kSide, kVoxel, 0.0f);
  constexpr std::size_t kBudget = 1500;
  VertexClustering grow(kVoxel.x_um, kBudget);
  std::size_t done = 0;
  for (std::uint32_t z = 0; z < kSlices; ++z) {
    mc.add_slice(pores_slice(z));
    grow.add(mc.mesh(), done, mc.mesh().faces.size());
    done = mc.mesh().faces.size();
    EXPECT_LE(grow.triangles(), kBudget) << "after slice " << z;
  }
  const TriangleMesh& full = mc.mesh();
  ASSERT_GT(full.faces.size(), 4 * kBudget);  // the budget made the grid coarser
  EXPECT_GT(grow.cell_um(), kVoxel.x_um);
  EXPECT_GT(grow.triangles(), kBudget / 8);   // ... but not needlessly coarse

  // Clustered afresh on the final grid: the same triangles at the same places.
  VertexClustering afresh(grow.cell_um(), kBudget);
  afresh.add(full, 0, full.faces.size());
  EXPECT_EQ(afresh.cell_um(), grow.cell_um());
  const auto a = grow.snapshot(), b = afresh.snapshot();
  EXPECT_EQ(a.indices.size(), b.indices.size());
  EXPECT_EQ(triangle_positions(a), triangle_positions(b));

  // Oriented as the surface: a triangle's normal agrees with the mean normal of its corners.
  std::size_t agree = 0;
  const std::size_t nt = a.indices.size() / 3;
  for (std::size_t t = 0; t < nt; ++t) {
    Eigen::Vector3f p[3], n = Eigen::Vector3f::Zero();
    for (int k = 0; k < 3; ++k) {
      const auto v = a.indices[3 * t + k];
      p[k] = Eigen::Vector3f(a.positions[3 * v], a.positions[3 * v + 1], a.positions[3 * v + 2]);
      n += Eigen::Vector3f(a.normals[3 * v], a.normals[3 * v + 1], a.normals[3 * v + 2]);
    }
    agree += (p[1] - p[0]).cross(p[2] - p[0]).dot(n) > 0;
  }
  EXPECT_GT(static_cast<double>(agree), 0.9 * static_cast<double>(nt));
  for (const auto i : a.indices) ASSERT_LT(i, a.positions.size() / 3);
}

TEST(LivePreview, GenerationsGrowAsTheSlabsComeEachFileReadableAndTheLastIsTheFinishedModel) {
  test::TempDir dir;
  const auto file = dir.path() / "results" / "reconstruct" / "preview.bin";
  std::vector<nlohmann::json> notices;
  std::vector<formats::MeshPreview> seen;
  LivePreviewParams params;
  params.file = file;
  params.every_slices = 8;
  params.every_s = 0.0;
  params.max_triangles = 4000;
  params.slices_planned = kSlices;
  params.on_written = [&](const nlohmann::json& n) {
    notices.push_back(n);
    auto bytes = read_file(file);  // in place when announced
    ASSERT_TRUE(bytes);
    auto p = formats::decode_mesh_preview(*bytes, file.string());
    ASSERT_TRUE(p) << p.error().message;
    seen.push_back(std::move(*p));
  };
  LivePreview preview(params);
  processing::mesh::StreamingMarchingCubes mc(kSide, kSide, kVoxel, 0.0f);
  std::vector<Frame> slices;
  preview.begin(kSide, kSide, kVoxel);
  for (std::uint32_t z = 0; z < kSlices; ++z) {
    // A raw slice bright in the pores (the texture's source): 8-bit, 40 + 150 inside.
    Frame f = Frame::allocate(kSide, kSide, PixelType::u8);
    const auto field = pores_slice(z);
    auto px = f.mutable_pixels8();
    for (std::size_t i = 0; i < field.size(); ++i) px[i] = static_cast<std::uint8_t>(field[i] > 0 ? 190 : 40);
    preview.add_slice(f, 40.0, 190.0);
    mc.add_slice(field);
    preview.after_slab(mc.mesh(), mc.slices());
    preview.flush();  // every due generation written, however slow this machine is (a busy writer skips one)
  }
  // The finished model: its colours are what the final generation shows.
  TriangleMesh finished = mc.mesh();
  finished.colors.assign(finished.vertices.size(), Rgb{90, 90, 90});
  ASSERT_TRUE(preview.write_final(finished, kSlices));

  ASSERT_EQ(notices.size(), seen.size());
  ASSERT_GE(seen.size(), 3u) << "at least two live generations and the final one";
  for (std::size_t g = 0; g < seen.size(); ++g) {
    const auto& h = seen[g].header;
    EXPECT_EQ(h.generation, g + 1);
    EXPECT_EQ(notices[g]["generation"], h.generation);
    EXPECT_EQ(notices[g]["file"], "results/reconstruct/preview.bin");
    EXPECT_LE(h.triangles, params.max_triangles);
    EXPECT_EQ(h.slices_planned, kSlices);
    EXPECT_EQ(h.volume_um[2], static_cast<float>((kSlices - 1) * kVoxel.z_um));
    EXPECT_EQ((h.flags & formats::kMeshPreviewFinal) != 0, g + 1 == seen.size());
    if (g > 0 && g + 1 < seen.size()) {
      EXPECT_GT(h.slices, seen[g - 1].header.slices);
      EXPECT_GE(h.hi[2], seen[g - 1].header.hi[2]);  // the model grows along z
    }
  }
  EXPECT_GT(seen.front().header.triangles, 0u);
  EXPECT_LT(seen.front().header.hi[2], seen.back().header.hi[2]);
  // Live colours come from the raw slices out of the pore (dark matrix), the final ones from the mesh.
  const auto& live = seen[seen.size() - 2];
  ASSERT_TRUE(live.header.flags & formats::kMeshPreviewColours);
  std::map<int, int> greys;
  for (std::size_t i = 0; i < live.colours.size(); i += 3) ++greys[live.colours[i]];
  EXPECT_GT(greys.size(), 1u) << "the colours vary with the intensity";
  for (const auto c : seen.back().colours) ASSERT_EQ(c, 90);

  const auto report = preview.report();
  EXPECT_EQ(report["generations"], seen.size());
  EXPECT_GE(report["cluster_ms_total"].get<double>(), 0.0);

  // A preview of the same folder made again (a resumed run) goes on with the generations.
  const std::uint64_t last = seen.back().header.generation;
  LivePreview again(params);
  again.begin(kSide, kSide, kVoxel);
  ASSERT_TRUE(again.write_final(finished, kSlices));
  EXPECT_EQ(notices.back()["generation"].get<std::uint64_t>(), last + 1);
}
