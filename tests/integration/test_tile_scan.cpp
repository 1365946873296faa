// SPDX-License-Identifier: GPL-3.0-or-later
// Tile scans and time series on the simulated confocal with its xy stage: one OME-TIFF per tile and
// time point with the stage position in every Plane, run.json's nominal positions, truth.json's true
// ones (the stage error model), the refusals before anything moves, and a run stopped mid-mosaic that
// resumes without repeating or losing a tile.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <set>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "sim_profile.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::acquisition;
namespace fs = std::filesystem;

namespace {

// The test profile with an xy stage (travel +-400 um) and the given error model.
std::string stage_profile(const std::string& stage_model, const std::string& faults = "") {
  std::string p = test::sim_profile(faults);
  const std::string devices = "devices:\n";
  p.insert(p.find(devices) + devices.size(), "  - {name: stage, role: xy_stage, backend: sim-confocal, settings: {settle_ms: 1}}\n");
  p += "    stage: {range_x_um: [-400, 400], range_y_um: [-400, 400]" + (stage_model.empty() ? "" : ", " + stage_model) + "}\n";
  return p;
}

Instrument open(const std::string& profile) {
  auto doc = parse_config(profile, "test-profile");
  EXPECT_TRUE(doc) << doc.error().message;
  auto inst = open_instrument(*doc, backends::builtin_registry());
  EXPECT_TRUE(inst) << inst.error().message;
  return std::move(*inst);
}

// 2 x 2 tiles at zoom 4 (a 194 um field), 64 px, 3 slices, fluorescence and reflection.
ZStackPlan tile_plan() {
  ZStackPlan p;
  p.settings.format_x = p.settings.format_y = 64;
  p.settings.zoom = 4.0;
  p.settings.channels = {"fluorescence", "reflection"};
  p.start_um = 10.0;
  p.step_um = 2.0;
  p.slices = 3;
  p.tiles = TileSpec{};
  p.tiles->columns = 2;
  p.tiles->rows = 2;
  p.tiles->overlap = 0.1;
  return p;
}

std::vector<std::uint8_t> pixels(const fs::path& file) {
  std::vector<std::uint8_t> out;
  auto info = formats::probe_tiff(file);
  EXPECT_TRUE(info) << file;
  if (!info) return out;
  for (std::uint32_t c = 0; c < info->channels; ++c) {
    auto s = formats::read_tiff_channel(file, c);
    EXPECT_TRUE(s);
    for (const auto& f : s->slices()) {
      const auto d = f.data();
      out.insert(out.end(), reinterpret_cast<const std::uint8_t*>(d.data()), reinterpret_cast<const std::uint8_t*>(d.data()) + d.size());
    }
  }
  return out;
}

}  // namespace

