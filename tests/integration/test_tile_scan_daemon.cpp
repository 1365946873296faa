// SPDX-License-Identifier: GPL-3.0-or-later
// Tile scans through lithoscand and the CLI: a daemon killed with SIGKILL mid-mosaic resumes at the
// next slice of the tile it was in (every tile's stack complete, every slice once in the stacks, the
// journal and the event stream), and `lithoscan acquire` refuses a mosaic that leaves the stage travel
// with exit 2 before anything moves.
#include <set>

#include "daemon_support.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

using namespace lithoscan;
using nlohmann::json;

namespace {

// The daemon's test profile with an xy stage (travel +-400 um) and a small random stage error.
std::filesystem::path write_stage_profile(const std::filesystem::path& dir) {
  const std::string text = test::with_stage(test::sim_profile(), "range_x_um: [-400, 400], range_y_um: [-400, 400], random_error_um: 5, repeatability_um: 0.3");
  const auto file = dir / "stage-profile.yaml";
  test::write_text(file, text);
  return file;
}

// 2 x 2 tiles of `slices` slices, zoom 4 (194 um fields), 64 px.
json tile_plan(int slices, double time_scale) {
  json plan = test::plan_json(slices, 64, {"fluorescence", "reflection"}, {}, time_scale);
  plan["settings"]["zoom"] = 4.0;
  plan["tiles"] = {{"grid", {2, 2}}, {"overlap", 0.1}, {"order", "snake"}};
  plan.erase("processing");
  return plan;
}

}  // namespace

TEST(TileScanDaemon, KillMinus9MidMosaicThenRestartResumesWithoutRepeatingOrLosingATile) {
  test::TempDir dir;
  const auto profile = write_stage_profile(dir.path());
  const int slices = 12, tiles = 4, total = slices * tiles;
  std::string id;
  {
    test::Daemon daemon(dir / "storage", profile);
    ASSERT_TRUE(daemon.start()) << daemon.log();
    auto c = daemon.client();
    // 64 lines at 400 Hz x time_scale 0.25 = 40 ms a slice: the kill lands in tile 1 or 2.
    json answer;
    id = test::submit(c, tile_plan(slices, 0.25), &answer);
    ASSERT_FALSE(id.empty()) << answer << daemon.log();
    auto r = test::wait_run(c, id, [](const json& x) { return x["slices_stored"].get<int>() >= 17; });
    ASSERT_LT(r["slices_stored"].get<int>(), total) << r;
    EXPECT_EQ(r["slices_planned"], total);
    daemon.kill9();
  }
  test::Daemon again(dir / "storage", profile);
  ASSERT_TRUE(again.start()) << again.log();
  auto c = again.client();
  auto run = test::wait_run(c, id, test::is_final);
  ASSERT_EQ(run["state"], "done") << run << again.log();
  EXPECT_EQ(run["slices_stored"], total);
  EXPECT_EQ(run["resumes"], 1);
  const int first = run["counters"]["first_slice"].get<int>();
  EXPECT_GT(first, 0);  // it did not start over

  const auto folder = again.storage() / "runs" / id;
  for (int t = 0; t < tiles; ++t) {
    const auto file = folder / fmt::format("tiles/t000_tile{:03}.ome.tif", t);
    auto info = formats::probe_tiff(file);
    ASSERT_TRUE(info) << file;
    ASSERT_TRUE(info->ome);
    EXPECT_EQ(static_cast<int>(info->slices), slices) << t;
    std::vector<double> z;
    for (const auto& p : info->ome->planes) {
      EXPECT_TRUE(p.position_x_um && p.position_y_um);
      if (p.the_c == 0) z.push_back(p.position_z_um);
    }
    ASSERT_EQ(static_cast<int>(z.size()), slices) << t;
    for (int k = 0; k < slices; ++k) EXPECT_DOUBLE_EQ(z[static_cast<std::size_t>(k)], k * 1.0) << t << " " << k;
  }
  // The journal and the event stream: every slice of the mosaic exactly once across both lives.
  auto journal = test::get_json(c, "/api/v1/runs/" + id + "/journal");
  ASSERT_EQ(static_cast<int>(journal["slices"].size()), total);
  std::set<int> seen;
  for (const auto& r : journal["slices"]) EXPECT_TRUE(seen.insert(r["slice"].get<int>()).second);
  EXPECT_EQ(*seen.rbegin(), total - 1);
  std::multiset<int> events;
  for (const auto& e : test::read_stream(c, id)) {
    if (e.event == "event") events.insert(e.data["doc"]["data"]["slice"].get<int>());
  }
  for (int k = 0; k < total; ++k) EXPECT_EQ(events.count(k), 1u) << k;
  // truth.json: every tile with its true position; the tile the kill cut in two twice (both moves).
  auto truth = json::parse(test::slurp_file(folder / "truth.json"));
  std::multiset<int> stacks;
  for (const auto& t : truth["tiles"]) {
    stacks.insert(t["stack"].get<int>());
    EXPECT_LE(std::abs(t["error_um"][0].get<double>()), 5.0 + 5 * 0.3);
  }
  for (int s = 0; s < tiles; ++s) EXPECT_GE(stacks.count(s), 1u) << s;
  if (first % slices != 0) {
    EXPECT_EQ(stacks.count(first / slices), 2u);
  }
}

TEST(TileScanDaemon, TheCliRefusesAMosaicThatLeavesTheStageTravelBeforeAnythingMoves) {
  test::TempDir dir;
  const auto profile = write_stage_profile(dir.path());
  test::write_text(dir / "plan.yaml", "kind: zstack\nsettings: {format: 64, zoom: 2}\nzstack: {step_um: 1, slices: 2}\n"
                                      "tiles: {grid: [5, 1], overlap: 0.1}\n");
  auto r = test::run(test::cli_path().string() + " acquire --profile " + profile.string() + " --plan " + (dir / "plan.yaml").string() +
                     " --out " + (dir / "run").string());
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find("plan.yaml:4: tiles: tile 0 at"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("x_um limits: -400 to 400 um"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir / "run"));
  // The same plan on a grid that fits runs through the CLI: four tiles stored.
  test::write_text(dir / "plan.yaml", "kind: zstack\nsettings: {format: 64, zoom: 4, channels: [fluorescence]}\n"
                                      "zstack: {step_um: 1, slices: 2}\ntiles: {grid: [2, 2], overlap: 0.1}\ntime_scale: 0\n");
  r = test::run(test::cli_path().string() + " acquire --quiet --profile " + profile.string() + " --plan " + (dir / "plan.yaml").string() +
                " --out " + (dir / "run").string());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  for (int t = 0; t < 4; ++t) EXPECT_TRUE(std::filesystem::exists(dir / fmt::format("run/tiles/t000_tile{:03}.ome.tif", t))) << t;
}
