// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan calibrate-stage on the simulated confocal whose stage is rotated, flipped and scaled
// against the image axes (backends.sim-confocal.stage.to_image): the command recovers the transform
// (angle within 0.1 degree, scale within 0.5 %) and writes the file the profile names; a tile scan
// with that calibration puts every tile within a pixel of where the truth says the field was, and the
// same scan without it is off by many pixels. Flat images, a stage that does not go where it is told (a
// bad fit), a step too large and a profile that names no file are refused.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/engine.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/backends/register_all.hpp"
#include "lithoscan/formats/ome_xml.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/hal/stage_calibration.hpp"
#include "sim_profile.hpp"
#include "test_support.hpp"

using namespace lithoscan;
namespace fs = std::filesystem;

namespace {

constexpr double kRotationDeg = 2.0, kScale = 1.004;

// The test profile with an xy stage whose true stage-to-image transform is a 2 degree rotation, a
// flip of x and a 0.4 % scale; `calibration` the stage's calibration key ("" for none).
std::string calibration_profile(const std::string& calibration) {
  std::string p = test::sim_profile();
  const std::string devices = "devices:\n";
  p.insert(p.find(devices) + devices.size(),
           "  - {name: stage, role: xy_stage, backend: sim-confocal, settings: {settle_ms: 1}" +
               (calibration.empty() ? std::string() : ", calibration: " + calibration) + "}\n");
  p += fmt::format("    stage: {{range_x_um: [-400, 400], range_y_um: [-400, 400], to_image: {{rotation_deg: {}, flip_x: true, "
                   "scale: {}}}}}\n", kRotationDeg, kScale);
  return p;
}

test::CommandResult calibrate(const std::string& args) { return test::run(test::cli_path().string() + " calibrate-stage " + args); }

// A 2 x 2 tile scan at zoom 4 (a 194 um field of 64 px: 3.03 um pixels), one slice; returns the
// largest distance between a tile's nominal centre (sample coordinates) and the truth's, in pixels.
double tile_error_px(const fs::path& profile, const fs::path& run) {
  auto doc = load_config_file(profile);
  EXPECT_TRUE(doc) << doc.error().message;
  auto inst = acquisition::open_instrument(*doc, backends::builtin_registry());
  EXPECT_TRUE(inst) << inst.error().message;
  if (!inst) return 1e9;
  acquisition::ZStackPlan plan;
  plan.settings.format_x = plan.settings.format_y = 64;
  plan.settings.zoom = 4.0;
  plan.settings.channels = {"fluorescence"};
  plan.start_um = 10.0;
  plan.slices = 1;
  plan.tiles = acquisition::TileSpec{};
  plan.tiles->columns = plan.tiles->rows = 2;
  plan.tiles->overlap = 0.1;
  acquisition::AcquisitionEngine engine(*inst->microscope);
  const auto validated = engine.validate(plan);
  EXPECT_TRUE(validated) << validated.error().message;
  auto summary = engine.run(plan, run, nullptr);
  EXPECT_TRUE(summary) << summary.error().message;
  const double pixel = validated->settings.pixel_size_um;
  const auto truth = nlohmann::json::parse(test::read_text(run / "truth.json"));
  double worst = 0.0;
  EXPECT_EQ(truth["tiles"].size(), 4u);
  for (const auto& t : truth["tiles"]) {
    const double dx = t["true_field_um"][0].get<double>() - t["nominal_um"][0].get<double>();
    const double dy = t["true_field_um"][1].get<double>() - t["nominal_um"][1].get<double>();
    worst = std::max(worst, std::hypot(dx, dy) / pixel);
    // The tile file's Plane PositionX/Y (what lithoscan stitch lays out) is where the calibration put
    // the field: the nominal centre, up to the stage's rounding.
    auto info = formats::probe_tiff(run / t["file"].get<std::string>());
    EXPECT_TRUE(info) << t["file"];
    if (!info) continue;
    auto ome = formats::parse_ome_xml(info->description);
    EXPECT_TRUE(ome && !ome->planes.empty() && ome->planes.front().position_x_um && ome->planes.front().position_y_um);
    if (!ome || ome->planes.empty() || !ome->planes.front().position_x_um || !ome->planes.front().position_y_um) continue;
    EXPECT_NEAR(*ome->planes.front().position_x_um, t["field_um"][0].get<double>(), 1e-3);
    EXPECT_NEAR(*ome->planes.front().position_y_um, t["field_um"][1].get<double>(), 1e-3);
    EXPECT_NEAR(*ome->planes.front().position_x_um, t["nominal_um"][0].get<double>(), 0.01);
  }
  return worst;
}

}  // namespace

