// SPDX-License-Identifier: GPL-3.0-or-later
// `lithoscan tunnel` with a LandXML axis and with --sections-dxf, as a user runs them: a simulated scan
// of a curved tunnel, processed once with the axis as YAML and once as the same alignment in LandXML
// (the same sections.csv), its cross sections written as DXF and read back by libdxflib and ezdxf
// against sections.csv, a scan simulated on a LandXML axis of clothoids and arcs checked against its
// truth, and bad LandXML or DXF options exiting 2 with the file and the element.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <sstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "test_dxf_read_back.hpp"
#include "test_landxml_support.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return test::cli_path().string(); }
using test::quote;
std::string ne(double x, double y) { return fmt::format("{:.9f} {:.9f}", y, x); }

const char* kProfile = "profile: {type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: true}\n";

std::string lx_document(const std::string& geom, const std::string& prof) {
  return fmt::format(R"(<?xml version="1.0" encoding="UTF-8"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
  <Units><Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter"/></Units>
  <Alignments name="site">
    <Alignment name="Tunnel" staStart="0">
      <CoordGeom>
{}      </CoordGeom>
      <Profile><ProfAlign name="FG">
{}      </ProfAlign></Profile>
    </Alignment>
  </Alignments>
</LandXML>
)",
                     geom, prof);
}

// The shipped simulated scanner with its scene on `design` and two stations on the axis.
test::CommandResult simulate(const std::filesystem::path& dir, const std::filesystem::path& design, const std::string& name, double s0, double s1,
                             double step_deg = 0.6) {
  auto profile = read_file(test::source_dir() / "config/sim-tunnel.yaml");
  EXPECT_TRUE(profile);
  std::string text = *profile;
  const std::string key = "design_file: designs/example-circular.yaml";
  const auto at = text.find(key);
  EXPECT_NE(at, std::string::npos);
  text.replace(at, key.size(), "design_file: " + design.string());
  test::write_text(dir / (name + "-sim.yaml"), text);
  auto d = load_tunnel_design(design);
  EXPECT_TRUE(d) << d.error().message;
  std::string stations;
  for (double s : {s0, s1}) {
    const Eigen::Vector3d p = d->axis.point(s, 0.0, -1.5);
    stations += fmt::format(" --station {:.4f},{:.4f},{:.4f}", p.x(), p.y(), p.z());
  }
  return test::run(cli() + " scan --profile " + quote(dir / (name + "-sim.yaml")) + stations + fmt::format(" --h-step {0} --v-step {0} --quiet --out ", step_deg) +
                   quote(dir / name));
}

class LandXmlDxfCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new test::TempDir();
    const auto& d = dir_->path();
    // A flat circular arc of 40 m on R = 150 m turning left from heading 30 degrees: YAML and LandXML.
    const double h = 30.0 * std::numbers::pi / 180.0, r = 150.0, len = 40.0;
    const Eigen::Vector2d start(100.0, 200.0);
    const Eigen::Vector2d c = start + r * Eigen::Vector2d(-std::sin(h), std::cos(h));
    const Eigen::Vector2d w = start - c;
    const double a = len / r;
    const Eigen::Vector2d end = c + Eigen::Vector2d(std::cos(a) * w.x() - std::sin(a) * w.y(), std::sin(a) * w.x() + std::cos(a) * w.y());
    test::write_text(d / "arc.xml", lx_document(fmt::format("        <Curve rot=\"ccw\" radius=\"150\" length=\"40\"><Start>{}</Start><Center>{}</Center><End>{}</End></Curve>\n",
                                                            ne(start.x(), start.y()), ne(c.x(), c.y()), ne(end.x(), end.y())),
                                                "        <PVI>0 50</PVI>\n        <PVI>40 50</PVI>\n"));
    test::write_text(d / "yaml.yaml", std::string("units: m\nallowable_error_m: 0.15\n") +
                                          "axis: {type: curved, start: [100, 200, 50], heading_deg: 30, radius_m: 150, length_m: 40}\n" + kProfile);
    test::write_text(d / "landxml.yaml", std::string("units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: arc.xml, alignment: Tunnel}\n") + kProfile);
  }
  // The scan of the arc, simulated once per process by the tests that need it (ctest runs each test alone).
  static std::filesystem::path arc_scan() {
    const auto cloud = dir_->path() / "scan/scan.ply";
    if (!std::filesystem::exists(cloud)) {
      const auto r = simulate(dir_->path(), dir_->path() / "yaml.yaml", "scan", 8.0, 32.0);
      EXPECT_EQ(r.exit_code, 0) << r.err;
    }
    return cloud;
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static test::TempDir* dir_;
};
test::TempDir* LandXmlDxfCli::dir_ = nullptr;

