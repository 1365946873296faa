// SPDX-License-Identifier: GPL-3.0-or-later
// DXF output: formats::write_dxf read back by libdxflib's own reader and by ezdxf, and the tunnel's
// cross sections (processing/tunnel/sections_dxf.hpp) drawn from a known deviation field and checked
// against it and against sections.csv.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include <fmt/format.h>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/dxf.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/tunnel/sections.hpp"
#include "lithoscan/processing/tunnel/sections_dxf.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"
#include "test_dxf_read_back.hpp"
#include "test_support.hpp"

using namespace lithoscan;
namespace tun = lithoscan::processing::tunnel;

namespace {

TunnelDesign dxf_test_design() {
  auto node = parse_config(
      "units: m\nallowable_error_m: 0.15\naxis: {type: straight, start: [0, 0, 0], end: [10, 0, 0]}\n"
      "profile: {type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: true}\n",
      "design.yaml");
  EXPECT_TRUE(node);
  auto d = parse_tunnel_design(*node);
  EXPECT_TRUE(d) << d.error().message;
  return *d;
}

// The known field: d(s, u) = 0.05 sin(u) + 0.002 s, no points for 5 <= u < 7 (a gap of 2 m).
double dxf_field(double s, double u) { return 0.05 * std::sin(u) + 0.002 * s; }

}  // namespace

TEST(Dxf, WhatIsWrittenIsWhatDxflibAndEzdxfReadBack) {
  test::TempDir dir;
  formats::DxfDrawing d;
  d.layers = {{"A", 1}, {"B", 5}};
  d.polylines.push_back({"A", {{{0, 0}, 0.0}, {{1, 0}, 0.4142135623730951}, {{1, 1}, 0.0}}, false});
  d.polylines.push_back({"B", {{{2, 2}, 0.0}, {{3, 2}, 0.0}, {{3, 3}, 0.0}, {{2, 3}, 0.0}}, true});
  d.lines.push_back({"B", {0.5, 0.25}, {4.0, -1.0}});
  d.texts.push_back({"A", {1.0, 2.0}, 0.3, "CH 12.500", formats::DxfText::Align::left});
  d.texts.push_back({"B", {-1.0, 2.5}, 0.2, "+0.123", formats::DxfText::Align::centre});
  const auto f = dir.path() / "d.dxf";
  ASSERT_TRUE(formats::write_dxf(f, d));
  EXPECT_FALSE(std::filesystem::exists(dir.path() / "d.dxf.tmp"));
  auto r = test::read_dxf_back(f);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->layers.count("A"), 1u);
  EXPECT_EQ(r->layers.at("A"), 1);
  EXPECT_EQ(r->layers.at("B"), 5);
  ASSERT_EQ(r->polylines.size(), 2u);
  EXPECT_EQ(r->polylines[0].layer, "A");
  EXPECT_FALSE(r->polylines[0].closed);
  ASSERT_EQ(r->polylines[0].vertices.size(), 3u);
  EXPECT_EQ(r->polylines[0].declared, 3u);
  EXPECT_NEAR(r->polylines[0].vertices[1].x, 1.0, 1e-9);
  EXPECT_NEAR(r->polylines[0].vertices[1].bulge, 0.4142135623730951, 1e-9);
  EXPECT_TRUE(r->polylines[1].closed);
  EXPECT_EQ(r->polylines[1].vertices.size(), 4u);
  ASSERT_EQ(r->lines.size(), 1u);
  EXPECT_NEAR(r->lines[0].x2, 4.0, 1e-9);
  EXPECT_NEAR(r->lines[0].y2, -1.0, 1e-9);
  ASSERT_EQ(r->texts.size(), 2u);
  EXPECT_EQ(r->texts[0].text, "CH 12.500");
  EXPECT_NEAR(r->texts[0].height, 0.3, 1e-9);
  EXPECT_EQ(r->texts[1].text, "+0.123");
  EXPECT_NEAR(r->texts[1].x, -1.0, 1e-9);
  if (!test::have_ezdxf()) GTEST_SKIP() << "python3-ezdxf is not installed: dxflib's reader only";
  const auto e = test::ezdxf_summary(f);
  ASSERT_FALSE(e.contains("error")) << e.dump();
  EXPECT_EQ(e["polylines"]["A"], nlohmann::json::array({3}));
  EXPECT_EQ(e["polylines"]["B"], nlohmann::json::array({4}));
  EXPECT_EQ(e["closed"]["B"], 1);
  EXPECT_EQ(e["lines"]["B"], 1);
  EXPECT_EQ(e["texts"]["A"], nlohmann::json::array({"CH 12.500"}));
  EXPECT_EQ(e["texts"]["B"], nlohmann::json::array({"+0.123"}));
}