TEST(TileScan, EveryTileIsAStackWithItsStagePositionAndTheTruthHasWhereTheStageReallyWas) {
  auto inst = open(stage_profile("repeatability_um: 0.5, backlash_um: 3, random_error_um: 20"));
  AcquisitionEngine engine(*inst.microscope);
  test::TempDir dir;
  const auto plan = tile_plan();
  auto r = engine.run(plan, dir / "run", nullptr);
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->state, RunState::done) << (r->error ? r->error->message : "");
  EXPECT_EQ(r->stored, 12u);

  // The nominal layout, computed here from the field: snake order, centred on (0, 0).
  const double field = 777.817 / 4.0, d = 0.9 * field;
  const std::vector<std::array<double, 2>> want{{-d / 2, -d / 2}, {d / 2, -d / 2}, {d / 2, d / 2}, {-d / 2, d / 2}};
  auto run = nlohmann::json::parse(*read_file(dir / "run/run.json"));
  EXPECT_EQ(run["state"], "done");
  EXPECT_EQ(run["counters"]["stacks_complete"], 4);
  ASSERT_EQ(run["stacks"]["tiles_list"].size(), 4u);
  for (std::size_t i = 0; i < 4; ++i) {
    const auto n = run["stacks"]["tiles_list"][i]["nominal_um"];
    EXPECT_NEAR(n[0].get<double>(), want[i][0], 0.01) << i;
    EXPECT_NEAR(n[1].get<double>(), want[i][1], 0.01) << i;
    const auto file = dir / fmt::format("run/tiles/t000_tile{:03}.ome.tif", i);
    auto info = formats::probe_tiff(file);
    ASSERT_TRUE(info) << file;
    ASSERT_TRUE(info->ome);
    EXPECT_EQ(info->slices, 3u);
    ASSERT_EQ(info->ome->planes.size(), 6u);
    for (const auto& p : info->ome->planes) {
      ASSERT_TRUE(p.position_x_um && p.position_y_um);
      EXPECT_NEAR(*p.position_x_um, want[i][0], 1e-3);
      EXPECT_NEAR(*p.position_y_um, want[i][1], 1e-3);
    }
    EXPECT_DOUBLE_EQ(info->ome->planes[2].position_z_um, 12.0);
  }
  // The units are written with the positions (the stitcher reads them).
  const std::string xml = test::read_text(dir / "run/tiles/t000_tile001.ome.tif");
  EXPECT_NE(xml.find("PositionXUnit=\"\xC2\xB5m\""), std::string::npos);
  EXPECT_NE(xml.find("PositionYUnit=\"\xC2\xB5m\""), std::string::npos);

  // truth.json: per tile the reported and the true position; the error is the model's (bounded,
  // not zero, and the same seed gives the same errors).
  auto truth = nlohmann::json::parse(*read_file(dir / "run/truth.json"));
  EXPECT_EQ(truth["format"], "lithoscan-stage-truth");
  ASSERT_EQ(truth["tiles"].size(), 4u);
  double largest = 0.0;
  std::vector<double> errors;
  for (const auto& t : truth["tiles"]) {
    for (int a = 0; a < 2; ++a) {
      const double e = t["true_um"][a].get<double>() - t["reported_um"][a].get<double>();
      EXPECT_NEAR(e, t["error_um"][a].get<double>(), 1e-9);
      EXPECT_LE(std::fabs(e), 20.0 + 1.5 + 5 * 0.5);
      largest = std::max(largest, std::fabs(e));
      errors.push_back(e);
    }
  }
  EXPECT_GT(largest, 1.0);
  {
    auto again = open(stage_profile("repeatability_um: 0.5, backlash_um: 3, random_error_um: 20"));
    AcquisitionEngine e2(*again.microscope);
    ASSERT_TRUE(e2.run(plan, dir / "again", nullptr));
    auto t2 = nlohmann::json::parse(*read_file(dir / "again/truth.json"));
    std::vector<double> errors2;
    for (const auto& t : t2["tiles"]) errors2.insert(errors2.end(), {t["error_um"][0].get<double>(), t["error_um"][1].get<double>()});
    EXPECT_EQ(errors, errors2);
  }

  // The image of a tile is the part of the phantom under the TRUE position: a plain stack with the
  // field centre moved there by hand (no stage) shows the same pixels.
  {
    auto plain = open(test::sim_profile());
    auto& head = inst.microscope->scan_head();
    const double cx = std::get<double>(*head.get("stage_x_um")), cy = std::get<double>(*head.get("stage_y_um"));
    const auto t1 = truth["tiles"][1]["true_um"];
    ASSERT_TRUE(plain.microscope->scan_head().set("stage_x_um", cx + t1[0].get<double>()));
    ASSERT_TRUE(plain.microscope->scan_head().set("stage_y_um", cy + t1[1].get<double>()));
    AcquisitionEngine e3(*plain.microscope);
    auto p = plan;
    p.tiles.reset();
    auto r3 = e3.run(p, dir / "plain", nullptr);
    ASSERT_TRUE(r3 && r3->state == RunState::done);
    EXPECT_EQ(pixels(dir / "plain/stack.ome.tif"), pixels(dir / "run/tiles/t000_tile001.ome.tif"));
  }
}

TEST(TileScan, BadMosaicsAreRefusedBeforeAnythingMoves) {
  auto inst = open(stage_profile(""));
  AcquisitionEngine engine(*inst.microscope);
  test::TempDir dir;
  auto refused = [&](const ZStackPlan& plan, const std::string& words) {
    auto r = engine.run(plan, dir / "run", nullptr);
    ASSERT_FALSE(r) << "accepted; expected: " << words;
    EXPECT_EQ(r.error().code, Errc::invalid_argument);
    EXPECT_NE(r.error().message.find(words), std::string::npos) << r.error().message;
    EXPECT_FALSE(fs::exists(dir / "run"));
    EXPECT_EQ(inst.microscope->stage()->position_um(), (std::pair<double, double>{0.0, 0.0}));
  };
  auto wide = tile_plan();
  wide.tiles->columns = 5;  // 5 x 175 um: the outer tiles' centres at +-350 um
  wide.settings.zoom = 2.0;  // 350 um fields: +-630 um
  refused(wide, "leaves the stage travel (x_um limits: -400 to 400 um");
  auto apart = tile_plan();
  apart.tiles->columns = apart.tiles->rows = 0;
  apart.tiles->positions = {{0, 0}, {150, 0}, {-300, 300}};
  refused(apart, "tile 2 at (-300, 300) um does not overlap");
  auto hurried = tile_plan();
  hurried.timelapse = TimelapseSpec{0.05, 3, "plan.yaml:9"};
  refused(hurried, "timelapse: every_s 0.05 s is shorter than one time point");
  auto none = open(test::sim_profile());
  AcquisitionEngine plain(*none.microscope);
  auto r = plain.validate(tile_plan());
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("no xy_stage"), std::string::npos) << r.error().message;
}

