// SPDX-License-Identifier: GPL-3.0-or-later
// read_point_cloud on real files written by others (PCL's test clouds, a photogrammetric rock face) and
// on files written here in every encoding; LZF against its own compressor on awkward inputs.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <random>

#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::formats;

namespace {

std::filesystem::path data(const char* name) { return test::source_dir() / "tests/data" / name; }

void write_bytes(const std::filesystem::path& file, const std::string& bytes) {
  std::ofstream out(file, std::ios::binary);
  out << bytes;
}

PointCloud sample_cloud(std::size_t n) {
  PointCloud c;
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> u(-20, 20);
  for (std::size_t i = 0; i < n; ++i) {
    c.points.emplace_back(u(rng), u(rng), u(rng));
    c.colors.push_back(Rgb{static_cast<std::uint8_t>(i % 256), static_cast<std::uint8_t>((i * 7) % 256), 9});
    c.intensity.push_back(static_cast<float>(i % 100) / 100.0f);
    c.scalars["deviation"].push_back(static_cast<float>(u(rng)) * 0.01f);
  }
  return c;
}

}  // namespace

TEST(Lzf, RoundTripsRandomRepetitiveAndLongRangeData) {
  std::mt19937_64 rng(1);
  std::vector<std::vector<std::uint8_t>> inputs;
  inputs.emplace_back();                       // empty
  inputs.push_back({42});                      // one byte
  inputs.emplace_back(100000, 7);              // one long run: maximal back references
  std::vector<std::uint8_t> random(70000);
  for (auto& b : random) b = static_cast<std::uint8_t>(rng());
  inputs.push_back(random);                    // incompressible: literal runs only
  std::vector<std::uint8_t> mixed;
  for (int i = 0; i < 30000; ++i) {            // repeats at distances near the 8 KiB window limit
    mixed.push_back(static_cast<std::uint8_t>(i % 8190 < 40 ? rng() : (i * 31) % 251));
  }
  inputs.push_back(mixed);
  for (const auto& in : inputs) {
    const auto packed = lzf_compress(in);
    auto back = lzf_decompress(packed, in.size());
    ASSERT_TRUE(back) << back.error().message;
    EXPECT_EQ(*back, in);
  }
  EXPECT_LT(lzf_compress(inputs[2]).size(), 2000u);
}

TEST(Lzf, MalformedInputIsAnErrorNotACrash) {
  const std::vector<std::uint8_t> literal_past_end{10, 1, 2};
  EXPECT_FALSE(lzf_decompress(literal_past_end, 11));
  const std::vector<std::uint8_t> reference_before_start{0x20, 0x05};
  EXPECT_FALSE(lzf_decompress(reference_before_start, 3));
  const auto packed = lzf_compress(std::vector<std::uint8_t>(50, 1));
  EXPECT_FALSE(lzf_decompress(packed, 49));  // declared size too small
  EXPECT_FALSE(lzf_decompress(packed, 51));  // or too large
}

