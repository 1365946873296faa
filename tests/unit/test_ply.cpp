// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include <fstream>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ply.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::formats;

TEST(Ply, ReadsARealBinaryMeshWrittenByOthers) {
  auto ply = read_ply(test::source_dir() / "tests/data/cube.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  EXPECT_EQ(ply->format, "binary_little_endian");
  EXPECT_EQ(ply->vertices.size(), 24u);
  EXPECT_EQ(ply->faces.size(), 12u);
  for (const auto& f : ply->faces) {
    for (auto i : f) EXPECT_LT(i, 24u);
  }
}

TEST(Ply, CloudRoundTripKeepsAttributesInBinaryAndAscii) {
  PointCloud c;
  c.unit = "m";
  for (int i = 0; i < 50; ++i) {
    c.points.emplace_back(662610.123 + i, 5103320.5 - i * 0.001, 0.25 * i);  // georeferenced: needs doubles
    c.normals.emplace_back(0.f, 0.f, 1.f);
    c.colors.push_back({static_cast<std::uint8_t>(i), 100, 200});
    c.intensity.push_back(static_cast<float>(i) * 0.5f);
  }
  c.scalars["deviation"] = std::vector<float>(50, -0.125f);
  test::TempDir dir;
  for (bool ascii : {false, true}) {
    const auto file = dir / (ascii ? "a.ply" : "b.ply");
    ASSERT_TRUE(write_ply(file, c, {{"lithoscan test"}, ascii}));
    auto back = read_ply(file);
    ASSERT_TRUE(back) << back.error().message;
    ASSERT_EQ(back->vertices.size(), 50u);
    EXPECT_EQ(back->vertices.unit, "m");
    for (int i = 0; i < 50; ++i) {
      EXPECT_NEAR(back->vertices.points[static_cast<std::size_t>(i)].x(), c.points[static_cast<std::size_t>(i)].x(), 1e-6);
      EXPECT_NEAR(back->vertices.points[static_cast<std::size_t>(i)].y(), c.points[static_cast<std::size_t>(i)].y(), 1e-6);
      EXPECT_EQ(back->vertices.colors[static_cast<std::size_t>(i)], c.colors[static_cast<std::size_t>(i)]);
      EXPECT_FLOAT_EQ(back->vertices.intensity[static_cast<std::size_t>(i)], c.intensity[static_cast<std::size_t>(i)]);
    }
    EXPECT_FLOAT_EQ(back->vertices.scalars.at("deviation")[7], -0.125f);
  }
}

TEST(Ply, MeshAndPolylinesRoundTrip) {
  TriangleMesh m;
  m.unit = "um";
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  m.faces = {{0, 1, 2}, {0, 1, 3}, {0, 2, 3}, {1, 2, 3}};
  test::TempDir dir;
  ASSERT_TRUE(write_ply(dir / "m.ply", m));
  auto back = read_ply(dir / "m.ply");
  ASSERT_TRUE(back);
  EXPECT_EQ(back->vertices.unit, "um");
  EXPECT_EQ(back->faces, m.faces);
  Polylines p;
  p.lines = {{{0, 0, 0}, {1, 0, 0}, {2, 0, 0}}, {{5, 5, 5}, {6, 6, 6}}};
  ASSERT_TRUE(write_ply(dir / "p.ply", p));
  auto lines = read_ply(dir / "p.ply");
  ASSERT_TRUE(lines);
  EXPECT_EQ(lines->vertices.size(), 5u);
  ASSERT_EQ(lines->edges.size(), 3u);
  EXPECT_EQ(lines->edges[2], (std::array<std::uint32_t, 2>{3, 4}));
}

TEST(Ply, TruncatedAndMalformedFilesAreParseErrors) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  m.faces = {{0, 1, 2}};
  test::TempDir dir;
  ASSERT_TRUE(write_ply(dir / "m.ply", m));
  std::ifstream in(dir / "m.ply", std::ios::binary);
  std::string all((std::istreambuf_iterator<char>(in)), {});
  test::write_text(dir / "cut.ply", all.substr(0, all.size() - 5));
  auto r = read_ply(dir / "cut.ply");
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::parse_error);
  test::write_text(dir / "bad.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n");
  EXPECT_FALSE(read_ply(dir / "bad.ply"));
  test::write_text(dir / "idx.ply",
                   "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
                   "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n");
  EXPECT_FALSE(read_ply(dir / "idx.ply"));
}

