// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstring>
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

namespace {

// Whether the file system under `dir` takes O_DIRECT writes (tmpfs refuses the open; some file systems
// take the open and refuse the write): what AtomicFile::write_at should then do with whole blocks.
bool takes_o_direct(const std::filesystem::path& dir) {
  const auto probe = dir / "probe";
  const int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_DIRECT | O_CLOEXEC, 0644);
  bool wrote = false;
  if (fd >= 0) {
    DirectBuffer block;
    char* b = block.place(0, AtomicFile::kDirectAlignment);
    std::memset(b, 0, AtomicFile::kDirectAlignment);
    wrote = ::pwrite(fd, b, AtomicFile::kDirectAlignment, 0) == static_cast<ssize_t>(AtomicFile::kDirectAlignment);
    ::close(fd);
  }
  std::filesystem::remove(probe);
  return wrote;
}

// A grid of quads split in two, with a scalar: big enough (about 150 KB of face rows and 400 KB of
// vertex rows) for whole 4 KiB blocks in every piece written.
TriangleMesh grid_mesh(std::uint32_t side) {
  TriangleMesh m;
  m.unit = "um";
  for (std::uint32_t y = 0; y < side; ++y) {
    for (std::uint32_t x = 0; x < side; ++x) m.vertices.emplace_back(0.5 * x, 0.25 * y, 0.01 * ((x * 7 + y * 3) % 11));
  }
  for (std::uint32_t y = 0; y + 1 < side; ++y) {
    for (std::uint32_t x = 0; x + 1 < side; ++x) {
      const std::uint32_t v = y * side + x;
      m.faces.push_back({v, v + 1, v + side});
      m.faces.push_back({v + 1, v + side + 1, v + side});
    }
  }
  auto& s = m.scalars["curvature"];
  for (std::size_t i = 0; i < m.vertices.size(); ++i) s.push_back(static_cast<float>(i % 97) * 0.125f);
  return m;
}

void add_normals_and_colours(TriangleMesh& m) {
  for (std::size_t i = 0; i < m.vertices.size(); ++i) {
    m.normals.emplace_back(0.f, static_cast<float>(i % 5) * 0.2f, 1.f);
    m.colors.push_back({static_cast<std::uint8_t>(i % 251), static_cast<std::uint8_t>(i % 13), 7});
  }
}

void expect_reads_back_as(const std::filesystem::path& file, const TriangleMesh& m) {
  auto back = read_ply(file);
  ASSERT_TRUE(back) << back.error().message;
  ASSERT_EQ(back->vertices.size(), m.vertices.size());
  ASSERT_EQ(back->faces.size(), m.faces.size());
  EXPECT_EQ(back->vertices.unit, m.unit);
  for (std::size_t i = 0; i < m.vertices.size(); ++i) {
    ASSERT_TRUE(back->vertices.points[i].isApprox(m.vertices[i].cast<float>().cast<double>(), 1e-12)) << "vertex " << i;
    if (!m.normals.empty()) {
      ASSERT_EQ(back->vertices.normals[i], m.normals[i]) << "vertex " << i;
    }
    if (!m.colors.empty()) {
      ASSERT_EQ(back->vertices.colors[i], m.colors[i]) << "vertex " << i;
    }
    ASSERT_EQ(back->vertices.scalars.at("curvature")[i], m.scalars.at("curvature")[i]) << "vertex " << i;
  }
  for (std::size_t f = 0; f < m.faces.size(); ++f) ASSERT_EQ(back->faces[f], m.faces[f]) << "face " << f;
}

}  // namespace