TEST(PointCloudIo, ReadsPclsBinaryCompressedKinectCloud) {
  auto r = read_point_cloud(data("milk_color.pcd"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->format, "pcd/binary_compressed");
  EXPECT_EQ(r->points_in_file, 13704u);
  EXPECT_EQ(r->cloud.size() + r->dropped_non_finite, 13704u);
  ASSERT_TRUE(r->cloud.has_colors());
  // A Kinect looks at the carton from about a metre: depth (z) positive and within the sensor's range.
  double zmin = 1e9, zmax = -1e9;
  for (const auto& p : r->cloud.points) {
    zmin = std::min(zmin, p.z());
    zmax = std::max(zmax, p.z());
  }
  EXPECT_GT(zmin, 0.3);
  EXPECT_LT(zmax, 3.0);
  // Written back uncompressed by us, the same points and colours come out.
  test::TempDir dir;
  ASSERT_TRUE(write_pcd(dir / "milk.pcd", r->cloud, PcdEncoding::binary));
  auto again = read_point_cloud(dir / "milk.pcd");
  ASSERT_TRUE(again);
  ASSERT_EQ(again->cloud.size(), r->cloud.size());
  for (std::size_t i = 0; i < r->cloud.size(); i += 97) {
    EXPECT_EQ(again->cloud.points[i], r->cloud.points[i]);
    EXPECT_EQ(again->cloud.colors[i], r->cloud.colors[i]);
  }
}

TEST(PointCloudIo, ReadsAsciiPcdWithNormalsAndExtraFields) {
  auto r = read_point_cloud(data("bun0.pcd"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->cloud.size(), 397u);
  ASSERT_TRUE(r->cloud.has_normals());
  ASSERT_EQ(r->cloud.scalars.count("curvature"), 1u);
  EXPECT_NEAR(r->cloud.points[0].x(), 0.0054215998, 1e-9);
  EXPECT_NEAR(r->cloud.normals[0].z(), -0.87609947f, 1e-6f);
  EXPECT_NEAR(r->cloud.scalars.at("curvature")[1], 0.0056861709f, 1e-8f);
}

TEST(PointCloudIo, EveryPcdEncodingWeWriteReadsBack) {
  const auto cloud = sample_cloud(3000);
  test::TempDir dir;
  for (auto enc : {PcdEncoding::ascii, PcdEncoding::binary, PcdEncoding::binary_compressed}) {
    ASSERT_TRUE(write_pcd(dir / "c.pcd", cloud, enc));
    auto r = read_point_cloud(dir / "c.pcd");
    ASSERT_TRUE(r) << r.error().message;
    ASSERT_EQ(r->cloud.size(), cloud.size());
    for (std::size_t i = 0; i < cloud.size(); i += 37) {
      EXPECT_NEAR(r->cloud.points[i].x(), cloud.points[i].x(), 1e-5);
      EXPECT_EQ(r->cloud.colors[i], cloud.colors[i]);
      EXPECT_FLOAT_EQ(r->cloud.intensity[i], cloud.intensity[i]);
      EXPECT_FLOAT_EQ(r->cloud.scalars.at("deviation")[i], cloud.scalars.at("deviation")[i]);
    }
  }
}

TEST(PointCloudIo, ReadsGeoreferencedColumnsWithAHeaderInDoublePrecision) {
  auto r = read_point_cloud(data("jfm_test_rockmass_xyzrgb.txt"));
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->cloud.size(), 1133u);
  ASSERT_TRUE(r->cloud.has_colors());
  EXPECT_DOUBLE_EQ(r->cloud.points[0].x(), 662611.47000027);
  EXPECT_DOUBLE_EQ(r->cloud.points[0].y(), 5103325.66000366);
  EXPECT_EQ(r->cloud.colors[1], (Rgb{76, 75, 72}));
}

TEST(PointCloudIo, PtsWithACountLineAndIntensityColumns) {
  test::TempDir dir;
  test::write_text(dir / "scan.pts", "3\n1.0 2.0 3.0 -200 10 20 30\n4 5 6 100 40 50 60\n7 8 9 0 70 80 90\n");
  auto r = read_point_cloud(dir / "scan.pts");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->cloud.size(), 3u);
  EXPECT_FLOAT_EQ(r->cloud.intensity[0], -200.0f);
  EXPECT_EQ(r->cloud.colors[2], (Rgb{70, 80, 90}));
  // CloudCompare's "//X,Y,Z,..." header names the columns.
  test::write_text(dir / "cc.txt", "//X,Y,Z,Intensity\n1,2,3,0.5\n4,5,6,0.25\n");
  r = read_point_cloud(dir / "cc.txt");
  ASSERT_TRUE(r);
  EXPECT_FLOAT_EQ(r->cloud.intensity[1], 0.25f);
}

TEST(PointCloudIo, NonFinitePointsAreDroppedAndCountedInEveryFormat) {
  test::TempDir dir;
  test::write_text(dir / "a.xyz", "1 2 3\nnan 0 0\n4 5 6\n1 inf 2\n");
  auto r = read_point_cloud(dir / "a.xyz");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->cloud.size(), 2u);
  EXPECT_EQ(r->dropped_non_finite, 2u);
  EXPECT_EQ(r->file_index, (std::vector<std::uint32_t>{0, 2}));
  test::write_text(dir / "a.pcd", "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 3\nHEIGHT 1\n"
                                  "POINTS 3\nDATA ascii\n1 2 3 0.5\nnan nan nan 0\n4 5 6 0.7\n");
  r = read_point_cloud(dir / "a.pcd");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->cloud.size(), 2u);
  EXPECT_EQ(r->dropped_non_finite, 1u);
  EXPECT_FLOAT_EQ(r->cloud.intensity[1], 0.7f);
  PointCloud c = sample_cloud(10);
  c.points[3].y() = std::numeric_limits<double>::quiet_NaN();
  ASSERT_TRUE(write_ply(dir / "a.ply", c));
  r = read_point_cloud(dir / "a.ply");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->cloud.size(), 9u);
  EXPECT_EQ(r->dropped_non_finite, 1u);
  EXPECT_EQ(r->cloud.scalars.at("deviation").size(), 9u);
  EXPECT_FLOAT_EQ(r->cloud.scalars.at("deviation")[3], c.scalars.at("deviation")[4]);
}

TEST(PointCloudIo, BinaryPcdWrittenByHandIsReadWithItsFieldTypes) {
  // x y z as float, an 8-bit label, a padding byte field "_" and a double field.
  std::string body;
  auto put = [&](const auto& v) { body.append(reinterpret_cast<const char*>(&v), sizeof(v)); };
  for (int i = 0; i < 4; ++i) {
    put(static_cast<float>(i));
    put(static_cast<float>(2 * i));
    put(static_cast<float>(-i));
    put(static_cast<std::uint8_t>(i + 10));
    put(static_cast<std::uint8_t>(0));
    put(static_cast<double>(i) * 0.5);
  }
  test::TempDir dir;
  write_bytes(dir / "b.pcd", "VERSION 0.7\nFIELDS x y z label _ t\nSIZE 4 4 4 1 1 8\nTYPE F F F U U F\nCOUNT 1 1 1 1 1 1\nWIDTH 4\nHEIGHT 1\n"
                             "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n" + body);
  auto r = read_point_cloud(dir / "b.pcd");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->cloud.size(), 4u);
  EXPECT_DOUBLE_EQ(r->cloud.points[3].y(), 6.0);
  EXPECT_FLOAT_EQ(r->cloud.scalars.at("label")[2], 12.0f);
  EXPECT_FLOAT_EQ(r->cloud.scalars.at("t")[3], 1.5f);
  EXPECT_EQ(r->cloud.scalars.count("_"), 0u);
  // Truncated data is an error naming the file.
  write_bytes(dir / "short.pcd", "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA binary\n" +
                                     body.substr(0, 20));
  auto s = read_point_cloud(dir / "short.pcd");
  ASSERT_FALSE(s);
  EXPECT_NE(s.error().message.find("short.pcd"), std::string::npos);
}

