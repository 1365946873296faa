// SPDX-License-Identifier: GPL-3.0-or-later
// The `stitch` step during a tile scan (issue 21): a simulated 3 x 2 mosaic of 128 x 128 x 16 tiles with
// a stage error, `processing: [stitch, reconstruct]`, through `lithoscan acquire` and lithoscand: the
// refined positions within 1 pixel of truth.json's true ones (the nominal ones are not), fused.ome.zarr
// read back by python3-zarr equal to fused.ome.tif, the pore model of the fused mosaic in
// results/reconstruct/, `lithoscan process` on the stored run giving the same positions.csv, and a
// one-stack step on a tile scan refused with exit 2 before anything moves.
#include <cmath>
#include <map>
#include <sstream>

#include "daemon_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

// The daemon's test profile with an xy stage and a stage error of several pixels.
fs::path stitch_profile(const fs::path& dir) {
  const std::string text = test::with_stage(test::sim_profile(), "range_x_um: [-400, 400], range_y_um: [-400, 400], random_error_um: 6, repeatability_um: 0.3");
  const auto file = dir / "stage-profile.yaml";
  test::write_text(file, text);
  return file;
}

// 3 x 2 tiles of 128 x 128 x 16 at zoom 4 (194 um fields, 1.52 um pixels), 30 % overlap.
const char* kPlanHead =
    "kind: zstack\n"
    "settings: {format: 128, zoom: 4, channels: [fluorescence]}\n"
    "zstack: {start_um: 20, step_um: 1, slices: 16}\n"
    "tiles: {grid: [3, 2], overlap: 0.3}\n"
    "time_scale: 0\n";

std::string acquire(const fs::path& profile, const fs::path& plan, const fs::path& out, int* rc) {
  auto r = test::run(test::cli_path().string() + " acquire --quiet --profile " + profile.string() + " --plan " + plan.string() + " --out " +
                     out.string());
  *rc = r.exit_code;
  return r.out + r.err;
}

std::map<std::string, std::array<double, 3>> read_positions(const fs::path& file) {
  std::map<std::string, std::array<double, 3>> out;
  std::istringstream in(test::read_text(file));
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "file,x_um,y_um,z_um");
  while (std::getline(in, line)) {
    std::array<double, 3> p{};
    const auto c = line.find(',');
    EXPECT_EQ(std::sscanf(line.c_str() + c + 1, "%lf,%lf,%lf", &p[0], &p[1], &p[2]), 3) << line;
    out[line.substr(0, c)] = p;
  }
  return out;
}

// Refined positions (relative to tile 0) against the true ones of truth.json (relative to tile 0):
// every tile within 1 pixel; returns the largest error of the nominal positions, in pixels.
double check_against_truth(const fs::path& run) {
  const auto refined = read_positions(run / "results/stitch/positions.csv");
  const auto truth = json::parse(test::read_text(run / "truth.json"));
  const auto report = json::parse(test::read_text(run / "results/stitch/report.json"));
  const double px = report["voxel_um"][0].get<double>();
  EXPECT_EQ(refined.size(), 6u);
  EXPECT_EQ(truth["tiles"].size(), 6u);
  std::map<std::string, json> by_file;
  for (const auto& t : truth["tiles"]) by_file[t["file"].get<std::string>()] = t;
  const auto& t0 = by_file.at("tiles/t000_tile000.ome.tif");
  const auto& r0 = refined.at("tiles/t000_tile000.ome.tif");
  double nominal_worst = 0;
  for (const auto& [file, r] : refined) {
    const auto& t = by_file.at(file);
    for (int a = 0; a < 2; ++a) {
      const double want = t["true_um"][a].get<double>() - t0["true_um"][a].get<double>();
      const double got = r[static_cast<std::size_t>(a)] - r0[static_cast<std::size_t>(a)];
      const double nominal = t["nominal_um"][a].get<double>() - t0["nominal_um"][a].get<double>();
      EXPECT_LE(std::fabs(got - want) / px, 1.0) << file << " axis " << a << ": refined " << got << " true " << want << " um";
      nominal_worst = std::max(nominal_worst, std::fabs(nominal - want) / px);
    }
  }
  return nominal_worst;
}

void check_outputs(const fs::path& run) {
  for (const char* f : {"positions.csv", "report.json", "fused.ome.tif", "fused.ome.zarr/.zattrs"}) {
    EXPECT_TRUE(fs::exists(run / "results/stitch" / f)) << f;
  }
  const auto report = json::parse(test::read_text(run / "results/stitch/report.json"));
  EXPECT_EQ(report["tiles"].size(), 6u);
  EXPECT_GE(report["links"].size(), 7u);  // 3 x 2 grid: 7 neighbour pairs
  for (const auto& l : report["links"]) EXPECT_TRUE(l.contains("correlation") && l.contains("residual_px")) << l;
  // The mosaic, larger than a tile, as one model.
  auto fused = formats::probe_tiff(run / "results/stitch/fused.ome.tif");
  ASSERT_TRUE(fused) << fused.error().message;
  EXPECT_GT(fused->width, 300u);
  EXPECT_GT(fused->height, 200u);
  EXPECT_TRUE(fs::exists(run / "results/reconstruct/mesh.ply"));
  const auto rec = json::parse(test::read_text(run / "results/reconstruct/report.json"));
  EXPECT_EQ(rec.dump().find("stack.ome.tif"), std::string::npos);  // (not a stack of the run: the mosaic)
  // fused.ome.zarr by python3-zarr, equal to fused.ome.tif (tifffile).
  auto py = test::run("/usr/bin/python3 " + (test::source_dir() / "tests/integration/stitch_zarr_check.py").string() + " " +
                      (run / "results/stitch").string());
  if (py.exit_code == 77) GTEST_SKIP() << py.out;
  EXPECT_EQ(py.exit_code, 0) << py.out << py.err;
}

}  // namespace