TEST(CalibrateStage, RecoversARotationAFlipAndTheScaleAndTheTileScanThenLandsOnTheTruth) {
  test::TempDir dir;
  const fs::path profile = dir / "profile.yaml";
  test::write_text(profile, calibration_profile("stage-calibration.yaml"));

  // Before: the simulator takes the stage as the identity, and the tiles land where the truth is not.
  const double before = tile_error_px(profile, dir / "before");
  EXPECT_GT(before, 20.0) << "a flipped x axis puts the mosaic's columns on the wrong side";

  const auto r = calibrate("--profile " + profile.string());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("flip y"), std::string::npos) << r.out;
  auto cal = hal::load_stage_calibration(dir / "stage-calibration.yaml");
  ASSERT_TRUE(cal) << cal.error().message;
  const auto got = hal::decompose(*cal);
  // A flip of x at 2 degrees is the matrix of a flip of y at -178 degrees (the decomposition's form).
  const auto want = hal::decompose(hal::compose(kRotationDeg, true, false, kScale));
  EXPECT_TRUE(got.flip);
  EXPECT_NEAR(got.rotation_deg, want.rotation_deg, 0.1) << r.out;
  EXPECT_NEAR(got.scale / kScale, 1.0, 0.005) << r.out;
  EXPECT_NEAR(want.rotation_deg, -178.0, 1e-9);

  // After: the profile reads the file at start-up, the plan's tiles go through its inverse.
  const double after = tile_error_px(profile, dir / "after");
  EXPECT_LT(after, 1.0) << "every tile within a pixel of the truth (before: " << before << " px)";
  std::printf("largest tile error: %.2f px uncalibrated, %.3f px calibrated; fit: %.4f deg, scale %.5f\n", before, after,
              got.rotation_deg, got.scale);
}

TEST(CalibrateStage, FlatImagesAndAProfileThatNamesNoFileAreRefused) {
  test::TempDir dir;
  const fs::path named = dir / "named.yaml", unnamed = dir / "unnamed.yaml";
  test::write_text(named, calibration_profile("stage-calibration.yaml"));
  test::write_text(unnamed, calibration_profile(""));

  const auto none = calibrate("--profile " + unnamed.string());
  EXPECT_EQ(none.exit_code, 2) << none.err;
  EXPECT_NE(none.err.find("calibration: stage-calibration.yaml"), std::string::npos) << none.err;

  // High above the sample (the focus range starts at -100 um): nothing but noise to register.
  const auto flat = calibrate("--profile " + named.string() + " --z-um -95 --channel transmission");
  EXPECT_EQ(flat.exit_code, 1) << flat.out << flat.err;
  EXPECT_NE(flat.err.find("texture"), std::string::npos) << flat.err;
  EXPECT_FALSE(fs::exists(dir / "stage-calibration.yaml"));

  // A stage that does not go where it is told (20 um of random error per move): the fit is refused.
  std::string sloppy = calibration_profile("stage-calibration.yaml");
  sloppy.replace(sloppy.find("range_y_um: [-400, 400]"), 23, "range_y_um: [-400, 400], random_error_um: 20");
  test::write_text(dir / "sloppy.yaml", sloppy);
  const auto bad_fit = calibrate("--profile " + (dir / "sloppy.yaml").string());
  EXPECT_EQ(bad_fit.exit_code, 1) << bad_fit.out << bad_fit.err;
  EXPECT_NE(bad_fit.err.find("the fit is bad"), std::string::npos) << bad_fit.err;
  EXPECT_FALSE(fs::exists(dir / "stage-calibration.yaml"));

  const auto step = calibrate("--profile " + named.string() + " --step-um 500");
  EXPECT_EQ(step.exit_code, 2) << step.err;
  EXPECT_NE(step.err.find("--step-um"), std::string::npos) << step.err;
}