test::CommandResult tunnel(const std::filesystem::path& cloud, const std::filesystem::path& design, const std::filesystem::path& out,
                           const std::string& extra = "") {
  return test::run(cli() + " tunnel " + quote(cloud) + " --design " + quote(design) + " --no-mesh --quiet --out " + quote(out) + " " + extra);
}

std::vector<std::vector<std::string>> csv_rows(const std::filesystem::path& file) { return test::sections_csv_fields(file); }

}  // namespace

TEST_F(LandXmlDxfCli, TheSameAxisAsYamlAndAsLandXmlGivesTheSameSectionsCsv) {
  const auto& d = dir_->path();
  const auto a = tunnel(arc_scan(), d / "yaml.yaml", d / "t-yaml");
  ASSERT_EQ(a.exit_code, 0) << a.err;
  const auto b = tunnel(arc_scan(), d / "landxml.yaml", d / "t-landxml");
  ASSERT_EQ(b.exit_code, 0) << b.err;
  auto ca = read_file(d / "t-yaml/sections.csv");
  auto cb = read_file(d / "t-landxml/sections.csv");
  ASSERT_TRUE(ca && cb);
  EXPECT_EQ(*ca, *cb);
  EXPECT_EQ(csv_rows(d / "t-yaml/sections.csv").size(), 40u);
  auto ra = read_file(d / "t-yaml/report.json");
  auto rb = read_file(d / "t-landxml/report.json");
  ASSERT_TRUE(ra && rb);
  const auto ja = nlohmann::json::parse(*ra), jb = nlohmann::json::parse(*rb);
  EXPECT_EQ(ja["counts"], jb["counts"]);
  for (const char* v : {"overbreak", "underbreak"}) EXPECT_NEAR(ja["volumes_m3"][v].get<double>(), jb["volumes_m3"][v].get<double>(), 1e-6) << v;
  EXPECT_EQ(jb["design"]["axis"], "landxml") << jb["design"].dump();
}