TEST(StitchStep, AcquireStitchesAsTilesArriveAndReconstructsTheMosaicAndProcessGivesTheSamePositions) {
  test::TempDir dir;
  const auto profile = stitch_profile(dir.path());
  test::write_text(dir / "plan.yaml", std::string(kPlanHead) + "output: [ome-tiff, ome-zarr]\n"
                                      "processing: [{stitch: {max_shift: 15}}, {reconstruct: {no_holefill: true, no_subdivide: true, no_optimize: true}}]\n");
  int rc = 0;
  const auto out = acquire(profile, dir / "plan.yaml", dir / "run", &rc);
  ASSERT_EQ(rc, 0) << out;
  const double nominal_worst = check_against_truth(dir / "run");
  EXPECT_GT(nominal_worst, 1.5);  // the stage error is several pixels: the test sees a refinement
  check_outputs(dir / "run");

  // The stored run processed again: the same positions.
  const std::string live = test::read_text(dir / "run/results/stitch/positions.csv");
  fs::remove_all(dir / "run/results");
  auto p = test::run(test::cli_path().string() + " process --quiet " + (dir / "run").string());
  ASSERT_EQ(p.exit_code, 0) << p.out << p.err;
  EXPECT_EQ(test::read_text(dir / "run/results/stitch/positions.csv"), live);
  EXPECT_TRUE(fs::exists(dir / "run/results/reconstruct/mesh.ply"));
}

TEST(StitchStep, OneStackStepsOnATileScanAreRefusedWithExit2BeforeAnythingMoves) {
  test::TempDir dir;
  const auto profile = stitch_profile(dir.path());
  struct Case {
    std::string tail, message;
  } cases[] = {
      {"processing: [reconstruct]\n", "processing 'reconstruct' works on one stack, not on the tiles of a tile scan: put 'stitch' before it"},
      {"processing: [summary, stitch]\n", "processing 'summary' works on one stack"},
      {"output: [ome-tiff, ome-zarr]\n", "ome-zarr of a tile scan is its fused mosaic"},
      {"processing: [{stitch: {max_shift: -1}}]\n", "max-shift"},
  };
  for (const auto& c : cases) {
    test::write_text(dir / "plan.yaml", kPlanHead + c.tail);
    int rc = 0;
    const auto out = acquire(profile, dir / "plan.yaml", dir / "run", &rc);
    EXPECT_EQ(rc, 2) << c.tail << out;
    EXPECT_NE(out.find(c.message), std::string::npos) << c.tail << out;
    EXPECT_FALSE(fs::exists(dir / "run")) << c.tail;
  }
}

TEST(StitchStep, TheDaemonStitchesATileScanAndRefusesAOneStackStep) {
  test::TempDir dir;
  const auto profile = stitch_profile(dir.path());
  test::Daemon daemon(dir / "storage", profile);
  ASSERT_TRUE(daemon.start()) << daemon.log();
  auto c = daemon.client();
  json plan = test::plan_json(16, 128, {"fluorescence"}, {}, 0.0);
  plan["settings"]["zoom"] = 4.0;
  plan["settings"].erase("objective");  // (the CLI test's: the default objective's field)
  plan["zstack"]["start_um"] = 20;
  plan["tiles"] = {{"grid", {3, 2}}, {"overlap", 0.3}};
  plan["processing"] = json::array({"summary"});
  int status = 0;
  auto refused = test::post_json(c, "/api/v1/runs", plan.dump(), &status);
  EXPECT_EQ(status, 400) << refused;
  EXPECT_NE(refused.dump().find("works on one stack"), std::string::npos) << refused;

  plan["processing"] = json::array({json{{"stitch", {{"max_shift", 15}}}},
                                    json{{"reconstruct", {{"no_holefill", true}, {"no_subdivide", true}, {"no_optimize", true}}}}});
  json answer;
  const auto id = test::submit(c, plan, &answer);
  ASSERT_FALSE(id.empty()) << answer << daemon.log();
  auto run = test::wait_run(c, id, test::is_final);
  ASSERT_EQ(run["state"], "done") << run << daemon.log();
  const auto folder = daemon.storage() / "runs" / id;
  check_against_truth(folder);
  check_outputs(folder);
}
