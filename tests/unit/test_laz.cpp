// SPDX-License-Identifier: GPL-3.0-or-later
// LAZ decoding: each LAZ of laspy's test data decodes to exactly the point records of its LAS twin
// (simple.laz == simple.las: 1,065 points, format 3; extra.laz == extrabytes.las: format 3 with 27
// extra bytes), autzen_trim.laz decodes whole and within its header bounds, and files whose chunk
// tables or LASzip VLRs lie are refused.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <tuple>
#include <fstream>

#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "test_support.hpp"

namespace lithoscan::formats {
namespace {

std::filesystem::path shared(const std::string& name) { return test::source_dir() / "../shared/data/real/las" / name; }

// Every record of a file, encoded back to bytes.
std::vector<std::uint8_t> records(const LasFile& f) {
  const std::size_t len = static_cast<std::size_t>(las_point_size(f.points.format)) + f.points.extra_size;
  std::vector<std::uint8_t> out(len * f.points.size());
  for (std::size_t k = 0; k < f.points.size(); ++k) encode_las_record(f.points, k, out.data() + k * len);
  return out;
}

void expect_same_points(const std::filesystem::path& laz, const std::filesystem::path& las) {
  auto a = read_las_file(laz);
  ASSERT_TRUE(a) << a.error().message;
  auto b = read_las_file(las);
  ASSERT_TRUE(b) << b.error().message;
  ASSERT_EQ(a->points.size(), b->points.size());
  const auto ra = records(*a), rb = records(*b);
  ASSERT_EQ(ra.size(), rb.size());
  const std::size_t len = ra.size() / a->points.size();
  for (std::size_t k = 0; k < a->points.size(); ++k) {
    ASSERT_EQ(std::memcmp(ra.data() + k * len, rb.data() + k * len, len), 0) << "point " << k << " differs";
  }
}

TEST(Laz, SimpleLazDecodesToTheRecordsOfSimpleLas) {
  auto r = LasReader::open(test::data_file("simple.laz"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_TRUE(r->header().compressed);
  EXPECT_EQ(r->header().point_count, 1065U);
  expect_same_points(test::data_file("simple.laz"), test::data_file("simple.las"));
}

TEST(Laz, ConvertingLazToLasGivesTheFileThatConvertingItsTwinGives) {
  test::TempDir dir;
  ASSERT_TRUE(copy_las(test::data_file("simple.laz"), dir / "from-laz.las"));
  ASSERT_TRUE(copy_las(test::data_file("simple.las"), dir / "from-las.las"));
  auto a = LasReader::open(dir / "from-laz.las");
  ASSERT_TRUE(a) << a.error().message;
  EXPECT_FALSE(a->header().compressed);
  EXPECT_TRUE(a->vlrs().empty());  // the LASzip VLR is not carried into an uncompressed file
  const std::string x = test::read_text(dir / "from-laz.las"), y = test::read_text(dir / "from-las.las");
  ASSERT_EQ(x.size(), y.size());
  EXPECT_EQ(x.substr(375), y.substr(375));  // the records (the headers differ in software name only)
}

TEST(Laz, ExtraLazDecodesToTheRecordsOfExtrabytesLas) {
  if (!std::filesystem::exists(shared("extra.laz"))) GTEST_SKIP() << "../shared/data/real is absent";
  expect_same_points(shared("extra.laz"), test::data_file("extrabytes.las"));
}

TEST(Laz, AutzenDecodesWithinItsHeaderBounds) {
  if (!std::filesystem::exists(shared("autzen_trim.laz"))) GTEST_SKIP() << "../shared/data/real is absent";
  auto r = read_point_cloud(shared("autzen_trim.laz"));
  ASSERT_TRUE(r) << r.error().message;
  auto h = LasReader::open(shared("autzen_trim.laz"));
  ASSERT_TRUE(h);
  ASSERT_EQ(r->cloud.size(), h->header().point_count);
  for (const auto& p : r->cloud.points) {
    for (int a = 0; a < 3; ++a) {
      EXPECT_GE(p[a], h->header().min[static_cast<std::size_t>(a)] - 1e-6);
      EXPECT_LE(p[a], h->header().max[static_cast<std::size_t>(a)] + 1e-6);
    }
  }
}

// simple.copc.laz: the points of simple.las as LAZ 1.4 point format 7 (layered compressor), reordered
// into COPC's octree nodes (variable-size chunks): the same multiset of points.
TEST(Laz, SimpleCopcLazHoldsThePointsOfSimpleLas) {
  if (!std::filesystem::exists(shared("simple.copc.laz"))) GTEST_SKIP() << "../shared/data/real is absent";
  auto copc = read_las_file(shared("simple.copc.laz"));
  ASSERT_TRUE(copc) << copc.error().message;
  auto las = read_las_file(test::data_file("simple.las"));
  ASSERT_TRUE(las);
  EXPECT_EQ(copc->points.format, 7);
  ASSERT_EQ(copc->points.size(), las->points.size());
  using Key = std::tuple<std::int64_t, std::int64_t, std::int64_t, int, int, int, int, double, int, int, int, int, int>;
  auto keys = [](const LasFile& f) {
    const auto& p = f.points;
    std::vector<Key> k;
    for (std::size_t i = 0; i < p.size(); ++i) {
      // Coordinates in units of 0.01 m whatever the file's scale and offset.
      auto q = [&](std::int32_t v, int a) { return std::llround((f.header.scale[static_cast<std::size_t>(a)] * v + f.header.offset[static_cast<std::size_t>(a)]) * 100); };
      k.emplace_back(q(p.x[i], 0), q(p.y[i], 1), q(p.z[i], 2), p.intensity[i], p.return_number[i], p.number_of_returns[i],
                     p.format < 6 ? p.classification[i] & 31 : p.classification[i], p.gps_time[i], p.red[i], p.green[i], p.blue[i], p.user_data[i],
                     p.point_source_id[i]);
    }
    std::sort(k.begin(), k.end());
    return k;
  };
  const auto a = keys(*copc), b = keys(*las);
  std::size_t same = 0;
  for (std::size_t i = 0; i < a.size(); ++i) same += a[i] == b[i];
  EXPECT_EQ(same, a.size());
}

class BadLaz : public testing::Test {
 protected:
  std::string original = test::read_text(test::data_file("simple.laz"));
  test::TempDir dir;
  void expect_refused(const std::string& bytes, const std::string& says) {
    const auto f = dir / "bad.laz";
    std::ofstream(f, std::ios::binary) << bytes;
    auto r = read_point_cloud(f);
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find(f.string()), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(says), std::string::npos) << r.error().message;
    EXPECT_EQ(exit_code(r.error().code), 2) << r.error().message;
  }
};

TEST_F(BadLaz, AChunkTableOffsetPastTheEndIsRefused) {
  std::string s = original;
  auto h = LasReader::open(test::data_file("simple.laz"));
  ASSERT_TRUE(h);
  const std::int64_t past = static_cast<std::int64_t>(s.size()) + 1000;
  std::memcpy(s.data() + h->header().offset_to_points, &past, 8);
  expect_refused(s, "chunk table");
}

TEST_F(BadLaz, ATruncatedFileIsRefused) { expect_refused(original.substr(0, original.size() / 2), "chunk table"); }

TEST_F(BadLaz, ALyingPointCountIsRefused) {
  std::string s = original;
  const std::uint32_t n = 4000000000U;
  std::memcpy(s.data() + 107, &n, 4);
  expect_refused(s, "chunk");
}

TEST_F(BadLaz, AHugePointCountInOneHugeChunkIsRefusedBeforeDecoding) {
  // 4e9 points in one chunk of 4e9 points: a chunk of a few kilobytes cannot hold them.
  std::string s = original;
  const auto at = s.find("laszip encoded");
  ASSERT_NE(at, std::string::npos);
  const std::size_t vlr_data = at - 2 + 54;  // the VLR header starts 2 bytes before its user id
  const std::uint32_t chunk = 4000000000U, n = 4000000000U;
  std::memcpy(s.data() + vlr_data + 12, &chunk, 4);
  std::memcpy(s.data() + 107, &n, 4);
  const auto t0 = std::chrono::steady_clock::now();
  expect_refused(s, "claims 4000000000 points");
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(2));
}

TEST_F(BadLaz, AMissingLaszipVlrIsRefused) {
  std::string s = original;
  const auto at = s.find("laszip encoded");
  ASSERT_NE(at, std::string::npos);
  s[at] = 'X';
  expect_refused(s, "LASzip VLR");
}

TEST_F(BadLaz, CorruptedChunkBytesAreRefusedOrDecodeWithoutCrashing) {
  // Flipped bytes inside the compressed stream: the coder decodes other values (no check sum in LAZ),
  // but must stay inside its buffer and finish.
  std::string s = original;
  auto h = LasReader::open(test::data_file("simple.laz"));
  ASSERT_TRUE(h);
  for (std::size_t i = h->header().offset_to_points + 100; i < s.size() - 200; i += 37) s[i] = static_cast<char>(s[i] ^ 0x5A);
  const auto f = dir / "flipped.laz";
  std::ofstream(f, std::ios::binary) << s;
  auto r = read_point_cloud(f);
  if (r) {
    EXPECT_EQ(r->cloud.size(), 1065U);
  }
}

}  // namespace
}  // namespace lithoscan::formats