// A list count of a float type (legal PLY) must be a whole number: NaN passed the range check and was
// cast to int (found by tests/fuzz, regressions/ply/list-count-nan.ply); 2.5 was read as 2.
TEST(Ply, AListCountThatIsNotAWholeNumberIsRefusedNamingTheElement) {
  test::TempDir dir;
  auto with_face_row = [&](const std::string& row) {
    test::write_text(dir / "f.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                                    "element face 1\nproperty list float int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n" + row + "\n");
    return read_ply(dir / "f.ply");
  };
  auto whole = with_face_row("3 0 1 2");
  ASSERT_TRUE(whole) << whole.error().describe();
  EXPECT_EQ(whole->faces.size(), 1u);
  for (const char* row : {"nan 0 1 2", "2.5 0 1"}) {
    auto r = with_face_row(row);
    ASSERT_FALSE(r) << row;
    EXPECT_NE(r.error().message.find("face 0: list of"), std::string::npos) << r.error().message;
  }
}

// One normal component without the others (found by tests/fuzz: the reader wrote nz into normals it had
// not allocated): the normals are there, the missing components 0.
TEST(Ply, ANormalComponentAloneGivesNormalsWithTheOthersZero) {
  test::TempDir dir;
  test::write_text(dir / "nz.ply",
                   "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                   "property float nz\nend_header\n0 0 0 1\n1 2 3 -0.5\n");
  auto r = read_ply(dir / "nz.ply");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->vertices.normals.size(), 2u);
  EXPECT_EQ(r->vertices.normals[0], Eigen::Vector3f(0, 0, 1));
  EXPECT_EQ(r->vertices.normals[1], Eigen::Vector3f(0, 0, -0.5f));
  EXPECT_EQ(r->vertices.points[1], Eigen::Vector3d(1, 2, 3));
}

TEST(AtomicFile, PiecesAppearOnlyOnCommitAndAnAbandonedWriteLeavesTheOldFile) {
  test::TempDir dir;
  const auto file = dir / "model.ply";
  ASSERT_TRUE(write_file_atomic(file, "old"));
  {
    auto f = AtomicFile::create(file);
    ASSERT_TRUE(f);
    ASSERT_TRUE(f->write("new "));
    ASSERT_TRUE(f->write("contents"));
    EXPECT_EQ(read_file(file).value(), "old");  // not yet
  }  // destroyed without commit()
  EXPECT_EQ(read_file(file).value(), "old");
  EXPECT_FALSE(std::filesystem::exists(dir / "model.ply.tmp"));
  auto f = AtomicFile::create(file);
  ASSERT_TRUE(f);
  ASSERT_TRUE(f->write("new "));
  ASSERT_TRUE(f->write("contents"));
  ASSERT_TRUE(f->commit());
  EXPECT_EQ(read_file(file).value(), "new contents");
  EXPECT_FALSE(std::filesystem::exists(dir / "model.ply.tmp"));
  EXPECT_FALSE(f->commit());  // once only
  EXPECT_FALSE(AtomicFile::create(dir / "no-such-folder" / "x.ply"));
}

TEST(Ply, RoundingToTheStoredPrecisionGivesExactlyWhatTheFileReadsBackForEveryPointOfEveryCloudSize) {
  test::TempDir dir;
  for (std::size_t n = 1; n <= 41; ++n) {
    PointCloud c;
    for (std::size_t i = 0; i < n; ++i) {
      const double t = static_cast<double>(i);
      c.points.emplace_back(19.2874 + 0.37 * t, -4.1597 - 0.11 * t, 61.546 + 0.013 * t);  // none float-exact
    }
    formats::round_to_stored_precision(c);
    for (std::size_t i = 0; i < n; ++i) {
      for (int k = 0; k < 3; ++k) {
        const double v = c.points[i][k];
        ASSERT_EQ(v, static_cast<double>(static_cast<float>(v))) << "point " << i << " of " << n << ", coordinate " << k;
      }
    }
    ASSERT_TRUE(formats::write_ply(dir / "c.ply", c));
    auto back = formats::read_ply(dir / "c.ply");
    ASSERT_TRUE(back);
    ASSERT_EQ(back->vertices.points, c.points) << n << " points";
  }
  // Beyond 1e4 the file stores doubles, so nothing is rounded.
  PointCloud far;
  far.points.emplace_back(662605.7527, 5103295.4466, 517.6398);
  const auto before = far.points;
  formats::round_to_stored_precision(far);
  EXPECT_EQ(far.points, before);
}
