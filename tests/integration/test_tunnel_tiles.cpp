// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan tunnel by chainage tiles (issue 26): a simulated tunnel split into tiles against the
// untiled run: the same kept points in the same order (deviation.ply byte for byte, deviations to
// 1e-6 m), the same sections.csv, a mesh within one voxel with no non-manifold edges or duplicate faces
// at the seams; several input files; the bad inputs exiting 2.
#include <gtest/gtest.h>

#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/decimate.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return test::cli_path().string(); }
using test::quote;
using test::read_json;

TriangleMesh read_mesh(const std::filesystem::path& file) {
  auto ply = formats::read_ply(file);
  EXPECT_TRUE(ply) << file;
  if (!ply) return {};
  auto m = formats::to_mesh(std::move(*ply));
  EXPECT_TRUE(m) << file;
  return m ? std::move(*m) : TriangleMesh{};
}

// One simulated scan (the shipped profile, coarser steps), its untiled run, shared by the tests.
class TunnelTiles : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    scan_ = dir_->path() / "scan";
    auto r = test::run(cli() + " scan --profile " + quote(test::source_dir() / "config/sim-tunnel.yaml") +
                       " --h-step 0.6 --v-step 0.6 --quiet --out " + quote(scan_));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    r = test::run(cli() + " tunnel " + quote(scan_ / "scan.ply") + " --design " + quote(scan_ / "design.yaml") + " --quiet --out " +
                  quote(untiled()));
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::filesystem::path untiled() { return dir_->path() / "untiled"; }
  static test::CommandResult tiled(const std::string& inputs, const std::filesystem::path& out, const std::string& options) {
    return test::run(cli() + " tunnel " + inputs + " --design " + quote(scan_ / "design.yaml") + " --quiet " + options + " --out " + quote(out));
  }
  static test::TempDir* dir_;
  static std::filesystem::path scan_;
};
test::TempDir* TunnelTiles::dir_ = nullptr;
std::filesystem::path TunnelTiles::scan_;

}  // namespace

TEST_F(TunnelTiles, FiveTilesGiveTheUntiledPointsSectionsAndAMeshWithinOneVoxel) {
  const auto out = dir_->path() / "tiled";
  const auto r = tiled(quote(scan_ / "scan.ply"), out, "--tile-length 8");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto rep = read_json(out / "report.json");
  const auto ref = read_json(untiled() / "report.json");
  ASSERT_GE(rep["tiles"]["count"].get<int>(), 3) << rep["tiles"].dump(2);
  EXPECT_FALSE(std::filesystem::exists(out / ".tiles"));  // the scratch folder is removed

  // The same points kept by the filters: deviation.ply holds them in input order.
  EXPECT_EQ(rep["counts"], ref["counts"]);
  EXPECT_EQ(rep["deviation"], ref["deviation"]);
  EXPECT_EQ(rep["colour_limits_m"], ref["colour_limits_m"]);
  auto a = formats::read_point_cloud(out / "deviation.ply");
  auto b = formats::read_point_cloud(untiled() / "deviation.ply");
  ASSERT_TRUE(a && b);
  ASSERT_EQ(a->cloud.size(), b->cloud.size());
  ASSERT_GT(a->cloud.size(), 100000u);
  const auto& da = a->cloud.scalars.at("deviation");
  const auto& db = b->cloud.scalars.at("deviation");
  std::size_t moved = 0, off = 0;
  for (std::size_t i = 0; i < da.size(); ++i) {
    moved += a->cloud.points[i] == b->cloud.points[i] ? 0 : 1;
    off += std::fabs(static_cast<double>(da[i]) - static_cast<double>(db[i])) <= 1e-6 ? 0 : 1;
  }
  EXPECT_EQ(moved, 0u);
  EXPECT_EQ(off, 0u);
  EXPECT_EQ(test::read_text(out / "deviation.ply"), test::read_text(untiled() / "deviation.ply"));

  // Sections computed once each, from the points of every tile: the same file.
  const auto sa = test::read_text(out / "sections.csv");
  EXPECT_FALSE(sa.empty());
  EXPECT_EQ(sa, test::read_text(untiled() / "sections.csv"));
  EXPECT_EQ(rep["volumes_m3"], ref["volumes_m3"]);

  // The voxel filter (the stage that looks at neighbours) keeps the same samples: the overlap covers it.
  EXPECT_EQ(rep["counts"]["voxel_filter_kept"], ref["counts"]["voxel_filter_kept"]);

  // The mesh: within one voxel of the untiled mesh both ways, no seam defects.
  const auto ma = read_mesh(out / "mesh.ply");
  const auto mb = read_mesh(untiled() / "mesh.ply");
  ASSERT_GT(ma.faces.size(), 10000u);
  const auto h = processing::mesh::hausdorff(ma, mb);
  const double voxel = ref["parameters"]["voxel_m"].get<double>();
  EXPECT_LE(h.symmetric(), voxel) << h.to_json().dump();
  const auto mf = processing::mesh::check_manifold(ma);
  EXPECT_EQ(mf.non_manifold_edges, 0u) << mf.to_json().dump();
  EXPECT_EQ(mf.duplicate_faces, 0u) << mf.to_json().dump();
  EXPECT_EQ(mf.inconsistent_edges, 0u) << mf.to_json().dump();
  // Within a few faces of the untiled count (the seams can only differ in degenerate ties).
  const auto fa = static_cast<double>(ma.faces.size()), fb = static_cast<double>(mb.faces.size());
  EXPECT_LE(std::fabs(fa - fb), 0.001 * fb) << fa << " vs " << fb;
  EXPECT_EQ(rep["map"]["covered_px"], ref["map"]["covered_px"]);
}

