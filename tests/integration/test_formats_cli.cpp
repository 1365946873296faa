// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan convert, inspect and the LAS/E57 inputs and outputs of tunnel as a user runs them: a small
// simulated tunnel scan converted to LAS and E57, tunnel reading the LAS and writing --format las,
// conversions between every format, sets on E57 and LAS, libE57Format's bad files refused with exit 2,
// and headers whose counts lie refused under a memory limit.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <map>
#include <sstream>
#include <vector>

#include <fmt/format.h>

#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "test_support.hpp"

namespace lithoscan {
namespace {

std::string cli() { return test::cli_path().string(); }
using test::quote;

TEST(FormatsCli, ConvertGoesThroughEveryFormatAndKeepsThePoints) {
  test::TempDir dir;
  const std::vector<std::string> chain = {"a.ply", "b.e57", "c.pcd", "d.xyz", "e.las"};
  std::filesystem::path from = test::data_file("simple.las");
  for (const auto& name : chain) {
    const auto r = test::run(cli() + " convert " + quote(from) + " " + quote(dir / name));
    ASSERT_EQ(r.exit_code, 0) << name << ": " << r.err;
    EXPECT_NE(r.out.find("1065 points"), std::string::npos) << r.out;
    from = dir / name;
  }
  auto first = formats::read_point_cloud(test::data_file("simple.las"));
  auto last = formats::read_point_cloud(dir / "e.las");
  ASSERT_TRUE(first && last);
  ASSERT_EQ(last->cloud.size(), first->cloud.size());
  for (std::size_t k = 0; k < first->cloud.size(); ++k) {
    // PCD holds float coordinates: 638982.55 m as a float is within 0.04 m.
    EXPECT_LE((last->cloud.points[k] - first->cloud.points[k]).cwiseAbs().maxCoeff(), 0.04) << k;
    EXPECT_EQ(last->cloud.colors[k], first->cloud.colors[k]) << k;
  }
}

TEST(FormatsCli, LasToLasKeepsTheRecordsExactly) {
  test::TempDir dir;
  const auto r = test::run(cli() + " convert " + quote(test::data_file("extrabytes.las")) + " " + quote(dir / "x.las"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto a = formats::read_las_file(test::data_file("extrabytes.las"));
  auto b = formats::read_las_file(dir / "x.las");
  ASSERT_TRUE(a && b);
  EXPECT_EQ(a->points.x, b->points.x);
  EXPECT_EQ(a->points.gps_time, b->points.gps_time);
  EXPECT_EQ(a->points.extra, b->points.extra);
}

TEST(FormatsCli, InspectPrintsFormatCountsScansAndAttributes) {
  auto r = test::run(cli() + " inspect " + quote(test::data_file("simple.las")));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("LAS 1.2, point format 3"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("1065 points"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("gps_time"), std::string::npos) << r.out;
  // test1_4.las's GPS times (~8.3e7 s, 10 us apart) with their microseconds, as the records hold them.
  r = test::run(cli() + " inspect " + quote(test::data_file("test1_4.las")));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto las = formats::read_las_file(test::data_file("test1_4.las"));
  ASSERT_TRUE(las);
  const auto [t0, t1] = std::minmax_element(las->points.gps_time.begin(), las->points.gps_time.end());
  EXPECT_NE(r.out.find(fmt::format("gps_time [{:.6f}, {:.6f}]", *t0, *t1)), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("gps_time_lo"), std::string::npos) << r.out;
  r = test::run(cli() + " inspect " + quote(test::data_file("ColouredCubeFloat.e57")));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("1 scans"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("7680 records"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("pose"), std::string::npos) << r.out;
}

TEST(FormatsCli, BadE57FilesExitTwoNamingTheFileAndTheFault) {
  for (const auto& [file, says] : std::vector<std::pair<std::string, std::string>>{
           {"bad-crc.e57", "CRC-32C"}, {"empty.e57", "no scans"}, {"ZeroPoints.e57", "no points"}, {"InvalidCVHeader.e57", "invalid compressed vector header"}}) {
    test::TempDir dir;
    const auto r = test::run(cli() + " convert " + quote(test::data_file(file)) + " " + quote(dir / "out.ply"));
    EXPECT_EQ(r.exit_code, 2) << file << ": " << r.err;
    EXPECT_NE(r.err.find(file), std::string::npos) << r.err;
    EXPECT_NE(r.err.find(says), std::string::npos) << r.err;
    EXPECT_FALSE(std::filesystem::exists(dir / "out.ply"));
  }
}

TEST(FormatsCli, TunnelReadsLasAndWritesTheDeviationAsLasExtraBytes) {
  test::TempDir dir;
  auto r = test::run(cli() + " scan --profile " + quote(test::source_dir() / "config/sim-tunnel.yaml") + " --h-step 1.2 --v-step 1.2 --quiet --out " +
                     quote(dir / "scan"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = test::run(cli() + " convert " + quote(dir / "scan/scan.ply") + " " + quote(dir / "scan.las"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = test::run(cli() + " tunnel " + quote(dir / "scan.las") + " --design " + quote(dir / "scan/design.yaml") +
                " --no-mesh --quiet --format las --out " + quote(dir / "out"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto ply = formats::read_ply(dir / "out/deviation.ply");
  auto las = formats::read_las(dir / "out/deviation.las");
  ASSERT_TRUE(ply && las) << (las ? "" : las.error().message);
  ASSERT_EQ(las->cloud.size(), ply->vertices.size());
  EXPECT_EQ(las->cloud.scalars.at("deviation"), ply->vertices.scalars.at("deviation"));
  for (std::size_t k = 0; k < las->cloud.size(); k += 101) {
    EXPECT_LE((las->cloud.points[k] - ply->vertices.points[k]).cwiseAbs().maxCoeff(), 0.5e-4 + 1e-6);
  }
  r = test::run(cli() + " tunnel " + quote(dir / "scan.las") + " --design " + quote(dir / "scan/design.yaml") + " --format dxf --out " +
                quote(dir / "out2"));
  EXPECT_EQ(r.exit_code, 2);
}

// lithoscan sets on a real rock face (the JFM test patch) as PLY, E57 and LAS: the E57 (double
// coordinates) finds the PLY's sets exactly; the LAS (0.1 mm integer coordinates) the same sets within
// half a degree.
TEST(FormatsCli, SetsReadsE57AndLasAsItReadsPly) {
  test::TempDir dir;
  const auto rock = test::data_file("jfm_test_rockmass_xyzrgb.txt");
  std::map<std::string, std::vector<std::vector<double>>> sets;
  for (const char* name : {"rock.ply", "rock.e57", "rock.las"}) {
    auto r = test::run(cli() + " convert " + quote(rock) + " " + quote(dir / name));
    ASSERT_EQ(r.exit_code, 0) << name << ": " << r.err;
    const auto out = dir / (std::string(name) + ".sets");
    r = test::run(cli() + " sets " + quote(dir / name) + " --out " + quote(out) + " --quiet");
    ASSERT_EQ(r.exit_code, 0) << name << ": " << r.err;
    std::istringstream csv(test::read_text(out / "sets.csv"));
    std::string line;
    std::getline(csv, line);  // the header
    while (std::getline(csv, line)) {
      std::vector<double> row;
      std::istringstream cells(line);
      for (std::string cell; std::getline(cells, cell, ',');) row.push_back(std::stod(cell));
      sets[name].push_back(row);
    }
  }
  ASSERT_GE(sets["rock.ply"].size(), 2u);
  EXPECT_EQ(sets["rock.e57"], sets["rock.ply"]);
  ASSERT_EQ(sets["rock.las"].size(), sets["rock.ply"].size());
  for (std::size_t i = 0; i < sets["rock.ply"].size(); ++i) {
    EXPECT_NEAR(sets["rock.las"][i][1], sets["rock.ply"][i][1], 0.5) << "dip of set " << i + 1;
    EXPECT_NEAR(sets["rock.las"][i][2], sets["rock.ply"][i][2], 0.5) << "dip direction of set " << i + 1;
  }
}

// Headers whose counts lie (issue 22, bad input): convert exits 2 naming the file under a 2 GB
// address-space limit, never allocating what the header claims (a LAS of 4.3e9 points, a LAZ of 4e9
// points in one chunk, an E57 whose recordCount is a billion times its points).
TEST(FormatsCli, LyingCountsExitTwoUnderATwoGigabyteAddressSpaceLimit) {
  test::TempDir dir;
  auto put32 = [](std::string& bytes, std::size_t off, std::uint32_t v) { std::memcpy(bytes.data() + off, &v, 4); };
  std::string las = test::read_text(test::data_file("simple.las"));
  put32(las, 107, 0xFFFFFFFFU);
  test::write_text(dir / "lying.las", las);
  std::string laz = test::read_text(test::data_file("simple.laz"));
  const auto vlr = laz.find("laszip encoded");
  ASSERT_NE(vlr, std::string::npos);
  put32(laz, vlr - 2 + 54 + 12, 4000000000U);  // the LASzip VLR's chunk size
  put32(laz, 107, 4000000000U);
  test::write_text(dir / "lying.laz", laz);
  PointCloud c;
  c.points = {{1, 0, 0}, {0, 2, 0}};
  ASSERT_TRUE(formats::write_e57(dir / "a.e57", c));
  std::string e57 = test::read_text(dir / "a.e57");
  const auto at = e57.find("recordCount=\"2\"");
  ASSERT_NE(at, std::string::npos);
  // Grown by 9 bytes inside the XML's last page (its padding before the CRC shrinks by as much): the
  // header's xmlLogicalLength and both pages' CRCs set again, so only the count is wrong.
  const std::size_t page = at / 1024;
  const auto end = e57.find("</e57Root>", at);
  ASSERT_NE(end, std::string::npos);
  ASSERT_LE(end + 10 + 9, page * 1024 + 1020) << "the XML's tail is in the count's page, with room";
  e57.replace(at, 15, "recordCount=\"2000000000\"");
  e57.erase(page * 1024 + 1020 - 9, 9);
  std::uint64_t xml_length = 0;
  std::memcpy(&xml_length, e57.data() + 32, 8);
  xml_length += 9;
  std::memcpy(e57.data() + 32, &xml_length, 8);
  for (const std::size_t p : {std::size_t{0}, page}) {
    const std::uint32_t crc = formats::crc32c(reinterpret_cast<const std::uint8_t*>(e57.data() + p * 1024), 1020);
    for (int i = 0; i < 4; ++i) e57[p * 1024 + 1020 + static_cast<std::size_t>(i)] = static_cast<char>(crc >> (24 - 8 * i));
  }
  test::write_text(dir / "lying.e57", e57);
  const std::pair<const char*, const char*> cases[] = {
      {"lying.las", "declares 4294967295 points"}, {"lying.laz", "claims 4000000000 points"}, {"lying.e57", "a wrong recordCount"}};
  for (const auto& [name, why] : cases) {
    const auto r = test::run("ulimit -v 2000000; " + cli() + " convert " + quote(dir / name) + " " + quote(dir / (std::string(name) + ".ply")));
    EXPECT_EQ(r.exit_code, 2) << name << ": " << r.err;
    EXPECT_NE(r.err.find(name), std::string::npos) << r.err;
    EXPECT_NE(r.err.find(why), std::string::npos) << r.err;
  }
}

}  // namespace
}  // namespace lithoscan