TEST(Ply, AMeshWhoseFacesWereWrittenFirstReadsBackAsTheMeshFinishedLater) {
  test::TempDir dir;
  TriangleMesh m = grid_mesh(120);  // 14,400 vertices, 28,322 faces
  // The faces go first, before the normals and colours exist (as in the reconstruction's finish).
  auto w = PlyMeshWriter::begin(dir / "faces-first.ply", m, true, true, {{"a comment"}});
  EXPECT_FALSE(std::filesystem::exists(dir / "faces-first.ply"));  // only the temporary so far
  add_normals_and_colours(m);
  ASSERT_TRUE(w.finish(m));
  EXPECT_TRUE(w.faces_reused());
  expect_reads_back_as(dir / "faces-first.ply", m);
  EXPECT_FALSE(std::filesystem::exists(dir / "faces-first.ply.tmp"));
  // Whole blocks skipped the page cache where the file system allows it, and the bytes are those of
  // the one-pass writer and of a file system that never takes O_DIRECT (tmpfs).
  if (takes_o_direct(dir.path())) {
    EXPECT_GT(w.direct_bytes(), 400'000u);
  } else {
    EXPECT_EQ(w.direct_bytes(), 0u);
  }
  ASSERT_TRUE(write_ply(dir / "one-pass.ply", m, {{"a comment"}}));
  EXPECT_EQ(read_file(dir / "faces-first.ply").value(), read_file(dir / "one-pass.ply").value());
  if (std::filesystem::is_directory("/dev/shm") && !takes_o_direct("/dev/shm")) {
    const auto shm = std::filesystem::path("/dev/shm") / ("lithoscan-ply-" + std::to_string(::getpid()) + ".ply");
    auto s = PlyMeshWriter::begin(shm, m, true, true, {{"a comment"}});
    ASSERT_TRUE(s.finish(m));
    EXPECT_EQ(s.direct_bytes(), 0u);
    EXPECT_EQ(read_file(shm).value(), read_file(dir / "one-pass.ply").value());
    std::filesystem::remove(shm);
  }
}

TEST(Ply, AMeshThatChangedAfterItsFacesWereWrittenIsWrittenAgainWhole) {
  test::TempDir dir;
  // Colours not announced at begin() but present at finish().
  TriangleMesh m = grid_mesh(60);
  auto w = PlyMeshWriter::begin(dir / "colours.ply", m, true, false);
  add_normals_and_colours(m);
  ASSERT_TRUE(w.finish(m));
  EXPECT_FALSE(w.faces_reused());
  expect_reads_back_as(dir / "colours.ply", m);
  // Faces removed after begin().
  TriangleMesh n = grid_mesh(60);
  add_normals_and_colours(n);
  auto v = PlyMeshWriter::begin(dir / "fewer.ply", n, true, true);
  n.faces.resize(n.faces.size() / 2);
  ASSERT_TRUE(v.finish(n));
  EXPECT_FALSE(v.faces_reused());
  expect_reads_back_as(dir / "fewer.ply", n);
  // A vertex moved past float's range (1e4) after begin(): finish() sees it while it writes the float
  // rows and writes the file again in double, as the one-pass writer would.
  TriangleMesh far = grid_mesh(60);
  add_normals_and_colours(far);
  auto u = PlyMeshWriter::begin(dir / "far.ply", far, true, true);
  far.vertices[1234] = Eigen::Vector3d(20000.123456789, -3.25, 0.5);
  ASSERT_TRUE(u.finish(far));
  EXPECT_FALSE(u.faces_reused());
  auto back = read_ply(dir / "far.ply");
  ASSERT_TRUE(back) << back.error().message;
  EXPECT_EQ(back->vertices.points[1234], far.vertices[1234]);  // exactly: double rows
  EXPECT_EQ(back->vertices.points[7], far.vertices[7]);
  ASSERT_TRUE(write_ply(dir / "far-one-pass.ply", far));
  EXPECT_EQ(read_file(dir / "far.ply").value(), read_file(dir / "far-one-pass.ply").value());
  // A folder that does not exist: finish() says so, naming the file, and leaves nothing.
  auto bad = PlyMeshWriter::begin(dir / "no-such-folder" / "m.ply", n, true, true);
  const auto r = bad.finish(n);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("no-such-folder"), std::string::npos) << r.error().message;
}

TEST(AtomicFile, PiecesWrittenAtTheirOffsetsInAnyOrderReadBackInPlaceWithOrWithoutODirect) {
  test::TempDir dir;
  std::string expected(300'001, '\0');
  for (std::size_t i = 0; i < expected.size(); ++i) expected[i] = static_cast<char>('a' + (i * 31) % 26);
  // Three pieces, the last first; the middle one placed for O_DIRECT (DirectBuffer), the others not.
  const std::array<std::pair<std::size_t, std::size_t>, 3> pieces{{{200'003, 99'998}, {0, 7}, {7, 199'996}}};
  auto f = AtomicFile::create(dir / "pieces.bin");
  ASSERT_TRUE(f);
  DirectBuffer placed;
  for (const auto& [at, size] : pieces) {
    // The others one byte off their place in a block: all of them through the page cache.
    char* b = placed.place(at == 7 ? at : at + 1, size);
    std::memcpy(b, expected.data() + at, size);
    ASSERT_TRUE(f->write_at(at, {b, size}));
  }
  if (takes_o_direct(dir.path())) {
    // [4096, 196608): the whole blocks of the middle piece, [7, 200003).
    EXPECT_EQ(f->direct_bytes(), 196'608u - 4096u);
  } else {
    EXPECT_EQ(f->direct_bytes(), 0u);
  }
  ASSERT_TRUE(f->commit());
  const auto back = read_file(dir / "pieces.bin").value();
  ASSERT_EQ(back.size(), expected.size());
  const auto differs = std::mismatch(back.begin(), back.end(), expected.begin()).first;
  EXPECT_EQ(differs, back.end()) << "first difference at byte " << (differs - back.begin());
  EXPECT_FALSE(f->write_at(0, "x"));  // after commit
}