TEST(Dxf, BadDrawingsAndPathsAreRefused) {
  test::TempDir dir;
  formats::DxfDrawing d;
  d.polylines.push_back({"NOPE", {{{0, 0}, 0.0}, {{1, 0}, 0.0}}, false});
  auto r = formats::write_dxf(dir.path() / "a.dxf", d);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("'NOPE'"), std::string::npos) << r.error().message;
  d.layers = {{"NOPE", 2}};
  d.polylines[0].vertices.pop_back();
  r = formats::write_dxf(dir.path() / "a.dxf", d);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("1 vertex"), std::string::npos) << r.error().message;
  r = formats::write_dxf(dir.path() / "missing" / "a.dxf", formats::DxfDrawing{});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::io_error);
  EXPECT_NE(r.error().message.find("missing/a.dxf"), std::string::npos) << r.error().message;
}

TEST(SectionsDxf, TheSectionsShowTheDesignTheKnownFieldTheStationsAndTheRowsOfSectionsCsv) {
  test::TempDir dir;
  const auto design = dxf_test_design();
  const double R = 5.0, a0 = std::atan2(-3.0, 4.0), surface = design.profile.surface_length();
  // Points on the deviated surface, located by the model filter, summed into sections.csv's grid.
  std::vector<Eigen::Vector3d> pts;
  for (double s = 0.05; s < 10.0; s += 0.1) {
    for (double u = 0.01; u < surface; u += 0.02) {
      if (u >= 5.0 && u < 7.0) continue;
      pts.push_back(design.surface_point(s, u, dxf_field(s, u)));
    }
  }
  std::vector<tun::LocatedPoint> loc;
  std::vector<tun::FilterReason> why;
  tun::model_filter(design, pts, 0.225, loc, why, 1);
  tun::SectionGrid grid(design, 1.0);
  std::vector<tun::LocatedPoint> kept;
  for (std::size_t i = 0; i < loc.size(); ++i) {
    if (why[i] == tun::FilterReason::kept) {
      grid.add(loc[i]);
      kept.push_back(loc[i]);
    }
  }
  ASSERT_EQ(kept.size(), pts.size());
  ASSERT_TRUE(tun::write_sections_csv(dir.path() / "sections.csv", grid.rows()));
  auto rows = tun::read_sections_csv(dir.path() / "sections.csv");
  ASSERT_TRUE(rows) << rows.error().message;
  ASSERT_EQ(rows->size(), 10u);
  tun::SectionsDxfSummary summary;
  const auto drawing = tun::draw_sections(design, *rows, 1.0, kept, {}, &summary);
  ASSERT_TRUE(formats::write_dxf(dir.path() / "s.dxf", drawing));
  auto back = test::read_dxf_back(dir.path() / "s.dxf");
  ASSERT_TRUE(back);
  for (const char* l : {"0", "DESIGN", "AS_BUILT", "DEVIATION", "DEVIATION_VALUES", "SECTION_LABELS", "AXIS"}) EXPECT_EQ(back->layers.count(l), 1u) << l;
  // One section a row; its origin is the centre of its axis cross.
  std::vector<Eigen::Vector2d> origins;
  for (std::size_t i = 0; i + 1 < back->lines.size(); ++i) {
    const auto& a = back->lines[i];
    if (a.layer == "AXIS" && a.y1 == a.y2) origins.emplace_back(0.5 * (a.x1 + a.x2), a.y1);
  }
  ASSERT_EQ(origins.size(), rows->size());
  auto section_of = [&](double x, double y) {
    std::size_t best = 0;
    for (std::size_t k = 1; k < origins.size(); ++k) {
      if ((origins[k] - Eigen::Vector2d(x, y)).norm() < (origins[best] - Eigen::Vector2d(x, y)).norm()) best = k;
    }
    return best;
  };
  // DESIGN: the arc from the right end of the cut (4, -3) over the crown to (-4, -3), in bulges.
  const auto design_pl = back->on("DESIGN");
  ASSERT_EQ(design_pl.size(), rows->size());
  for (const auto* p : design_pl) {
    ASSERT_GE(p->vertices.size(), 2u);
    const Eigen::Vector2d o = origins[section_of(p->vertices[0].x, p->vertices[0].y)];
    double turned = 0;
    for (const auto& v : p->vertices) {
      EXPECT_NEAR((Eigen::Vector2d(v.x, v.y) - o).norm(), R, 1e-9);
      turned += 4.0 * std::atan(v.bulge);
    }
    EXPECT_NEAR(p->vertices.front().x - o.x(), 4.0, 1e-9);
    EXPECT_NEAR(p->vertices.front().y - o.y(), -3.0, 1e-9);
    EXPECT_NEAR(p->vertices.back().x - o.x(), -4.0, 1e-9);
    EXPECT_NEAR(turned, std::numbers::pi - 2.0 * a0, 1e-9);
  }
  // AS_BUILT: two polylines a section (the gap), every vertex at R + the field's mean over its step.
  const auto built = back->on("AS_BUILT");
  EXPECT_EQ(built.size(), 2 * rows->size());
  EXPECT_EQ(summary.as_built_polylines, built.size());
  std::vector<int> per_section(rows->size(), 0);
  double worst = 0;
  for (const auto* p : built) {
    EXPECT_EQ(p->declared, p->vertices.size());
    const std::size_t k = section_of(p->vertices[0].x, p->vertices[0].y);
    ++per_section[k];
    for (const auto& v : p->vertices) {
      const Eigen::Vector2d q = Eigen::Vector2d(v.x, v.y) - origins[k];
      double ang = std::atan2(q.y(), q.x());
      if (ang < a0 - 1e-9) ang += 2 * std::numbers::pi;
      const double u = R * (ang - a0);
      EXPECT_FALSE(u > 5.0 + 0.05 && u < 7.0 - 0.05) << u;
      const double err = std::fabs(q.norm() - R - (0.05 * std::sin(u) + 0.002 * (static_cast<double>(k) + 0.5)));
      worst = std::max(worst, err);
    }
  }
  EXPECT_LT(worst, 1e-4);  // the field averaged over a 0.1 m bin, placed at the bin's mean developed length
  for (int n : per_section) EXPECT_EQ(n, 2);
  // Stations every metre of developed length, outside the gap: a line as long as its value.
  std::vector<const test::DxfReadBack::Line*> dev;
  for (const auto& l : back->lines) {
    if (l.layer == "DEVIATION") dev.push_back(&l);
  }
  std::vector<const test::DxfReadBack::Text*> values, labels;
  for (const auto& t : back->texts) {
    if (t.layer == "DEVIATION_VALUES") values.push_back(&t);
    if (t.layer == "SECTION_LABELS") labels.push_back(&t);
  }
  const auto stations_per_section = static_cast<std::size_t>(std::floor(surface - 0.5) + 1) - 2;  // u = 5.5, 6.5 fall in the gap
  EXPECT_EQ(dev.size(), stations_per_section * rows->size());
  ASSERT_EQ(values.size(), dev.size());
  for (std::size_t i = 0; i < dev.size(); ++i) {
    const auto& l = *dev[i];
    const Eigen::Vector2d o = origins[section_of(l.x1, l.y1)];
    const double inward = (Eigen::Vector2d(l.x2, l.y2) - o).norm() - (Eigen::Vector2d(l.x1, l.y1) - o).norm();
    EXPECT_NEAR(std::stod(values[i]->text), inward, 6e-4) << values[i]->text;
    EXPECT_NEAR((Eigen::Vector2d(l.x1, l.y1) - o).norm(), R, 1e-9);
  }
  // Labels: the rows of sections.csv, formatted as in the file.
  ASSERT_EQ(labels.size(), 3 * rows->size());
  std::size_t row = 0;
  for (const auto& f : test::sections_csv_fields(dir.path() / "sections.csv")) {
    ASSERT_EQ(f.size(), 11u);
    EXPECT_EQ(labels[3 * row]->text, fmt::format("CH {} - {}", f[0], f[1]));
    EXPECT_EQ(labels[3 * row + 1]->text, fmt::format("POINTS {}  COVERAGE {} %  MEAN {}", f[2], f[3], f[6]));
    EXPECT_EQ(labels[3 * row + 2]->text, fmt::format("MAX OVER {}  UNDER {}  AREA OVER {}  UNDER {} M2", f[4], f[5], f[7], f[8]));
    ++row;
  }
  EXPECT_EQ(row, rows->size());
  if (!test::have_ezdxf()) GTEST_SKIP() << "python3-ezdxf is not installed: dxflib's reader only";
  const auto e = test::ezdxf_summary(dir.path() / "s.dxf");
  ASSERT_FALSE(e.contains("error")) << e.dump();
  std::vector<int> counts;
  for (const auto* p : built) counts.push_back(static_cast<int>(p->vertices.size()));
  EXPECT_EQ(e["polylines"]["AS_BUILT"].get<std::vector<int>>(), counts);
  EXPECT_EQ(e["polylines"]["DESIGN"].size(), rows->size());
  EXPECT_EQ(e["lines"]["DEVIATION"].get<std::size_t>(), dev.size());
  EXPECT_EQ(e["texts"]["SECTION_LABELS"].size(), labels.size());
  EXPECT_EQ(e["texts"]["SECTION_LABELS"][1].get<std::string>(), labels[1]->text);
}