TEST_F(TunnelTiles, SeveralInputFilesAreOneCloudInTheirOrder) {
  auto scan = formats::read_point_cloud(scan_ / "scan.ply");
  ASSERT_TRUE(scan);
  PointCloud first, second;
  const std::size_t half = scan->cloud.size() / 2;
  first.points.assign(scan->cloud.points.begin(), scan->cloud.points.begin() + static_cast<std::ptrdiff_t>(half));
  second.points.assign(scan->cloud.points.begin() + static_cast<std::ptrdiff_t>(half), scan->cloud.points.end());
  if (scan->cloud.has_intensity()) {
    first.intensity.assign(scan->cloud.intensity.begin(), scan->cloud.intensity.begin() + static_cast<std::ptrdiff_t>(half));
    second.intensity.assign(scan->cloud.intensity.begin() + static_cast<std::ptrdiff_t>(half), scan->cloud.intensity.end());
  }
  ASSERT_TRUE(formats::write_ply(dir_->path() / "a.ply", first));
  ASSERT_TRUE(formats::write_pcd(dir_->path() / "b.pcd", second, formats::PcdEncoding::binary));
  const auto out = dir_->path() / "two-files";
  const auto r = tiled(quote(dir_->path() / "a.ply") + " " + quote(dir_->path() / "b.pcd"), out, "--max-memory 2G");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(test::read_text(out / "deviation.ply"), test::read_text(untiled() / "deviation.ply"));
  EXPECT_EQ(test::read_text(out / "sections.csv"), test::read_text(untiled() / "sections.csv"));
  const auto rep = read_json(out / "report.json");
  EXPECT_EQ(rep["input"]["points_in_file"].get<std::uint64_t>(), scan->points_in_file);
  EXPECT_EQ(rep["tiles"]["count"].get<int>(), 1);  // the whole scan fits 2 GB
}

// "start: [x, y, z]" of a design's axis.
Eigen::Vector3d axis_point(const std::string& yaml, const std::string& key) {
  const auto at = yaml.find(key + ": [");
  EXPECT_NE(at, std::string::npos) << key;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  if (at == std::string::npos) return p;
  std::sscanf(yaml.c_str() + at + key.size() + 3, "%lf , %lf , %lf", &p.x(), &p.y(), &p.z());
  return p;
}

