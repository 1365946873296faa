// SPDX-License-Identifier: GPL-3.0-or-later
// E57 reader and writer: libE57Format's test files (tests/data, CC0; bunnyDouble.e57 from ../shared),
// the bad ones refused with the file and what is wrong, poses applied, a write -> read round trip.
#include <gtest/gtest.h>

#include <cstring>
#include <fstream>

#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "test_support.hpp"

namespace lithoscan::formats {
namespace {


TEST(E57, Crc32cOfTheCheckStringIsTheKnownValue) {
  const char* s = "123456789";
  EXPECT_EQ(crc32c(reinterpret_cast<const std::uint8_t*>(s), 9), 0xE3069283U);
}

TEST(E57, TheColouredCubeReadsWithItsColours) {
  auto r = read_point_cloud(test::data_file("ColouredCubeFloat.e57"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->format, "e57/1.0");
  ASSERT_EQ(r->cloud.size(), 7680U);
  ASSERT_TRUE(r->cloud.has_colors());
  bool coloured = false;
  for (std::size_t k = 0; k < r->cloud.size(); ++k) {
    const auto& p = r->cloud.points[k];
    EXPECT_LE(p.cwiseAbs().maxCoeff(), 0.5 + 1e-6);
    coloured |= r->cloud.colors[k] != Rgb{0, 0, 0};
  }
  EXPECT_TRUE(coloured);
}

TEST(E57, ScaledIntegerCoordinatesFromAnotherWriterRead) {
  auto reader = E57Reader::open(test::data_file("ColourRepresentation.e57"));
  ASSERT_TRUE(reader) << reader.error().message;
  ASSERT_EQ(reader->scans().size(), 1U);
  EXPECT_EQ(reader->scans()[0].records, 153U);
  EXPECT_EQ(reader->scans()[0].fields[0].type, "ScaledInteger");
  auto r = read_e57(test::data_file("ColourRepresentation.e57"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->cloud.size() + r->dropped_non_finite, 153U);
  for (const auto& p : r->cloud.points) {
    EXPECT_LE(p.cwiseAbs().maxCoeff(), 0.5 + 1e-9);
    // ScaledInteger with scale 0.001: every coordinate is a whole number of millimetres.
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(p[a] * 1000, std::round(p[a] * 1000), 1e-6);
  }
}

TEST(E57, TheBunnyFromTheReferenceSetReadsWithinItsBounds) {
  const auto f = test::source_dir() / "../shared/data/real/e57/bunnyDouble.e57";
  if (!std::filesystem::exists(f)) GTEST_SKIP() << "../shared/data/real is absent";
  auto r = read_e57(f);
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->points_in_file, 30571U);
  EXPECT_EQ(r->cloud.size() + r->dropped_non_finite, 30571U);
  for (const auto& p : r->cloud.points) {
    EXPECT_GE(p.x(), -0.094689 - 1e-9);
    EXPECT_LE(p.x(), 0.061009 + 1e-9);
    EXPECT_GE(p.y(), 0.040011 - 1e-9);
    EXPECT_LE(p.y(), 0.187321 + 1e-9);
  }
}

TEST(E57, WritingAndReadingBackKeepsPointsIntensityAndColour) {
  test::TempDir dir;
  PointCloud c;
  for (int i = 0; i < 5000; ++i) {
    c.points.emplace_back(0.001 * i, std::sin(i) * 10, 650000.0 + i);
    c.intensity.push_back(static_cast<float>(i % 77));
    c.colors.push_back(Rgb{static_cast<std::uint8_t>(i % 256), static_cast<std::uint8_t>((i * 7) % 256), 3});
  }
  ASSERT_TRUE(write_e57(dir / "w.e57", c));
  EXPECT_EQ(std::filesystem::file_size(dir / "w.e57") % 1024, 0U);
  auto r = read_e57(dir / "w.e57");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->cloud.size(), c.size());
  EXPECT_EQ(r->cloud.points, c.points);
  EXPECT_EQ(r->cloud.intensity, c.intensity);
  EXPECT_EQ(r->cloud.colors, c.colors);
}

TEST(E57, NormalsAndScalarsTravelAsExtensionFields) {
  test::TempDir dir;
  PointCloud c;
  for (int i = 0; i < 300; ++i) {
    c.points.emplace_back(i, 2.0 * i, -1.0 * i);
    c.normals.emplace_back(0.0f, 0.6f, 0.8f);
    c.scalars["classification"].push_back(static_cast<float>(i % 7));
    c.scalars["deviation"].push_back(0.001f * static_cast<float>(i));
  }
  ASSERT_TRUE(write_e57(dir / "x.e57", c));
  auto r = read_e57(dir / "x.e57");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->cloud.normals, c.normals);
  EXPECT_EQ(r->cloud.scalars.at("classification"), c.scalars.at("classification"));
  EXPECT_EQ(r->cloud.scalars.at("deviation"), c.scalars.at("deviation"));
}

TEST(E57, LasToE57ToPlyToLasKeepsEveryPointAndAttributeWithinTheScale) {
  test::TempDir dir;
  auto first = read_las(test::data_file("simple.las"));
  ASSERT_TRUE(first) << first.error().message;
  ASSERT_TRUE(write_e57(dir / "a.e57", first->cloud));
  auto e57 = read_e57(dir / "a.e57");
  ASSERT_TRUE(e57) << e57.error().message;
  ASSERT_TRUE(write_ply(dir / "b.ply", e57->cloud));
  auto ply = read_point_cloud(dir / "b.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  LasWriteOptions o;
  o.scale = 0.01;
  ASSERT_TRUE(write_las(dir / "c.las", ply->cloud, o));
  auto last = read_las(dir / "c.las");
  ASSERT_TRUE(last) << last.error().message;
  const auto& a = first->cloud;
  const auto& b = last->cloud;
  ASSERT_EQ(b.size(), a.size());
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_LE((b.points[k] - a.points[k]).cwiseAbs().maxCoeff(), 0.005 + 1e-9) << k;
    EXPECT_EQ(b.intensity[k], a.intensity[k]) << k;
    EXPECT_EQ(b.colors[k], a.colors[k]) << k;
  }
  for (const auto& [name, values] : a.scalars) {
    ASSERT_TRUE(b.scalars.contains(name)) << name;
    for (std::size_t k = 0; k < a.size(); ++k) {
      // scan angles travel in 0.006 degree steps in LAS 1.4; everything else as the float it was read as
      const float tol = name == "scan_angle_deg" ? 0.003f : 0.0f;
      EXPECT_NEAR(b.scalars.at(name)[k], values[k], tol) << name << " " << k;
    }
  }
  // GPS time in double precision (gps_time + gps_time_lo) through all four files
  auto file = read_las_file(test::data_file("simple.las"));
  ASSERT_TRUE(file);
  const auto t = las_gps_time(b);
  for (std::size_t k = 0; k < t.size(); ++k) EXPECT_NEAR(t[k], file->points.gps_time[k], 1e-6) << k;
}

TEST(E57, APoseIsApplied) {
  test::TempDir dir;
  PointCloud c;
  c.points = {{1, 0, 0}, {0, 2, 0}, {0, 0, 3}};
  E57WriteOptions o;
  o.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));  // a quarter turn about z
  o.translation = Eigen::Vector3d(10, 0, 0);
  ASSERT_TRUE(write_e57(dir / "p.e57", c, o));
  auto reader = E57Reader::open(dir / "p.e57");
  ASSERT_TRUE(reader) << reader.error().message;
  EXPECT_TRUE(reader->scans()[0].has_pose);
  auto r = read_e57(dir / "p.e57");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->cloud.size(), 3U);
  EXPECT_NEAR((r->cloud.points[0] - Eigen::Vector3d(10, 1, 0)).norm(), 0, 1e-12);
  EXPECT_NEAR((r->cloud.points[1] - Eigen::Vector3d(8, 0, 0)).norm(), 0, 1e-12);
  EXPECT_NEAR((r->cloud.points[2] - Eigen::Vector3d(10, 0, 3)).norm(), 0, 1e-12);
}