TEST(SectionsDxf, SectionsCsvIsReadBackAndABadRowNamesItsLine) {
  test::TempDir dir;
  tun::SectionRow r;
  r.chainage_start_m = 100.0;
  r.chainage_end_m = 101.0;
  r.points = 1234;
  r.coverage_pct = 97.5;
  r.max_overbreak_m = 0.1234;
  r.mean_deviation_m = -0.0123;
  r.underbreak_volume_m3 = 0.5;
  ASSERT_TRUE(tun::write_sections_csv(dir.path() / "s.csv", {r, r}));
  auto back = tun::read_sections_csv(dir.path() / "s.csv");
  ASSERT_TRUE(back) << back.error().message;
  ASSERT_EQ(back->size(), 2u);
  EXPECT_EQ((*back)[1].points, 1234u);
  EXPECT_DOUBLE_EQ((*back)[1].max_overbreak_m, 0.1234);
  EXPECT_DOUBLE_EQ((*back)[1].underbreak_volume_m3, 0.5);
  ASSERT_TRUE(write_file_atomic(dir.path() / "bad.csv", "# c\nchainage_start_m,x\n1,2,3\n"));
  auto bad = tun::read_sections_csv(dir.path() / "bad.csv");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("bad.csv:3: expected 11 columns"), std::string::npos) << bad.error().message;
}