TEST(TileScan, ARunStoppedMidMosaicResumesWithoutRepeatingOrLosingATile) {
  test::TempDir dir;
  auto plan = tile_plan();
  plan.timelapse = TimelapseSpec{60.0, 2, ""};
  plan.time_scale = 0.0;  // the interval too (simulated)
  {
    // Stopped (as SIGTERM does) in tile 2 of time point 0: 7 slices stored.
    auto inst = open(stage_profile(""));
    AcquisitionEngine engine(*inst.microscope);
    auto r = engine.run(plan, dir / "run", [&](const RunDocument& d) {
      if (d.kind == DocumentKind::event && d.body["data"]["slice"] == 6) engine.interrupt();
    });
    ASSERT_TRUE(r) << r.error().message;
    ASSERT_EQ(r->state, RunState::interrupted);
    ASSERT_GE(r->stored, 7u);
    ASSERT_LT(r->stored, 24u);
  }
  std::uint32_t first = 0;
  {
    auto inst = open(stage_profile(""));
    AcquisitionEngine engine(*inst.microscope);
    std::vector<std::uint32_t> slices;
    auto r = engine.run(plan, dir / "run", [&](const RunDocument& d) {
      if (d.kind == DocumentKind::event) slices.push_back(d.body["data"]["slice"].get<std::uint32_t>());
    }, RunOptions{true});
    ASSERT_TRUE(r) << r.error().message;
    ASSERT_EQ(r->state, RunState::done) << (r->error ? r->error->message : "");
    first = r->first_slice;
    EXPECT_EQ(r->stored, 24u);
    ASSERT_FALSE(slices.empty());
    EXPECT_EQ(slices.front(), first);  // not one slice repeated
    EXPECT_EQ(slices.size(), 24u - first);
  }
  {
    auto inst = open(stage_profile(""));
    AcquisitionEngine engine(*inst.microscope);
    auto r = engine.run(plan, dir / "whole", nullptr);
    ASSERT_TRUE(r && r->state == RunState::done);
  }
  // Every stack complete, each slice once, pixel for pixel as the uninterrupted run.
  for (std::uint32_t t = 0; t < 2; ++t) {
    for (std::uint32_t i = 0; i < 4; ++i) {
      const std::string name = fmt::format("tiles/t{:03}_tile{:03}.ome.tif", t, i);
      auto info = formats::probe_tiff(dir / "run" / name);
      ASSERT_TRUE(info) << name;
      EXPECT_EQ(info->slices, 3u) << name;
      std::set<std::uint32_t> z;
      for (const auto& p : info->ome->planes) z.insert(p.the_z);
      EXPECT_EQ(z, (std::set<std::uint32_t>{0, 1, 2})) << name;
      EXPECT_EQ(pixels(dir / "run" / name), pixels(dir / "whole" / name)) << name;
    }
  }
  EXPECT_FALSE(fs::exists(dir / "run/tiles/t002_tile000.ome.tif"));
  auto run = nlohmann::json::parse(*read_file(dir / "run/run.json"));
  EXPECT_EQ(run["counters"]["first_slice"], first);
  EXPECT_EQ(run["counters"]["stacks_complete"], 8);
  // The truth of both sessions: the tile the stop cut in two is there twice (both moves), no other.
  auto truth = nlohmann::json::parse(*read_file(dir / "run/truth.json"));
  std::multiset<std::uint32_t> stacks;
  for (const auto& t : truth["tiles"]) stacks.insert(t["stack"].get<std::uint32_t>());
  for (std::uint32_t s = 0; s < 8; ++s) {
    if (s != first / 3) {
      EXPECT_EQ(stacks.count(s), 1u) << s;
    } else if (first % 3 != 0) {
      EXPECT_EQ(stacks.count(s), 2u) << s;  // moved to in both sessions
    } else {
      EXPECT_GE(stacks.count(s), 1u) << s;  // (the first session may have moved there before the stop)
    }
  }
}