TEST_F(LandXmlDxfCli, SectionsDxfHoldsEveryRowOfSectionsCsvForDxflibAndEzdxf) {
  const auto& d = dir_->path();
  const auto dxf = d / "sections.dxf";
  const auto r = tunnel(arc_scan(), d / "landxml.yaml", d / "t-dxf", "--sections-dxf " + quote(dxf));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ASSERT_TRUE(std::filesystem::exists(dxf));
  const auto rows = csv_rows(d / "t-dxf/sections.csv");
  ASSERT_EQ(rows.size(), 40u);
  auto back = test::read_dxf_back(dxf);
  ASSERT_TRUE(back);
  for (const char* l : {"DESIGN", "AS_BUILT", "DEVIATION", "DEVIATION_VALUES", "SECTION_LABELS", "AXIS"}) EXPECT_EQ(back->layers.count(l), 1u) << l;
  EXPECT_EQ(back->on("DESIGN").size(), rows.size());
  // Section origins (axis crosses), in row order.
  std::vector<Eigen::Vector2d> origins;
  for (const auto& l : back->lines) {
    if (l.layer == "AXIS" && l.y1 == l.y2) origins.emplace_back(0.5 * (l.x1 + l.x2), l.y1);
  }
  ASSERT_EQ(origins.size(), rows.size());
  auto section_of = [&](double x, double y) {
    std::size_t best = 0;
    for (std::size_t k = 1; k < origins.size(); ++k) {
      if ((origins[k] - Eigen::Vector2d(x, y)).norm() < (origins[best] - Eigen::Vector2d(x, y)).norm()) best = k;
    }
    return best;
  };
  // As-built: every vertex's deviation (radius - 5 on the circle) lies within the row's extremes, and every
  // row with points has some.
  std::vector<std::size_t> vertices(rows.size(), 0);
  for (const auto* p : back->on("AS_BUILT")) {
    EXPECT_EQ(p->declared, p->vertices.size());
    const std::size_t k = section_of(p->vertices[0].x, p->vertices[0].y);
    const double over = std::stod(rows[k][4]), under = std::stod(rows[k][5]);
    for (const auto& v : p->vertices) {
      const double dev = (Eigen::Vector2d(v.x, v.y) - origins[k]).norm() - 5.0;
      EXPECT_LE(dev, over + 1e-4) << k;
      EXPECT_GE(dev, -under - 1e-4) << k;
    }
    vertices[k] += p->vertices.size();
  }
  for (std::size_t k = 0; k < rows.size(); ++k) {
    if (std::stoull(rows[k][2]) > 1000) {
      EXPECT_GT(vertices[k], 50u) << "row " << k;
    }
  }
  // Labels: three a row, with the row's numbers as sections.csv prints them.
  std::vector<std::string> labels;
  for (const auto& t : back->texts) {
    if (t.layer == "SECTION_LABELS") labels.push_back(t.text);
  }
  ASSERT_EQ(labels.size(), 3 * rows.size());
  for (std::size_t k = 0; k < rows.size(); ++k) {
    const auto& f = rows[k];
    EXPECT_EQ(labels[3 * k], fmt::format("CH {} - {}", f[0], f[1]));
    EXPECT_EQ(labels[3 * k + 1], fmt::format("POINTS {}  COVERAGE {} %  MEAN {}", f[2], f[3], f[6]));
    EXPECT_EQ(labels[3 * k + 2], fmt::format("MAX OVER {}  UNDER {}  AREA OVER {}  UNDER {} M2", f[4], f[5], f[7], f[8]));
  }
  EXPECT_NE(r.out.find("sections.dxf"), std::string::npos) << r.out;
  if (!test::have_ezdxf()) GTEST_SKIP() << "python3-ezdxf is not installed: dxflib's reader only";
  const auto e = test::ezdxf_summary(dxf);
  ASSERT_FALSE(e.contains("error")) << e.dump();
  std::vector<int> counts;
  for (const auto* p : back->on("AS_BUILT")) counts.push_back(static_cast<int>(p->vertices.size()));
  EXPECT_EQ(e["polylines"]["AS_BUILT"].get<std::vector<int>>(), counts);
  EXPECT_EQ(e["polylines"]["DESIGN"].size(), rows.size());
  EXPECT_EQ(e["texts"]["SECTION_LABELS"].get<std::vector<std::string>>(), labels);
}