TEST_F(TunnelTiles, BadInputExitsTwoWithTheReason) {
  // A design that covers only the first 40 % of the scan's design: "does not cover", with where.
  std::string yaml = test::read_text(scan_ / "design.yaml");
  const auto start = axis_point(yaml, "start"), end = axis_point(yaml, "end");
  const Eigen::Vector3d cut = start + 0.4 * (end - start);
  const auto at = yaml.find("end: [");
  yaml.replace(at, yaml.find(']', at) + 1 - at, fmt::format("end: [{:.6f}, {:.6f}, {:.6f}]", cut.x(), cut.y(), cut.z()));
  test::write_text(dir_->path() / "short.yaml", yaml);
  auto r = test::run(cli() + " tunnel " + quote(scan_ / "scan.ply") + " --design " + quote(dir_->path() / "short.yaml") +
                     " --max-memory 2G --quiet --out " + quote(dir_->path() / "short"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find("does not cover the input"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("beyond its end, up to chainage"), std::string::npos) << r.err;
  // --max-memory too small for one tile.
  r = tiled(quote(scan_ / "scan.ply"), dir_->path() / "small", "--max-memory 20M");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find("--max-memory 20 MB: too small for one tile"), std::string::npos) << r.err;
  r = tiled(quote(scan_ / "scan.ply"), dir_->path() / "bad", "--max-memory lots");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("--max-memory lots"), std::string::npos) << r.err;
  r = tiled(quote(scan_ / "scan.ply") + " " + quote(dir_->path() / "missing.ply"), dir_->path() / "missing", "--max-memory 2G");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("missing.ply: no such file"), std::string::npos) << r.err;
  // Several files without a tiled run.
  r = test::run(cli() + " tunnel " + quote(scan_ / "scan.ply") + " " + quote(scan_ / "scan.ply") + " --design " + quote(scan_ / "design.yaml") +
                " --quiet --out " + quote(dir_->path() / "two"));
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("several clouds need --max-memory or --tile-length"), std::string::npos) << r.err;
}

// The stages as separate processes, as a batch's Slurm tasks run them (issue 26): prepare, the tiles in
// any order, merge give the one-process tiled run's files byte for byte; the merge refuses while a
// tile is missing, naming it; a tile beyond the plan and a stage without a tiled run are refused.
TEST_F(TunnelTiles, TheStagesAsSeparateProcessesGiveTheOneProcessRunsFiles) {
  const auto one = dir_->path() / "one-process";
  ASSERT_EQ(tiled(quote(scan_ / "scan.ply"), one, "--tile-length 12").exit_code, 0);
  const auto staged = dir_->path() / "staged";
  auto r = tiled(quote(scan_ / "scan.ply"), staged, "--tile-length 12 --stage prepare --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const int tiles = nlohmann::json::parse(r.out)["tiles"].get<int>();
  ASSERT_GE(tiles, 2);
  for (int k = tiles - 1; k >= 1; --k) {
    r = tiled("", staged, fmt::format("--tile-length 12 --stage tile --tile {}", k));
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  r = tiled("", staged, "--tile-length 12 --stage merge");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("tiles 0"), std::string::npos) << r.err;
  r = tiled("", staged, fmt::format("--tile-length 12 --stage tile --tile {}", tiles));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find(fmt::format("has {} tiles", tiles)), std::string::npos) << r.err;
  ASSERT_EQ(tiled("", staged, "--tile-length 12 --stage tile --tile 0").exit_code, 0);
  r = tiled("", staged, "--tile-length 12 --stage merge");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const char* f : {"deviation.ply", "mesh.ply", "sections.csv", "deviation-map.png"}) {
    EXPECT_EQ(test::read_text(staged / f), test::read_text(one / f)) << f;
  }
  EXPECT_EQ(read_json(staged / "report.json")["tiles"]["count"], tiles);
  EXPECT_FALSE(std::filesystem::exists(staged / ".tiles"));
  r = tiled("", dir_->path() / "nothing", "--stage merge");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--tile-length"), std::string::npos) << r.err;
}
