// SPDX-License-Identifier: GPL-3.0-or-later
// LAS reader and writer: laspy's test files (tests/data, BSD-2) against the values laspy's own tests
// assert on them (tests/test_reading_1_2.py, test_reading_1_4.py, test_extrabytes.py), byte-identical
// re-writing, LAS -> PLY -> LAS round trips and files whose headers lie.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <fstream>
#include <random>
#include <set>

#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "test_support.hpp"

namespace lithoscan::formats {
namespace {


template <class V>
auto minmax(const V& v) {
  const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
  return std::pair{*lo, *hi};
}

std::string bytes_of(const std::filesystem::path& f) { return test::read_text(f); }

// The point records of a LAS file: offset_to_points .. + count * record_length.
std::string point_records(const std::filesystem::path& f) {
  auto r = LasReader::open(f);
  EXPECT_TRUE(r) << r.error().message;
  if (!r) return {};
  const auto& h = r->header();
  return bytes_of(f).substr(h.offset_to_points, static_cast<std::size_t>(h.point_count) * h.record_length);
}

TEST(Las, SimpleLasHeaderHoldsWhatLaspyAsserts) {
  auto r = LasReader::open(test::data_file("simple.las"));
  ASSERT_TRUE(r) << r.error().message;
  const auto& h = r->header();
  EXPECT_EQ(h.version_major, 1);
  EXPECT_EQ(h.version_minor, 2);
  EXPECT_EQ(h.generating_software, "TerraScan");
  EXPECT_EQ(h.system_identifier, "");
  EXPECT_EQ(h.offset_to_points, 227U);
  EXPECT_TRUE(r->vlrs().empty());
  EXPECT_EQ(h.point_format, 3);
  EXPECT_EQ(h.record_length, 34);
  EXPECT_EQ(h.point_count, 1065U);
  EXPECT_EQ(h.points_by_return[0], 925U);
  EXPECT_EQ(h.points_by_return[1], 114U);
  EXPECT_EQ(h.points_by_return[2], 21U);
  EXPECT_EQ(h.points_by_return[3], 5U);
  EXPECT_EQ(h.points_by_return[4], 0U);
  EXPECT_DOUBLE_EQ(h.scale[0], 0.01);
  EXPECT_NEAR(h.max[0], 638982.55, 1e-6);
  EXPECT_NEAR(h.min[0], 635619.85, 1e-6);
  EXPECT_NEAR(h.max[1], 853535.43, 1e-6);
  EXPECT_NEAR(h.min[1], 848899.70, 1e-6);
  EXPECT_NEAR(h.max[2], 586.38, 1e-6);
  EXPECT_NEAR(h.min[2], 406.59, 1e-6);
}

TEST(Las, SimpleLasPointsHoldWhatLaspyAsserts) {
  auto las = read_las_file(test::data_file("simple.las"));
  ASSERT_TRUE(las) << las.error().message;
  const auto& p = las->points;
  ASSERT_EQ(p.size(), 1065U);
  EXPECT_EQ(minmax(p.x), std::pair(63561985, 63898255));
  EXPECT_EQ(minmax(p.y), std::pair(84889970, 85353543));
  EXPECT_EQ(minmax(p.z), std::pair(40659, 58638));
  EXPECT_EQ(minmax(p.intensity), std::pair(std::uint16_t{0}, std::uint16_t{254}));
  EXPECT_EQ(minmax(p.return_number), std::pair(std::uint8_t{1}, std::uint8_t{4}));
  EXPECT_EQ(minmax(p.number_of_returns), std::pair(std::uint8_t{1}, std::uint8_t{4}));
  EXPECT_EQ(minmax(p.edge_of_flight_line), std::pair(std::uint8_t{0}, std::uint8_t{0}));
  EXPECT_EQ(minmax(p.scan_direction), std::pair(std::uint8_t{0}, std::uint8_t{1}));
  EXPECT_EQ(minmax(p.scan_angle), std::pair(std::int16_t{-19}, std::int16_t{18}));
  // Formats 0-5 keep the class (5 bits) and the three flags in one byte.
  EXPECT_EQ(std::count_if(p.classification.begin(), p.classification.end(), [](std::uint8_t c) { return (c & 31) == 1; }), 789);
  EXPECT_EQ(std::count_if(p.classification.begin(), p.classification.end(), [](std::uint8_t c) { return (c & 31) == 2; }), 276);
  EXPECT_EQ(minmax(p.user_data), std::pair(std::uint8_t{117}, std::uint8_t{149}));
  EXPECT_EQ(minmax(p.point_source_id), std::pair(std::uint16_t{7326}, std::uint16_t{7334}));
  const auto gps = minmax(p.gps_time);
  // pytest.approx: relative 1e-6.
  EXPECT_NEAR(gps.first, 245370.417075, 245370.417075 * 1e-6);
  EXPECT_NEAR(gps.second, 249783.162158, 249783.162158 * 1e-6);
  EXPECT_EQ(minmax(p.red), std::pair(std::uint16_t{39}, std::uint16_t{249}));
  EXPECT_EQ(minmax(p.green), std::pair(std::uint16_t{57}, std::uint16_t{239}));
  EXPECT_EQ(minmax(p.blue), std::pair(std::uint16_t{56}, std::uint16_t{249}));
}

TEST(Las, Test14PointsHoldWhatLaspyAsserts) {
  auto las = read_las_file(test::data_file("test1_4.las"));
  ASSERT_TRUE(las) << las.error().message;
  EXPECT_EQ(las->header.version_minor, 4);
  EXPECT_GE(las->header.point_format, 6);
  const auto& p = las->points;
  EXPECT_EQ(minmax(p.x), std::pair(1320803567, 1751224820));
  EXPECT_EQ(minmax(p.y), std::pair(-864646690, -860121188));
  EXPECT_EQ(minmax(p.z), std::pair(-1751937981, -1745638014));
  EXPECT_EQ(minmax(p.intensity), std::pair(std::uint16_t{2}, std::uint16_t{68}));
  EXPECT_EQ(minmax(p.return_number), std::pair(std::uint8_t{1}, std::uint8_t{4}));
  EXPECT_EQ(minmax(p.number_of_returns), std::pair(std::uint8_t{1}, std::uint8_t{4}));
  EXPECT_EQ(minmax(p.edge_of_flight_line), std::pair(std::uint8_t{0}, std::uint8_t{1}));
  EXPECT_EQ(minmax(p.classification), std::pair(std::uint8_t{2}, std::uint8_t{2}));
  EXPECT_EQ(minmax(p.scan_angle), std::pair(std::int16_t{1837}, std::int16_t{3173}));
  EXPECT_EQ(minmax(p.point_source_id), std::pair(std::uint16_t{202}, std::uint16_t{202}));
  EXPECT_EQ(minmax(p.scanner_channel), std::pair(std::uint8_t{0}, std::uint8_t{0}));
  const auto gps = minmax(p.gps_time);
  EXPECT_NEAR(gps.first, 83177420.534005, 83177420.534005 * 1e-6);
  EXPECT_NEAR(gps.second, 83177420.601045, 83177420.601045 * 1e-6);
}

TEST(Las, ExtraBytesFieldsAreNamedAsLaspyNamesThem) {
  auto r = LasReader::open(test::data_file("extrabytes.las"));
  ASSERT_TRUE(r) << r.error().message;
  std::vector<std::string> names;
  for (const auto& e : r->extra_bytes()) names.push_back(e.name);
  EXPECT_EQ(names, (std::vector<std::string>{"Colors", "Reserved", "Flags", "Intensity", "Time"}));
  auto cloud = read_las(test::data_file("extrabytes.las"));
  ASSERT_TRUE(cloud) << cloud.error().message;
  EXPECT_TRUE(cloud->cloud.scalars.contains("Time"));
  EXPECT_TRUE(cloud->cloud.scalars.contains("Colors[0]"));
}

TEST(Las, TheCloudIsScaleTimesXPlusOffsetInDoublePrecision) {
  auto las = read_las_file(test::data_file("simple.las"));
  auto loaded = read_point_cloud(test::data_file("simple.las"));
  ASSERT_TRUE(las && loaded);
  ASSERT_EQ(loaded->cloud.size(), 1065U);
  EXPECT_EQ(loaded->format, "las/1.2/3");
  for (std::size_t k = 0; k < 1065; k += 97) {
    EXPECT_EQ(loaded->cloud.points[k].x(), 0.01 * las->points.x[k] + 0.0);
    EXPECT_EQ(loaded->cloud.points[k].z(), 0.01 * las->points.z[k] + 0.0);
    EXPECT_EQ(loaded->cloud.intensity[k], las->points.intensity[k]);
    EXPECT_EQ(loaded->cloud.scalars.at("classification")[k], las->points.classification[k] & 31);
    // simple.las stores 8-bit colour values: taken as they are.
    EXPECT_EQ(loaded->cloud.colors[k][0], las->points.red[k]);
  }
}

TEST(Las, ChunkedReadingGivesTheSamePointsAsOneRead) {
  auto r = LasReader::open(test::data_file("simple.las"));
  auto all = read_las_file(test::data_file("simple.las"));
  ASSERT_TRUE(r && all);
  LasPoints chunk;
  std::vector<std::int32_t> xs;
  for (;;) {
    auto n = r->read(chunk, 100);
    ASSERT_TRUE(n);
    if (*n == 0) break;
    EXPECT_LE(*n, 100U);
    xs.insert(xs.end(), chunk.x.begin(), chunk.x.end());
  }
  EXPECT_EQ(xs, all->points.x);
}

TEST(Las, ReadingOlderVersionsWorks) {
  auto r = read_las(test::data_file("simple1_1.las"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_TRUE(r->format.starts_with("las/1.1/"));
  EXPECT_GT(r->cloud.size(), 0U);
}

class Rewrite : public testing::TestWithParam<const char*> {};

TEST_P(Rewrite, ReWritingGivesByteIdenticalPointRecords) {
  test::TempDir dir;
  auto las = read_las_file(test::data_file(GetParam()));
  ASSERT_TRUE(las) << las.error().message;
  const auto out = dir / "out.las";
  ASSERT_TRUE(write_las(out, *las));
  EXPECT_EQ(point_records(out), point_records(test::data_file(GetParam())));
  // The header and the extra bytes descriptors read back the same.
  auto again = LasReader::open(out);
  ASSERT_TRUE(again) << again.error().message;
  EXPECT_EQ(again->header().version_minor, 4);
  EXPECT_EQ(again->header().point_count, las->header.point_count);
  EXPECT_EQ(again->header().point_format, las->header.point_format);
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(again->header().min[static_cast<std::size_t>(a)], las->header.min[static_cast<std::size_t>(a)], las->header.scale[static_cast<std::size_t>(a)]);
    EXPECT_NEAR(again->header().max[static_cast<std::size_t>(a)], las->header.max[static_cast<std::size_t>(a)], las->header.scale[static_cast<std::size_t>(a)]);
  }
  ASSERT_EQ(again->extra_bytes().size(), las->extra_bytes.size());
  for (std::size_t i = 0; i < las->extra_bytes.size(); ++i) EXPECT_EQ(again->extra_bytes()[i].name, las->extra_bytes[i].name);
}

TEST_P(Rewrite, StreamingCopyGivesTheSameFileAsTheInMemoryWrite) {
  test::TempDir dir;
  auto las = read_las_file(test::data_file(GetParam()));
  ASSERT_TRUE(las) << las.error().message;
  ASSERT_TRUE(write_las(dir / "a.las", *las));
  auto n = copy_las(test::data_file(GetParam()), dir / "b.las");
  ASSERT_TRUE(n) << n.error().message;
  EXPECT_EQ(*n, las->points.size());
  EXPECT_EQ(test::read_text(dir / "b.las"), test::read_text(dir / "a.las"));
}

INSTANTIATE_TEST_SUITE_P(LaspyFiles, Rewrite, testing::Values("simple.las", "test1_4.las", "extrabytes.las"));

TEST(Las, LasToPlyToLasKeepsEveryPointAndAttributeWithinTheScale) {
  test::TempDir dir;
  auto first = read_las(test::data_file("simple.las"));
  ASSERT_TRUE(first);
  ASSERT_TRUE(write_ply(dir / "a.ply", first->cloud));
  auto ply = read_point_cloud(dir / "a.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  LasWriteOptions o;
  o.scale = 0.01;
  ASSERT_TRUE(write_las(dir / "b.las", ply->cloud, o));
  auto back = read_las(dir / "b.las");
  ASSERT_TRUE(back) << back.error().message;
  ASSERT_EQ(back->cloud.size(), first->cloud.size());
  EXPECT_EQ(back->format, "las/1.4/7");
  for (std::size_t k = 0; k < first->cloud.size(); ++k) {
    EXPECT_LE((back->cloud.points[k] - first->cloud.points[k]).cwiseAbs().maxCoeff(), 0.005 + 1e-9) << k;
    EXPECT_EQ(back->cloud.intensity[k], first->cloud.intensity[k]);
    EXPECT_EQ(back->cloud.colors[k], first->cloud.colors[k]);
    for (const char* s : {"classification", "return_number", "number_of_returns", "user_data", "point_source_id"}) {
      EXPECT_EQ(back->cloud.scalars.at(s)[k], first->cloud.scalars.at(s)[k]) << s << " " << k;
    }
    EXPECT_NEAR(back->cloud.scalars.at("scan_angle_deg")[k], first->cloud.scalars.at("scan_angle_deg")[k], 0.003);
  }
  auto file = read_las_file(test::data_file("simple.las"));
  ASSERT_TRUE(file);
  const auto t = las_gps_time(back->cloud);
  for (std::size_t k = 0; k < t.size(); ++k) EXPECT_NEAR(t[k], file->points.gps_time[k], 1e-6) << k;
}

// test1_4.las's GPS times are ~8.3e7 s, 10 us apart: one float holds them to 8 s (all 1,000 alike);
// gps_time + gps_time_lo keep them to the microsecond through a PLY and a LAS written from the cloud.
TEST(Las, GpsTimeKeepsMicrosecondsThroughPlyAndLas) {
  test::TempDir dir;
  auto file = read_las_file(test::data_file("test1_4.las"));
  auto first = read_las(test::data_file("test1_4.las"));
  ASSERT_TRUE(file && first);
  ASSERT_TRUE(write_ply(dir / "a.ply", first->cloud));
  auto ply = read_point_cloud(dir / "a.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  ASSERT_TRUE(write_las(dir / "b.las", ply->cloud));
  auto back = read_las_file(dir / "b.las");
  ASSERT_TRUE(back) << back.error().message;
  const auto& want = file->points.gps_time;
  ASSERT_EQ(back->points.gps_time.size(), want.size());
  EXPECT_EQ(std::set<double>(want.begin(), want.end()).size(), 1000U);
  const auto in_cloud = las_gps_time(first->cloud);
  for (std::size_t k = 0; k < want.size(); ++k) {
    EXPECT_NEAR(in_cloud[k], want[k], 1e-6) << k;
    EXPECT_NEAR(back->points.gps_time[k], want[k], 1e-6) << k;
  }
}

// Every point format 0-10: random records with every field in its range written and read back equal
// (decode and encode are inverses, wave packets and extra bytes included).
class EveryFormat : public testing::TestWithParam<int> {};

TEST_P(EveryFormat, RecordsReadBackAsWritten) {
  const int f = GetParam();
  std::mt19937 rng(static_cast<unsigned>(f) + 1);
  auto u = [&](int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); };
  LasFile las;
  las.header.point_format = static_cast<std::uint8_t>(f);
  las.header.scale = {0.001, 0.001, 0.001};
  LasPoints& p = las.points;
  p.format = f;
  p.extra_size = 3;
  const bool ext = f >= 6;
  const std::size_t n = 500;
  for (std::size_t k = 0; k < n; ++k) {
    p.x.push_back(u(-2000000000, 2000000000)), p.y.push_back(u(-5, 5)), p.z.push_back(u(0, 100000));
    p.intensity.push_back(static_cast<std::uint16_t>(u(0, 65535)));
    p.return_number.push_back(static_cast<std::uint8_t>(u(0, ext ? 15 : 7)));
    p.number_of_returns.push_back(static_cast<std::uint8_t>(u(0, ext ? 15 : 7)));
    p.scan_direction.push_back(static_cast<std::uint8_t>(u(0, 1)));
    p.edge_of_flight_line.push_back(static_cast<std::uint8_t>(u(0, 1)));
    p.classification.push_back(static_cast<std::uint8_t>(u(0, 255)));
    if (ext) p.class_flags.push_back(static_cast<std::uint8_t>(u(0, 15))), p.scanner_channel.push_back(static_cast<std::uint8_t>(u(0, 3)));
    p.user_data.push_back(static_cast<std::uint8_t>(u(0, 255)));
    p.scan_angle.push_back(static_cast<std::int16_t>(ext ? u(-30000, 30000) : u(-90, 90)));
    p.point_source_id.push_back(static_cast<std::uint16_t>(u(0, 65535)));
    if (las_has_gps_time(f)) p.gps_time.push_back(u(0, 1000000) * 1e-3 + 1e9);
    if (las_has_rgb(f)) p.red.push_back(static_cast<std::uint16_t>(u(0, 65535))), p.green.push_back(static_cast<std::uint16_t>(u(0, 65535))),
        p.blue.push_back(static_cast<std::uint16_t>(u(0, 65535)));
    if (las_has_nir(f)) p.nir.push_back(static_cast<std::uint16_t>(u(0, 65535)));
    if (las_has_wave_packet(f)) {
      for (int b = 0; b < 29; ++b) p.wave_packet.push_back(static_cast<std::uint8_t>(u(0, 255)));
    }
    for (int b = 0; b < 3; ++b) p.extra.push_back(static_cast<std::uint8_t>(u(0, 255)));
  }
  test::TempDir dir;
  ASSERT_TRUE(write_las(dir / "f.las", las));
  auto back = read_las_file(dir / "f.las");
  ASSERT_TRUE(back) << back.error().message;
  const auto& q = back->points;
  EXPECT_EQ(back->header.point_format, f);
  EXPECT_EQ(back->header.record_length, las_point_size(f) + 3);
  EXPECT_EQ(q.x, p.x);
  EXPECT_EQ(q.y, p.y);
  EXPECT_EQ(q.z, p.z);
  EXPECT_EQ(q.intensity, p.intensity);
  EXPECT_EQ(q.return_number, p.return_number);
  EXPECT_EQ(q.number_of_returns, p.number_of_returns);
  EXPECT_EQ(q.scan_direction, p.scan_direction);
  EXPECT_EQ(q.edge_of_flight_line, p.edge_of_flight_line);
  EXPECT_EQ(q.classification, p.classification);
  EXPECT_EQ(q.class_flags, p.class_flags);
  EXPECT_EQ(q.scanner_channel, p.scanner_channel);
  EXPECT_EQ(q.user_data, p.user_data);
  EXPECT_EQ(q.scan_angle, p.scan_angle);
  EXPECT_EQ(q.point_source_id, p.point_source_id);
  EXPECT_EQ(q.gps_time, p.gps_time);
  EXPECT_EQ(q.red, p.red);
  EXPECT_EQ(q.green, p.green);
  EXPECT_EQ(q.blue, p.blue);
  EXPECT_EQ(q.nir, p.nir);
  EXPECT_EQ(q.wave_packet, p.wave_packet);
  EXPECT_EQ(q.extra, p.extra);
  auto cloud = read_las(dir / "f.las");
  ASSERT_TRUE(cloud) << cloud.error().message;
  EXPECT_EQ(cloud->cloud.size(), n);
  EXPECT_EQ(cloud->cloud.has_colors(), las_has_rgb(f));
  EXPECT_EQ(cloud->cloud.scalars.contains("gps_time"), las_has_gps_time(f));
  EXPECT_DOUBLE_EQ(cloud->cloud.points[7].x(), 0.001 * p.x[7]);
}

INSTANTIATE_TEST_SUITE_P(Formats0To10, EveryFormat, testing::Range(0, 11));

TEST(Las, OtherScalarsAreWrittenAsFloatExtraBytes) {
  test::TempDir dir;
  PointCloud c;
  c.points = {{1.0, 2.0, 3.0}, {-4.5, 6.25, 1000.125}};
  c.scalars["deviation"] = {0.125f, -0.5f};
  ASSERT_TRUE(write_las(dir / "d.las", c));
  auto r = LasReader::open(dir / "d.las");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->header().point_format, 6);
  ASSERT_EQ(r->extra_bytes().size(), 1U);
  EXPECT_EQ(r->extra_bytes()[0].name, "deviation");
  EXPECT_EQ(r->extra_bytes()[0].data_type, 9);
  auto back = read_las(dir / "d.las");
  ASSERT_TRUE(back);
  EXPECT_EQ(back->cloud.scalars.at("deviation"), c.scalars["deviation"]);
  EXPECT_NEAR(back->cloud.points[1].z(), 1000.125, 1e-4);
  EXPECT_NEAR(back->cloud.points[1].x(), -4.5, 1e-4);
}

// Bad input: every case an error naming the file, never a crash or a huge allocation.
class BadLas : public testing::Test {
 protected:
  std::string original = bytes_of(test::data_file("simple.las"));
  test::TempDir dir;
  std::filesystem::path write(const std::string& bytes) {
    const auto f = dir / "bad.las";
    std::ofstream(f, std::ios::binary) << bytes;
    return f;
  }
  template <class T>
  std::string patched(std::size_t at, T v) {
    std::string s = original;
    std::memcpy(s.data() + at, &v, sizeof v);
    return s;
  }
  void expect_refused(const std::string& bytes, const std::string& says) {
    const auto f = write(bytes);
    auto r = read_point_cloud(f);
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find(f.string()), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(says), std::string::npos) << r.error().message;
    EXPECT_EQ(exit_code(r.error().code), 2) << r.error().message;
  }
};

TEST_F(BadLas, ATruncatedFileIsRefused) { expect_refused(original.substr(0, original.size() - 10), "truncated"); }
TEST_F(BadLas, AShortHeaderIsRefused) { expect_refused(original.substr(0, 100), "too short"); }
TEST_F(BadLas, ALyingPointCountIsRefusedBeforeAllocating) { expect_refused(patched<std::uint32_t>(107, 0xFFFFFFFFU), "declares 4294967295 points"); }
TEST_F(BadLas, AnUnknownPointFormatIsRefused) { expect_refused(patched<std::uint8_t>(104, 11), "format 11"); }
TEST_F(BadLas, AShortRecordLengthIsRefused) { expect_refused(patched<std::uint16_t>(105, 20), "record length 20"); }
TEST_F(BadLas, AnOffsetPastTheEndIsRefused) { expect_refused(patched<std::uint32_t>(96, 0x7FFFFFFF), "offset to the points"); }
TEST_F(BadLas, VlrsPastThePointsAreRefused) { expect_refused(patched<std::uint32_t>(100, 1000000), "VLR"); }
TEST_F(BadLas, ANonLasFileIsRefused) { expect_refused(std::string(400, 'x'), "LASF"); }
TEST_F(BadLas, AZeroScaleIsRefused) { expect_refused(patched<double>(131, 0.0), "scale"); }

}  // namespace
}  // namespace lithoscan::formats