// The tunnel step of a laser-scan plan writes the same DXF beside its sections.csv
// ({tunnel: {design, sections_dxf: sections.dxf}}); a path instead of a file name is refused.
TEST_F(LandXmlDxfCli, TheTunnelStepOfAPlanWritesTheSectionsDxfIntoItsResults) {
  const auto& d = dir_->path();
  const auto design = (test::source_dir() / "config/designs/example-circular.yaml").string();
  auto plan = [&](const std::string& dxf) {
    const auto file = d / "plan-dxf.yaml";
    test::write_text(file, fmt::format(R"(kind: laser_scan
settings: {{h_step_deg: 1.0, v_step_deg: 1.0}}
stations:
  - {{x: 19.2874, y: -4.1597, z: 54.9512, heading_deg: 67.5}}
processing:
  - tunnel: {{design: {}, sections_dxf: {}, no_mesh: true}}
)",
                                       design, dxf));
    return file;
  };
  const auto profile = test::source_dir() / "config/sim-tunnel.yaml";
  const auto r = test::run(cli() + " scan --profile " + quote(profile) + " --plan " + quote(plan("sections.dxf")) + " --quiet --out " + quote(d / "step-dxf"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto results = d / "step-dxf/results/tunnel";
  const auto rows = csv_rows(results / "sections.csv");
  auto back = test::read_dxf_back(results / "sections.dxf");
  ASSERT_TRUE(back);
  EXPECT_EQ(back->on("DESIGN").size(), rows.size());
  std::size_t labels = 0;
  for (const auto& t : back->texts) labels += t.layer == "SECTION_LABELS" ? 1 : 0;
  EXPECT_EQ(labels, 3 * rows.size());
  const auto bad = test::run(cli() + " scan --profile " + quote(profile) + " --plan " + quote(plan("../elsewhere.dxf")) + " --quiet --out " +
                             quote(d / "step-dxf-bad"));
  EXPECT_EQ(bad.exit_code, 2) << bad.err;
  EXPECT_NE(bad.err.find("a file name"), std::string::npos) << bad.err;
}

TEST_F(LandXmlDxfCli, AScanSimulatedOnAClothoidAlignmentMeetsTheTruth) {
  // Line, entry clothoid (40 m to R = 100 m), arc, under a +1.5 % / -1 % crest curve: the
  // simulator builds its walls from the LandXML axis and the tunnel's deviation matches its truth.
  const auto& d = dir_->path();
  const double R = 100.0, Ls = 40.0, th0 = 0.4;
  auto clothoid_end = [&](const Eigen::Vector2d& p, double a0, double k0, double k1) {
    return test::clothoid_by_simpson(p, a0, k0, (k1 - k0) / Ls, Ls, 60000);
  };
  std::string geom;
  Eigen::Vector2d p(1000.0, 2000.0);
  double th = th0;
  const Eigen::Vector2d p1 = p + 10.0 * Eigen::Vector2d(std::cos(th), std::sin(th));
  geom += fmt::format("        <Line><Start>{}</Start><End>{}</End></Line>\n", ne(p.x(), p.y()), ne(p1.x(), p1.y()));
  const Eigen::Vector2d p2 = clothoid_end(p1, th, 0.0, 1.0 / R);
  const Eigen::Vector2d pi1 = p1 + 30.0 * Eigen::Vector2d(std::cos(th), std::sin(th));
  geom += fmt::format("        <Spiral length=\"{}\" radiusStart=\"INF\" radiusEnd=\"{}\" rot=\"ccw\" spiType=\"clothoid\"><Start>{}</Start><PI>{}</PI><End>{}</End></Spiral>\n",
                      Ls, R, ne(p1.x(), p1.y()), ne(pi1.x(), pi1.y()), ne(p2.x(), p2.y()));
  th += Ls / (2 * R);
  const Eigen::Vector2d c = p2 + R * Eigen::Vector2d(-std::sin(th), std::cos(th));
  const double sweep = 0.1;
  const Eigen::Vector2d w = p2 - c;
  const Eigen::Vector2d p3 = c + Eigen::Vector2d(std::cos(sweep) * w.x() - std::sin(sweep) * w.y(), std::sin(sweep) * w.x() + std::cos(sweep) * w.y());
  geom += fmt::format("        <Curve rot=\"ccw\"><Start>{}</Start><Center>{}</Center><End>{}</End></Curve>\n", ne(p2.x(), p2.y()), ne(c.x(), c.y()),
                      ne(p3.x(), p3.y()));
  const double total = 10.0 + Ls + R * sweep;
  test::write_text(d / "spiral.xml", lx_document(geom, fmt::format("        <PVI>0 300</PVI>\n        <ParaCurve length=\"30\">40 300.6</ParaCurve>\n"
                                                                   "        <PVI>{} {}</PVI>\n",
                                                                   total, 300.6 - 0.01 * (total - 40.0))));
  test::write_text(d / "spiral.yaml", std::string("units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: spiral.xml}\n") + kProfile);
  const auto sim = simulate(d, d / "spiral.yaml", "spiral-scan", 15.0, 45.0, 0.8);
  ASSERT_EQ(sim.exit_code, 0) << sim.err;
  const auto r = test::run(cli() + " tunnel " + quote(d / "spiral-scan/scan.ply") + " --design " + quote(d / "spiral-scan/design.yaml") + " --truth " +
                           quote(d / "spiral-scan/truth.ply") + " --no-mesh --json --out " + quote(d / "t-spiral"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto rep = nlohmann::json::parse(r.out);
  const auto& t = rep["truth"];
  EXPECT_GE(t["clutter_recall_pct"].get<double>(), 99.0) << t.dump(2);
  EXPECT_GE(t["wall_retention_pct"].get<double>(), 99.0) << t.dump(2);
  EXPECT_LE(t["deviation_error"]["rms_m"].get<double>(), 1.5 * 0.003) << t.dump(2);
  EXPECT_GT(rep["counts"]["model_filter_kept"].get<double>(), 0.5 * rep["counts"]["input"].get<double>()) << rep["counts"].dump();
}

TEST_F(LandXmlDxfCli, BadLandXmlAndDxfOptionsExitTwoNamingTheFileAndTheElement) {
  const auto& d = dir_->path();
  auto refused = [&](const std::string& design_text, const std::string& xml, const std::vector<std::string>& expect, const std::string& extra = "") {
    test::write_text(d / "bad.xml", xml);
    test::write_text(d / "bad.yaml", design_text);
    const auto r = tunnel(d / "unread.ply", d / "bad.yaml", d / "t-bad", extra);  // refused before the cloud is read
    EXPECT_EQ(r.exit_code, 2) << r.err;
    for (const auto& e : expect) EXPECT_NE(r.err.find(e), std::string::npos) << r.err;
    EXPECT_FALSE(std::filesystem::exists(d / "t-bad/sections.csv"));
  };
  const std::string lxd = std::string("units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: bad.xml, alignment: Tunnel}\n") + kProfile;
  const std::string line = "        <Line><Start>0 0</Start><End>0 40</End></Line>\n";
  const std::string flat = "        <PVI>0 50</PVI>\n        <PVI>40 50</PVI>\n";
  auto with_name = lx_document(line, flat);
  with_name.replace(with_name.find("\"Tunnel\""), 8, "\"Other\"");
  refused(lxd, with_name, {"bad.yaml:3", "bad.xml", "no Alignment named 'Tunnel'", "'Other'"});
  refused(lxd, lx_document(line + "        <Chain>1 2</Chain>\n", flat), {"bad.xml:8: Chain: unknown element in CoordGeom"});
  refused(lxd, lx_document(line + "        <Line><Start>0.2 40</Start><End>0 80</End></Line>\n", flat), {"bad.xml:8: Line: discontinuous chain"});
  refused(lxd, lx_document(line + "        <Spiral length=\"0\" radiusStart=\"INF\" radiusEnd=\"100\" rot=\"cw\"><Start>0 40</Start></Spiral>\n", flat),
          {"bad.xml:8: Spiral: length must be positive"});
  refused(lxd, "<LandXML><Alignments>", {"bad.xml:1: not well-formed XML"});
  refused(std::string("units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: none.xml}\n") + kProfile, "", {"none.xml", "cannot read"});
  refused(*read_file(d / "yaml.yaml"), "", {"--sections-dxf", "does not exist"},
          "--sections-dxf " + quote(d / "no-such-folder" / "s.dxf"));
}