TEST(PointCloudIo, BadInputNamesTheFileAndWhatIsWrong) {
  test::TempDir dir;
  auto missing = read_point_cloud(dir / "none.ply");
  ASSERT_FALSE(missing);
  EXPECT_EQ(missing.error().code, Errc::not_found);
  test::write_text(dir / "cloud.fls", "x");  // Faro's own format: not read
  auto las = read_point_cloud(dir / "cloud.fls");
  ASSERT_FALSE(las);
  EXPECT_EQ(las.error().code, Errc::invalid_argument);
  EXPECT_NE(las.error().message.find("supported: .ply, .pcd, .las, .laz, .e57"), std::string::npos) << las.error().message;
  test::write_text(dir / "bad.xyz", "1 2 3\n4 five 6\n");
  auto bad = read_point_cloud(dir / "bad.xyz");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("bad.xyz:2"), std::string::npos) << bad.error().message;
  test::write_text(dir / "nofields.pcd", "VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n");
  auto nf = read_point_cloud(dir / "nofields.pcd");
  ASSERT_FALSE(nf);
  EXPECT_NE(nf.error().message.find("x, y and z"), std::string::npos);
}

// A header whose count lies must not size an allocation (issue 19: 999,999,999 points aborted tunnel and
// traces under an 8 GB address-space limit): every encoding is refused before anything is allocated.
// A packed colour narrower than four bytes (found by tests/fuzz: its four bytes were read past the data):
// refused, naming the field; SIZE 4 reads as before.
TEST(PointCloudIo, APcdColourFieldOfOtherThanFourBytesIsRefusedNamingIt) {
  test::TempDir dir;
  for (const int size : {1, 2, 4}) {
    std::string pcd = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 " + std::to_string(size) +
                      "\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA binary\n";
    const float xyz[3] = {1, 2, 3};
    pcd.append(reinterpret_cast<const char*>(xyz), sizeof xyz);
    const std::uint32_t rgb = 0x00ff8010;
    pcd.append(reinterpret_cast<const char*>(&rgb), static_cast<std::size_t>(size));
    const auto file = dir / ("rgb" + std::to_string(size) + ".pcd");
    test::write_text(file, pcd);
    auto r = read_point_cloud(file);
    if (size == 4) {
      ASSERT_TRUE(r) << r.error().message;
      ASSERT_EQ(r->cloud.colors.size(), 1u);
      EXPECT_EQ(r->cloud.colors[0][0], 0xff);
      EXPECT_EQ(r->cloud.colors[0][1], 0x80);
      EXPECT_EQ(r->cloud.colors[0][2], 0x10);
    } else {
      ASSERT_FALSE(r) << size;
      EXPECT_NE(r.error().message.find("field 'rgb' has SIZE " + std::to_string(size)), std::string::npos) << r.error().message;
    }
  }
}

TEST(PointCloudIo, APcdHeaderThatClaimsMorePointsThanItsDataCanHoldIsRefusedBeforeAllocating) {
  test::TempDir dir;
  for (const std::string encoding : {"ascii", "binary", "binary_compressed"}) {
    std::string pcd = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 999999999\nHEIGHT 1\n"
                      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 999999999\nDATA " + encoding + "\n";
    pcd += encoding == "ascii" ? "1 2 3\n4 5 6\n" : std::string(24, '\0');
    const auto file = dir / ("lying-" + encoding + ".pcd");
    test::write_text(file, pcd);
    auto r = read_point_cloud(file);
    ASSERT_FALSE(r) << encoding;
    EXPECT_NE(r.error().message.find("declares 999999999 points"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(file.string()), std::string::npos) << "names the file";
    // The CLI under a 2 GB address-space limit: exit 2 with the message, not an abort. (Not under
    // AddressSanitizer, whose shadow memory alone needs more address space than that.)
#if defined(__SANITIZE_ADDRESS__)
    continue;
#endif
    auto cli = test::run("ulimit -v 2000000; " + test::cli_path().string() + " traces " + file.string() + " --out " + (dir / "out").string());
    EXPECT_EQ(cli.exit_code, 2) << encoding << "\n" << cli.err;
    EXPECT_NE(cli.err.find("declares 999999999 points"), std::string::npos) << cli.err;
  }
}