TEST(TileScan, ATimeSeriesStartsItsTimePointsEveryEveryS) {
  // No tiles: the stack where the stage is, three times, 40 s apart at time scale 0.01 (0.4 s).
  auto inst = open(stage_profile(""));
  AcquisitionEngine engine(*inst.microscope);
  test::TempDir dir;
  auto plan = tile_plan();
  plan.tiles.reset();
  plan.timelapse = TimelapseSpec{40.0, 3, ""};
  plan.time_scale = 0.01;
  std::vector<double> starts, ends;  // each time point's first and last slice (delta_t_s)
  auto r = engine.run(plan, dir / "run", [&](const RunDocument& d) {
    if (d.kind != DocumentKind::event) return;
    const double t = d.body["data"]["delta_t_s"].get<double>();
    if (d.body["data"]["z_index"] == 0) starts.push_back(t);
    if (d.body["data"]["z_index"] == 2) ends.push_back(t);
  });
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->state, RunState::done);
  EXPECT_EQ(r->stored, 9u);
  ASSERT_EQ(starts.size(), 3u);
  ASSERT_EQ(ends.size(), 3u);
  for (std::size_t t = 1; t < 3; ++t) {
    EXPECT_GE(starts[t] - starts[t - 1], 0.39) << t;  // never before its time
    // ... and not much after it, or after the stack before when that one took longer (a loaded machine).
    EXPECT_LT(starts[t] - std::max(starts[t - 1] + 0.4, ends[t - 1]), 0.4) << t;
  }
  for (int t = 0; t < 3; ++t) {
    auto info = formats::probe_tiff(dir / fmt::format("run/tiles/t{:03}_tile000.ome.tif", t));
    ASSERT_TRUE(info) << t;
    EXPECT_EQ(info->slices, 3u);
    ASSERT_FALSE(info->ome->planes.empty());
    EXPECT_EQ(info->ome->planes[0].position_x_um, 0.0);  // where the stage stood
  }
}

TEST(TileScan, TheFocusMapFindsATiltedSurfaceAndPlacesEachTilesZRangeOnIt) {
  // The sample's surface at 8 um + 30 um/mm x - 20 um/mm y (focus coordinates).
  const std::string tilted = "surface_offset_um: 8, surface_tilt_um_per_mm: [30, -20]";
  auto inst = open(stage_profile(tilted));
  AcquisitionEngine engine(*inst.microscope);
  test::TempDir dir;
  auto plan = tile_plan();
  plan.settings.zoom = 2.0;  // 389 um fields: tiles at +-175 um
  plan.start_um = 5.0;       // 5 um below the surface
  plan.focus_map = FocusMapSpec{"reflection_peak", 4, {-10.0, 30.0}, 0.5, ""};
  plan.tiles->home = true;
  EXPECT_FALSE(inst.microscope->stage()->homed());
  auto r = engine.run(plan, dir / "run", nullptr);
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->state, RunState::done) << (r->error ? r->error->message : "");
  EXPECT_TRUE(inst.microscope->stage()->homed());
  auto map = nlohmann::json::parse(*read_file(dir / "run/focus_map.json"));
  ASSERT_EQ(map["points"].size(), 4u);
  const auto plane = map["plane"];
  // The surface is found on the rising flank of the reflection, within one step (0.5 um) of the truth.
  EXPECT_NEAR(plane[0].get<double>(), 8.0, 0.5);
  EXPECT_NEAR(plane[1].get<double>(), 0.030, 0.003);
  EXPECT_NEAR(plane[2].get<double>(), -0.020, 0.003);
  for (const auto& p : map["points"]) {
    const double truth = 8.0 + 0.030 * p["x_um"].get<double>() - 0.020 * p["y_um"].get<double>();
    EXPECT_NEAR(p["surface_z_um"].get<double>(), truth, 0.5) << p["tile"];
  }
  // Each tile's planes sit 5, 7, 9 um below the fitted surface at its centre.
  for (int t = 0; t < 4; ++t) {
    auto info = formats::probe_tiff(dir / fmt::format("run/tiles/t000_tile{:03}.ome.tif", t));
    ASSERT_TRUE(info);
    const auto& p0 = info->ome->planes.front();
    const double surface = plane[0].get<double>() + plane[1].get<double>() * *p0.position_x_um + plane[2].get<double>() * *p0.position_y_um;
    EXPECT_NEAR(p0.position_z_um, surface + 5.0, 1e-6) << t;
    EXPECT_NEAR(info->ome->planes.back().position_z_um, surface + 9.0, 1e-6) << t;
  }
  EXPECT_TRUE(nlohmann::json::parse(*read_file(dir / "run/run.json")).contains("focus_map"));

  // A surface outside the sweep: the run stops with the reason before the first tile's stack.
  auto deep = open(stage_profile("surface_offset_um: 80"));
  AcquisitionEngine e2(*deep.microscope);
  auto r2 = e2.run(plan, dir / "deep", nullptr);
  ASSERT_TRUE(r2);
  EXPECT_EQ(r2->state, RunState::failed);
  ASSERT_TRUE(r2->error);
  EXPECT_NE(r2->error->message.find("focus_map: no sample surface found at tile 0"), std::string::npos) << r2->error->message;
  EXPECT_EQ(r2->stored, 0u);
}
