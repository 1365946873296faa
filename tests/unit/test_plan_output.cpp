// SPDX-License-Identifier: GPL-3.0-or-later
// A z-stack plan's `output:` list: the default, ome-zarr beside the always-written ome-tiff, the
// refusals naming the plan's line, and the round trip through run.json's plan (to_json).
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "lithoscan/acquisition/plan.hpp"

using namespace lithoscan;
using namespace lithoscan::acquisition;

namespace {
Result<ZStackPlan> parse_output_plan(const std::string& text) {
  auto doc = parse_config(text, "plan.yaml");
  if (!doc) return fail(doc.error());
  return parse_zstack_plan(*doc);
}
const std::string kHead = "kind: zstack\nsettings: {format: 64}\nzstack: {step_um: 1, slices: 3}\n";
}  // namespace

TEST(PlanOutput, DefaultIsOmeTiffOnlyAndZarrIsAdded) {
  auto d = parse_output_plan(kHead);
  ASSERT_TRUE(d) << d.error().message;
  EXPECT_EQ(d->output, std::vector<std::string>{"ome-tiff"});
  EXPECT_FALSE(to_json(*d).contains("output"));
  auto z = parse_output_plan(kHead + "output: [ome-tiff, ome-zarr]\n");
  ASSERT_TRUE(z) << z.error().message;
  EXPECT_EQ(z->output, (std::vector<std::string>{"ome-tiff", "ome-zarr"}));
  const auto j = to_json(*z);
  ASSERT_TRUE(j.contains("output"));
  EXPECT_EQ(j["output"], (nlohmann::json{"ome-tiff", "ome-zarr"}));
  // run.json's plan parses back to the same outputs (a resume reads it).
  auto again = parse_config(j.dump(), "run.json");
  ASSERT_TRUE(again);
  auto back = parse_zstack_plan(*again);
  ASSERT_TRUE(back) << back.error().message;
  EXPECT_EQ(back->output, z->output);
}

TEST(PlanOutput, RefusalsNameTheLine) {
  auto unknown = parse_output_plan(kHead + "output: [ome-tiff, hdf5]\n");
  ASSERT_FALSE(unknown);
  EXPECT_NE(unknown.error().message.find("plan.yaml:4: output: 'hdf5' is not a stack output"), std::string::npos) << unknown.error().message;
  auto no_tiff = parse_output_plan(kHead + "output: [ome-zarr]\n");
  ASSERT_FALSE(no_tiff);
  EXPECT_NE(no_tiff.error().message.find("ome-tiff must be listed"), std::string::npos) << no_tiff.error().message;
  auto twice = parse_output_plan(kHead + "output: [ome-tiff, ome-zarr, ome-zarr]\n");
  ASSERT_FALSE(twice);
  EXPECT_NE(twice.error().message.find("listed twice"), std::string::npos) << twice.error().message;
}