TEST(E57, SphericalCoordinatesAreConvertedToCartesian) {
  test::TempDir dir;
  PointCloud c;
  for (int i = 0; i < 200; ++i) c.points.emplace_back(std::cos(0.1 * i) * (1 + i), std::sin(0.1 * i) * 3, 0.05 * i - 4);
  E57WriteOptions o;
  o.spherical = true;
  ASSERT_TRUE(write_e57(dir / "s.e57", c, o));
  auto reader = E57Reader::open(dir / "s.e57");
  ASSERT_TRUE(reader) << reader.error().message;
  EXPECT_TRUE(reader->scans()[0].spherical);
  auto r = read_e57(dir / "s.e57");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->cloud.size(), c.size());
  for (std::size_t k = 0; k < c.size(); ++k) EXPECT_NEAR((r->cloud.points[k] - c.points[k]).norm(), 0.0, 1e-9) << k;
}

TEST(E57, EveryScanIsReadWithItsOwnPoseAndOneScanAlone) {
  test::TempDir dir;
  PointCloud a, b;
  for (int i = 0; i < 2000; ++i) a.points.emplace_back(0.01 * i, 1.0, 0.0);
  for (int i = 0; i < 3000; ++i) b.points.emplace_back(1.0, 0.01 * i, 2.0);
  std::vector<E57ScanToWrite> scans(2);
  scans[0].cloud = &a;
  scans[0].options.translation = Eigen::Vector3d(100, 0, 0);
  scans[1].cloud = &b;
  scans[1].options.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  scans[1].options.name = "station 2";
  ASSERT_TRUE(write_e57(dir / "two.e57", scans));
  auto reader = E57Reader::open(dir / "two.e57");
  ASSERT_TRUE(reader) << reader.error().message;
  ASSERT_EQ(reader->scans().size(), 2U);
  EXPECT_EQ(reader->scans()[1].name, "station 2");
  EXPECT_EQ(reader->scans()[1].records, 3000U);
  auto all = read_e57(dir / "two.e57");
  ASSERT_TRUE(all) << all.error().message;
  ASSERT_EQ(all->cloud.size(), 5000U);
  EXPECT_NEAR((all->cloud.points[10] - Eigen::Vector3d(100.1, 1, 0)).norm(), 0, 1e-12);
  EXPECT_NEAR((all->cloud.points[2000 + 10] - Eigen::Vector3d(1, -0.1, -2)).norm(), 0, 1e-12);
  auto second = read_e57(dir / "two.e57", 1);
  ASSERT_TRUE(second) << second.error().message;
  ASSERT_EQ(second->cloud.size(), 3000U);
  EXPECT_NEAR((second->cloud.points[10] - Eigen::Vector3d(1, -0.1, -2)).norm(), 0, 1e-12);
  EXPECT_FALSE(read_e57(dir / "two.e57", 2));
}

