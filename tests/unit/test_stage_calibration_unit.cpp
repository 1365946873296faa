// SPDX-License-Identifier: GPL-3.0-or-later
// The stage-to-image calibration (hal/stage_calibration.hpp): composing and decomposing rotation, flip
// and scale, the inverse the tile plans use, the file written by calibrate-stage read back, and the
// refusals of a malformed or singular matrix naming the file and key.
#include <gtest/gtest.h>

#include <cmath>

#include "lithoscan/hal/stage_calibration.hpp"
#include "test_support.hpp"

using namespace lithoscan;

TEST(StageCalibration, DecomposesRotationFlipAndScaleAndInvertsExactly) {
  for (const double angle : {-179.0, -30.0, 0.0, 2.0, 91.0, 180.0}) {
    for (const bool flip : {false, true}) {
      const auto c = hal::compose(angle, false, flip, 1.01);
      const auto d = hal::decompose(c);
      EXPECT_EQ(d.flip, flip);
      EXPECT_NEAR(std::remainder(d.rotation_deg - angle, 360.0), 0.0, 1e-9) << angle << (flip ? " flipped" : "");
      EXPECT_NEAR(d.scale, 1.01, 1e-12);
      EXPECT_NEAR(d.skew_deg, 0.0, 1e-9);
      const auto im = c.to_image(123.0, -45.0);
      const auto back = c.to_stage(im[0], im[1]);
      EXPECT_NEAR(back[0], 123.0, 1e-9);
      EXPECT_NEAR(back[1], -45.0, 1e-9);
    }
  }
  // A flip of x at a is a flip of y at a + 180 degrees: the same matrix.
  const auto fx = hal::compose(2.0, true, false, 1.0), fy = hal::compose(-178.0, false, true, 1.0);
  for (std::size_t i = 0; i < 4; ++i) EXPECT_NEAR(fx.m[i], fy.m[i], 1e-12);
  EXPECT_TRUE(hal::StageCalibration{}.identity());
}

TEST(StageCalibration, TheFileReadsBackAndBadMatricesAreRefusedNamingTheKey) {
  test::TempDir dir;
  auto c = hal::compose(1.5, false, true, 0.998);
  test::write_text(dir / "cal.yaml", hal::stage_calibration_yaml(c, "rms_residual_px: 0.04\n"));
  auto back = hal::load_stage_calibration(dir / "cal.yaml");
  ASSERT_TRUE(back) << back.error().message;
  for (std::size_t i = 0; i < 4; ++i) EXPECT_NEAR(back->m[i], c.m[i], 1e-8);

  test::write_text(dir / "singular.yaml", "matrix: [[1, 2], [2, 4]]\n");
  auto singular = hal::load_stage_calibration(dir / "singular.yaml");
  ASSERT_FALSE(singular);
  EXPECT_NE(singular.error().describe().find("singular.yaml"), std::string::npos) << singular.error().describe();
  EXPECT_NE(singular.error().describe().find("singular"), std::string::npos);
  test::write_text(dir / "short.yaml", "matrix: [[1, 0]]\n");
  EXPECT_FALSE(hal::load_stage_calibration(dir / "short.yaml"));
  test::write_text(dir / "other.yaml", "format: something-else\nmatrix: [[1, 0], [0, 1]]\n");
  EXPECT_FALSE(hal::load_stage_calibration(dir / "other.yaml"));

  // A profile entry: a file not written yet is no calibration; an inline matrix is one.
  auto entry = parse_config("{name: stage, calibration: not-yet.yaml}", "profile");
  ASSERT_TRUE(entry);
  auto none = hal::profile_stage_calibration(*entry);
  ASSERT_TRUE(none);
  EXPECT_FALSE(none->has_value());
  auto inline_entry = parse_config("{name: stage, calibration: {matrix: [[0, -1], [1, 0]]}}", "profile");
  ASSERT_TRUE(inline_entry);
  auto inl = hal::profile_stage_calibration(*inline_entry);
  ASSERT_TRUE(inl && inl->has_value());
  EXPECT_NEAR(hal::decompose(**inl).rotation_deg, 90.0, 1e-9);
}