struct BadCase {
  const char* file;
  const char* says;
};
class BadE57 : public testing::TestWithParam<BadCase> {};

TEST_P(BadE57, IsRefusedNamingTheFileAndWhatIsWrong) {
  const auto f = test::data_file(GetParam().file);
  auto r = read_point_cloud(f);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find(f.string()), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find(GetParam().says), std::string::npos) << r.error().message;
  EXPECT_EQ(exit_code(r.error().code), 2);
}

INSTANTIATE_TEST_SUITE_P(LibE57FormatFiles, BadE57,
                         testing::Values(BadCase{"bad-crc.e57", "CRC-32C"}, BadCase{"empty.e57", "no scans"},
                                         BadCase{"ZeroPoints.e57", "no points"}, BadCase{"InvalidCVHeader.e57", "invalid compressed vector header"}));

TEST(E57, ABadCrcInAPageNoScanReadsIsStillFound) {
  // A written file with one more page of padding after the XML, then a flipped byte in that page.
  test::TempDir dir;
  PointCloud c;
  c.points = {{1, 0, 0}, {0, 2, 0}};
  ASSERT_TRUE(write_e57(dir / "a.e57", c));
  std::string bytes = test::read_text(dir / "a.e57");
  std::string page(1020, ' ');
  const std::uint32_t crc = crc32c(reinterpret_cast<const std::uint8_t*>(page.data()), 1020);
  for (int i = 0; i < 4; ++i) page.push_back(static_cast<char>(crc >> (24 - 8 * i)));
  page[500] = 'x';  // now the CRC is wrong
  bytes += page;
  const std::uint64_t length = bytes.size();
  std::memcpy(bytes.data() + 16, &length, 8);
  const std::uint32_t c0 = crc32c(reinterpret_cast<const std::uint8_t*>(bytes.data()), 1020);
  for (int i = 0; i < 4; ++i) bytes[1020 + static_cast<std::size_t>(i)] = static_cast<char>(c0 >> (24 - 8 * i));
  std::ofstream(dir / "b.e57", std::ios::binary) << bytes;
  auto r = read_e57(dir / "b.e57");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find(fmt::format("page {}", bytes.size() / 1024 - 1)), std::string::npos) << r.error().message;
}

TEST(E57, ATruncatedFileIsRefused) {
  test::TempDir dir;
  const std::string bytes = test::read_text(test::data_file("ColouredCubeFloat.e57"));
  std::ofstream(dir / "t.e57", std::ios::binary) << bytes.substr(0, bytes.size() - 2048);
  auto r = read_point_cloud(dir / "t.e57");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("truncated"), std::string::npos) << r.error().message;
}

TEST(E57, ALyingRecordCountIsRefusedBeforeAllocating) {
  test::TempDir dir;
  PointCloud c;
  c.points = {{1, 0, 0}, {0, 2, 0}};
  ASSERT_TRUE(write_e57(dir / "a.e57", c));
  std::string bytes = test::read_text(dir / "a.e57");
  const auto at = bytes.find("recordCount=\"2\"");
  ASSERT_NE(at, std::string::npos);
  bytes.replace(at, 15, "recordCount=\"9\"");  // same length; the page CRC is now wrong, then fixed
  const std::size_t page = at / 1024;
  const std::uint32_t crc = crc32c(reinterpret_cast<const std::uint8_t*>(bytes.data() + page * 1024), 1020);
  for (int i = 0; i < 4; ++i) bytes[page * 1024 + 1020 + static_cast<std::size_t>(i)] = static_cast<char>(crc >> (24 - 8 * i));
  std::ofstream(dir / "b.e57", std::ios::binary) << bytes;
  auto r = read_point_cloud(dir / "b.e57");
  ASSERT_FALSE(r);
  EXPECT_EQ(exit_code(r.error().code), 2);
}

}  // namespace
}  // namespace lithoscan::formats
