// SPDX-License-Identifier: GPL-3.0-or-later
// Tunnel axes from LandXML 1.2 alignments (models/landxml.hpp), on LandXML files the tests write, checked
// against closed forms: the clothoid from tabulated Fresnel integrals (A&S table 7.7) to well under 1 mm
// over 500 m, arcs, lines, grades and a parabolic vertical curve; the foot of a point and its profile
// coordinates; the same design as YAML and as LandXML; bad input naming the file and the element.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <random>

#include <fmt/format.h>

#include "lithoscan/core/config.hpp"
#include "lithoscan/models/landxml.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "test_landxml_support.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

constexpr double kPi = std::numbers::pi;

// A slow reference for the Fresnel integrals: composite Simpson's rule with 200000 panels.
std::pair<double, double> simpson_fresnel(double t) {
  const int n = 200000;
  const double h = t / n;
  double c = 0, s = 0;
  for (int i = 0; i <= n; ++i) {
    const double x = i * h, w = (i == 0 || i == n) ? 1.0 : (i % 2 ? 4.0 : 2.0);
    c += w * std::cos(0.5 * kPi * x * x);
    s += w * std::sin(0.5 * kPi * x * x);
  }
  return {c * h / 3.0, s * h / 3.0};
}

// "northing easting" of a plan point (x = easting, y = northing).
std::string ne(const Eigen::Vector2d& p) { return fmt::format("{:.9f} {:.9f}", p.y(), p.x()); }

std::string landxml(const std::string& coord_geom, const std::string& profile, const std::string& name = "A1", double sta_start = 0.0) {
  return fmt::format(R"(<?xml version="1.0" encoding="UTF-8"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
  <Units><Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="decimal degrees"/></Units>
  <Alignments name="test">
    <Alignment name="{}" staStart="{}">
      <CoordGeom>
{}      </CoordGeom>
      <Profile name="{}">
        <ProfAlign name="FG">
{}        </ProfAlign>
      </Profile>
    </Alignment>
  </Alignments>
</LandXML>
)",
                     name, sta_start, coord_geom, name, profile);
}

std::string flat_profile(double sta0, double sta1, double z) {
  return fmt::format("          <PVI>{} {}</PVI>\n          <PVI>{} {}</PVI>\n", sta0, z, sta1, z);
}

void write(const std::filesystem::path& f, const std::string& text) {
  std::ofstream out(f);
  out << text;
}

Eigen::Vector2d rot(double a, const Eigen::Vector2d& v) {
  return {std::cos(a) * v.x() - std::sin(a) * v.y(), std::sin(a) * v.x() + std::cos(a) * v.y()};
}

// Tabulated Fresnel integrals (A&S table 7.7; also DLMF 7.3).
constexpr double kC1 = 0.7798934003768228, kS1 = 0.4382591473903548;
constexpr double kC05 = 0.4923442258714464, kS05 = 0.0647324328599300;

}  // namespace

TEST(Fresnel, MatchesTheTablesAndASlowReferenceOnEveryBranch) {
  auto [c1, s1] = fresnel_cs(1.0);
  EXPECT_NEAR(c1, kC1, 1e-13);
  EXPECT_NEAR(s1, kS1, 1e-13);
  auto [c05, s05] = fresnel_cs(0.5);
  EXPECT_NEAR(c05, kC05, 1e-13);
  EXPECT_NEAR(s05, kS05, 1e-13);
  // Series, quadrature and asymptotic branches and their borders; C and S are odd.
  for (double t : {0.1, 1.7, 2.4999, 2.5001, 3.3, 4.9999, 5.0001, 7.5, 12.0}) {
    const auto [rc, rs] = simpson_fresnel(t);
    const auto [c, s] = fresnel_cs(t);
    EXPECT_NEAR(c, rc, 1e-11) << t;
    EXPECT_NEAR(s, rs, 1e-11) << t;
    const auto [nc, ns] = fresnel_cs(-t);
    EXPECT_EQ(nc, -c);
    EXPECT_EQ(ns, -s);
  }
  EXPECT_NEAR(fresnel_cs(1e4).first, 0.5, 1e-4);
}

// Line 100 m east, a clothoid of 500 m from the straight to R = 500/pi (A^2 = R L, so its end is at
// tau = L / (A sqrt(pi)) = 1), then an arc of 100 m on that radius: the spiral's points at tau = 0.5 and 1
// are A sqrt(pi) (C(tau), S(tau)) = 500 (C, S) in the frame of its start tangent.
class LandXmlClothoid : public ::testing::TestWithParam<int> {};

TEST_P(LandXmlClothoid, AClothoidOf500mLiesOnItsFresnelClosedFormAndTheArcAfterIt) {
  const int sigma = GetParam();  // +1 ccw, -1 cw
  test::TempDir dir;
  const double heading = 0.3;  // rad from east
  const Eigen::Vector2d p0(650000.0, 5100000.0);
  const Eigen::Vector2d dir0(std::cos(heading), std::sin(heading));
  const Eigen::Vector2d ts = p0 + 100.0 * dir0;
  const double L = 500.0, R = L / kPi;
  auto local = [&](double c, double s) -> Eigen::Vector2d { return ts + rot(heading, Eigen::Vector2d(500.0 * c, sigma * 500.0 * s)); };
  const Eigen::Vector2d sc = local(kC1, kS1);
  const double theta_sc = heading + sigma * L / (2 * R);  // = heading + sigma pi/2
  const Eigen::Vector2d center = sc + R * Eigen::Vector2d(-std::sin(theta_sc), std::cos(theta_sc)) * sigma;
  const double arc = 100.0;
  const Eigen::Vector2d cs = center + rot(sigma * arc / R, sc - center);
  const std::string rot_s = sigma > 0 ? "ccw" : "cw";
  const std::string geom = fmt::format(
      "        <Line length=\"100\"><Start>{}</Start><End>{}</End></Line>\n"
      "        <Spiral length=\"{}\" radiusStart=\"INF\" radiusEnd=\"{:.12f}\" rot=\"{}\" spiType=\"clothoid\"><Start>{}</Start><PI>{}</PI>"
      "<End>{}</End></Spiral>\n"
      "        <Curve rot=\"{}\" radius=\"{:.12f}\"><Start>{}</Start><Center>{}</Center><End>{}</End></Curve>\n",
      ne(p0), ne(ts), L, R, rot_s, ne(ts), ne(ts + 300.0 * dir0), ne(sc), rot_s, R, ne(sc), ne(center), ne(cs));
  write(dir.path() / "a.xml", landxml(geom, flat_profile(0, 700, 120.0)));
  auto ax = LandXmlAxis::load(dir.path() / "a.xml", {});
  ASSERT_TRUE(ax) << ax.error().message;
  ASSERT_EQ(ax->elements().size(), 3u);
  EXPECT_NEAR(ax->length(), 100.0 + L + arc, 1e-6);
  // Line.
  EXPECT_NEAR((ax->plan(40.0).p - (p0 + 40.0 * dir0)).norm(), 0.0, 1e-9);
  // Clothoid: tau = 0.5 at u = 250, tau = 1 at u = 500; the heading u^2 / (2 R L) to the left or right.
  const double d05 = (ax->plan(100.0 + 250.0).p - local(kC05, kS05)).norm();
  const double d1 = (ax->plan(100.0 + 500.0 - 1e-9).p - sc).norm();
  EXPECT_LT(d05, 1e-6);
  EXPECT_LT(d1, 1e-6);
  for (double u : {0.0, 77.0, 250.0, 499.0}) {
    EXPECT_NEAR(ax->plan(100.0 + u).theta, heading + sigma * u * u / (2 * R * L), 1e-10) << u;  // PI printed to 1 nm
    EXPECT_NEAR(ax->plan(100.0 + u).kappa, sigma * u / (R * L), 1e-12) << u;
  }
  // Every metre of the clothoid against the slow reference of the same closed form.
  const double a_sqrt_pi = std::sqrt(kPi * R * L);
  double worst = 0;
  for (double u = 0; u <= L; u += 25.0) {
    const auto [c, s] = simpson_fresnel(u / a_sqrt_pi);
    worst = std::max(worst, (ax->plan(100.0 + u).p - local(c, s)).norm());
  }
  EXPECT_LT(worst, 1e-6) << "m over 500 m (the issue asks 1 mm)";
  // Arc: on the circle, at angle arc / R from the spiral's end.
  for (double u : {0.0, 33.0, 100.0}) {
    const Eigen::Vector2d expect = center + rot(sigma * u / R, sc - center);
    EXPECT_LT((ax->plan(600.0 + u).p - expect).norm(), 1e-6) << u;
    EXPECT_NEAR(ax->plan(600.0 + u).theta, theta_sc + sigma * u / R, 1e-9);
  }
  // Beyond the ends: along the end tangents.
  EXPECT_LT((ax->plan(-10.0).p - (p0 - 10.0 * dir0)).norm(), 1e-9);
  const double th_end = theta_sc + sigma * arc / R;
  EXPECT_LT((ax->plan(710.0).p - (cs + 10.0 * Eigen::Vector2d(std::cos(th_end), std::sin(th_end)))).norm(), 1e-6);
}

INSTANTIATE_TEST_SUITE_P(BothTurns, LandXmlClothoid, ::testing::Values(1, -1));

TEST(LandXml, ASpiralBetweenTwoArcsMatchesDirectIntegrationOfItsCurvature) {
  // Curvature from 1/300 to 1/800 (a clothoid that starts on an arc, c < 0): its points against
  // int exp(i theta(u)) du by Simpson with 1 mm panels.
  test::TempDir dir;
  const double k0 = 1.0 / 300.0, k1 = 1.0 / 800.0, L = 120.0, th0 = -1.1;
  const Eigen::Vector2d p0(100.0, 200.0);
  auto ref = [&](double u) { return test::clothoid_by_simpson(p0, th0, k0, (k1 - k0) / L, u, static_cast<int>(u / 0.001)); };
  const std::string geom = fmt::format(
      "        <Spiral length=\"{}\" radiusStart=\"300\" radiusEnd=\"800\" rot=\"ccw\"><Start>{}</Start><PI>{}</PI><End>{}</End></Spiral>\n", L,
      ne(p0), ne(p0 + 50.0 * Eigen::Vector2d(std::cos(th0), std::sin(th0))), ne(ref(L)));
  write(dir.path() / "s.xml", landxml(geom, flat_profile(0, L, 0.0)));
  auto ax = LandXmlAxis::load(dir.path() / "s.xml", {});
  ASSERT_TRUE(ax) << ax.error().message;
  for (double u : {1.0, 17.3, 60.0, 119.0, 120.0}) EXPECT_LT((ax->plan(u).p - ref(u)).norm(), 1e-7) << u;
}

TEST(LandXml, GradesAndAParabolicVerticalCurveFollowTheirClosedForms) {
  // +2 % to -2 % through a ParaCurve of 200 m at station 1500 (elevation 110): z = z_BVC + g1 x + (g2 - g1) x^2 / (2L),
  // the middle ordinate (g2 - g1) L / 8 = -1 m below the PVI.
  test::TempDir dir;
  const std::string geom = "        <Line><Start>0 0</Start><End>0 1000</End></Line>\n";
  const std::string prof = "          <PVI>1000 100</PVI>\n          <ParaCurve length=\"200\">1500 110</ParaCurve>\n          <PVI>2000 100</PVI>\n";
  write(dir.path() / "v.xml", landxml(geom, prof, "V", 1000.0));
  auto ax = LandXmlAxis::load(dir.path() / "v.xml", {});
  ASSERT_TRUE(ax) << ax.error().message;
  EXPECT_DOUBLE_EQ(ax->station_start(), 1000.0);
  auto z = [&](double station) { return ax->height(station - 1000.0); };
  EXPECT_NEAR(z(1100).z, 102.0, 1e-12);
  EXPECT_NEAR(z(1100).dz, 0.02, 1e-12);
  EXPECT_NEAR(z(1400).z, 108.0, 1e-12);   // BVC
  EXPECT_NEAR(z(1500).z, 109.0, 1e-12);   // the PVI less the middle ordinate
  EXPECT_NEAR(z(1500).dz, 0.0, 1e-12);
  EXPECT_NEAR(z(1600).z, 108.0, 1e-12);   // EVC
  for (double x : {13.0, 77.0, 150.0}) {
    EXPECT_NEAR(z(1400 + x).z, 108.0 + 0.02 * x - 0.04 * x * x / 400.0, 1e-12) << x;
    EXPECT_NEAR(z(1400 + x).ddz, -0.04 / 200.0, 1e-15);
  }
  EXPECT_NEAR(z(1900).z, 102.0, 1e-12);
  // The frame: the axis point and its tangent tilted by the grade.
  const auto f = ax->frame(100.0);
  EXPECT_LT((f.origin - Eigen::Vector3d(100.0, 0.0, 102.0)).norm(), 1e-12);  // "0 100" = northing 0, easting 100
  EXPECT_LT((f.t - Eigen::Vector3d(1.0, 0.0, 0.02).normalized()).norm(), 1e-12);
  EXPECT_NEAR(f.v.dot(f.t), 0.0, 1e-12);
  EXPECT_NEAR(f.l.z(), 0.0, 1e-12);
}

TEST(LandXml, LocalInvertsTheFrameOnSpiralsArcsAndVerticalCurves) {
  // A line, an entry clothoid, an arc, an exit clothoid and a line, under a crest and a sag curve; every
  // point C(h) + x l + y v within 8 m of the axis comes back as (h, x, y).
  test::TempDir dir;
  const double R = 250.0, Ls = 80.0;
  // Build the chain with the library's own plan evaluation for the stated ends (the ends are checked separately above).
  std::string geom;
  Eigen::Vector2d p(500.0, 800.0);
  double th = 0.7;
  auto dir_of = [](double a) { return Eigen::Vector2d(std::cos(a), std::sin(a)); };
  geom += fmt::format("        <Line><Start>{}</Start><End>{}</End></Line>\n", ne(p), ne(p + 60.0 * dir_of(th)));
  p += 60.0 * dir_of(th);
  // Entry spiral, integrated here by Simpson for its End.
  auto spiral_end = [](const Eigen::Vector2d& q, double a0, double ka, double kb, double len) {
    return test::clothoid_by_simpson(q, a0, ka, (kb - ka) / len, len, 100000);
  };
  Eigen::Vector2d e1 = spiral_end(p, th, 0.0, 1.0 / R, Ls);
  geom += fmt::format("        <Spiral length=\"{}\" radiusStart=\"INF\" radiusEnd=\"{}\" rot=\"ccw\"><Start>{}</Start><PI>{}</PI><End>{}</End></Spiral>\n",
                      Ls, R, ne(p), ne(p + 40.0 * dir_of(th)), ne(e1));
  th += Ls / (2 * R);
  p = e1;
  const Eigen::Vector2d c = p + R * Eigen::Vector2d(-std::sin(th), std::cos(th));
  const double sweep = 0.4;
  const Eigen::Vector2d e2 = c + rot(sweep, p - c);
  geom += fmt::format("        <Curve rot=\"ccw\"><Start>{}</Start><Center>{}</Center><End>{}</End></Curve>\n", ne(p), ne(c), ne(e2));
  th += sweep;
  p = e2;
  const Eigen::Vector2d e3 = spiral_end(p, th, 1.0 / R, 0.0, Ls);
  geom += fmt::format("        <Spiral length=\"{}\" radiusStart=\"{}\" radiusEnd=\"INF\" rot=\"ccw\"><Start>{}</Start><End>{}</End></Spiral>\n", Ls, R,
                      ne(p), ne(e3));
  th += Ls / (2 * R);
  p = e3;
  geom += fmt::format("        <Line><Start>{}</Start><End>{}</End></Line>\n", ne(p), ne(p + 50.0 * dir_of(th)));
  const double total = 60 + 2 * Ls + R * sweep + 50;
  const std::string prof = fmt::format(
      "          <PVI>0 40</PVI>\n          <ParaCurve length=\"60\">90 41.8</ParaCurve>\n          <ParaCurve length=\"80\">200 39.6</ParaCurve>\n"
      "          <PVI>{} 40</PVI>\n",
      total + 1.0);
  write(dir.path() / "c.xml", landxml(geom, prof));
  auto ax = LandXmlAxis::load(dir.path() / "c.xml", {});
  ASSERT_TRUE(ax) << ax.error().message;
  EXPECT_NEAR(ax->length(), total, 1e-6);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> hs(0.0, total), xy(-8.0, 8.0);
  double worst_h = 0, worst_xy = 0;
  for (int i = 0; i < 3000; ++i) {
    const double h = hs(rng), x = xy(rng), y = xy(rng);
    const auto f = ax->frame(h);
    const Eigen::Vector3d q = f.origin + x * f.l + y * f.v;
    const auto loc = ax->local(q);
    worst_h = std::max(worst_h, std::fabs(loc.s - h));
    worst_xy = std::max({worst_xy, std::fabs(loc.x - x), std::fabs(loc.y - y)});
  }
  EXPECT_LT(worst_h, 1e-7);
  EXPECT_LT(worst_xy, 1e-7);
  // The heading is continuous across every joint (the chain is tangent).
  for (const auto& e : ax->elements()) {
    if (e.h0 == 0) continue;
    EXPECT_NEAR(ax->plan(e.h0 - 1e-7).theta, ax->plan(e.h0 + 1e-7).theta, 1e-6) << e.line;
  }
}

TEST(LandXml, TheSameAxisAsYamlAndAsLandXmlLocatesEveryPointAlike) {
  // A flat circular arc: YAML curved (start, heading, radius, length) and a LandXML Curve from the same numbers.
  test::TempDir dir;
  const Eigen::Vector2d start(100.0, 200.0);
  const double heading = 30.0 * kPi / 180.0, R = 150.0, len = 40.0;
  const Eigen::Vector2d c = start + R * Eigen::Vector2d(-std::sin(heading), std::cos(heading));
  const Eigen::Vector2d end = c + rot(len / R, start - c);
  write(dir.path() / "arc.xml",
        landxml(fmt::format("        <Curve rot=\"ccw\" radius=\"{}\" length=\"{}\"><Start>{}</Start><Center>{}</Center><End>{}</End></Curve>\n", R,
                            len, ne(start), ne(c), ne(end)),
                flat_profile(0, len, 50.0)));
  const std::string profile = "profile: {type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: true}\n";
  write(dir.path() / "yaml.yaml", "units: m\nallowable_error_m: 0.15\naxis: {type: curved, start: [100, 200, 50], heading_deg: 30, radius_m: 150, length_m: 40}\n" + profile);
  write(dir.path() / "lx.yaml", "units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: arc.xml}\n" + profile);
  auto a = load_tunnel_design(dir.path() / "yaml.yaml");
  ASSERT_TRUE(a) << a.error().message;
  auto b = load_tunnel_design(dir.path() / "lx.yaml");
  ASSERT_TRUE(b) << b.error().message;
  EXPECT_EQ(b->axis.type(), TunnelAxis::Type::landxml);
  EXPECT_STREQ(b->axis.type_name(), "landxml");
  EXPECT_NEAR(a->length(), b->length(), 1e-9);
  EXPECT_NE(b->to_yaml().find("type: landxml"), std::string::npos);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> s(0.2, 39.8), xy(-6.0, 6.0);  // beyond the ends a curved axis continues its circle, LandXML its tangent
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3d p = a->axis.point(s(rng), xy(rng), xy(rng));
    const auto da = a->locate(p), db = b->locate(p);
    ASSERT_NEAR(da.s, db.s, 1e-9);
    ASSERT_NEAR(da.x, db.x, 1e-9);
    ASSERT_NEAR(da.y, db.y, 1e-9);
    ASSERT_NEAR(da.deviation, db.deviation, 1e-9);
    ASSERT_EQ(da.measurable(), db.measurable());
  }
  EXPECT_NEAR(b->axis.lipschitz(5.0), a->axis.lipschitz(5.0), 1e-12);
}

TEST(LandXml, TheStationStartIsTheReportedChainageAndTheOriginIsSubtracted) {
  test::TempDir dir;
  write(dir.path() / "l.xml", landxml("        <Line><Start>5100000 650000</Start><End>5100030 650040</End></Line>\n",
                                      flat_profile(2000, 2050, 512.0), "Main", 2000.0));
  write(dir.path() / "d.yaml",
        "units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: l.xml, alignment: Main, prof_align: FG, origin: [650000, 5100000, 500]}\n"
        "profile: {type: circular, radius_m: 4.0}\n");
  auto d = load_tunnel_design(dir.path() / "d.yaml");
  ASSERT_TRUE(d) << d.error().message;
  EXPECT_DOUBLE_EQ(d->chainage_offset_m, 2000.0);
  EXPECT_NEAR(d->length(), 50.0, 1e-12);
  EXPECT_LT((d->axis.frame(0).origin - Eigen::Vector3d(0, 0, 12)).norm(), 1e-12);
  EXPECT_LT((d->axis.frame(50).origin - Eigen::Vector3d(40, 30, 12)).norm(), 1e-9);
  const auto p = d->locate({20.0 + 0.6 * 4.2, 15.0 - 0.8 * 4.2, 12.0});  // 4.2 m to the right of chainage 25
  EXPECT_NEAR(p.s, 25.0, 1e-9);
  EXPECT_NEAR(p.x, 4.2, 1e-9);
  EXPECT_NEAR(p.deviation, 0.2, 1e-9);
}

struct BadLandXml {
  const char* what;
  std::string geom;
  std::string profile;
  std::string axis_extra;
  std::vector<std::string> expect;  // fragments of the message
};
void PrintTo(const BadLandXml& c, std::ostream* os) { *os << c.what; }

class LandXmlBad : public ::testing::TestWithParam<BadLandXml> {};

TEST_P(LandXmlBad, IsRefusedWithTheFileAndTheElement) {
  const auto& c = GetParam();
  test::TempDir dir;
  write(dir.path() / "bad.xml", landxml(c.geom, c.profile));
  write(dir.path() / "d.yaml",
        "units: m\nallowable_error_m: 0.15\naxis: {type: landxml, file: bad.xml" + c.axis_extra + "}\nprofile: {type: circular, radius_m: 4.0}\n");
  auto d = load_tunnel_design(dir.path() / "d.yaml");
  ASSERT_FALSE(d) << c.what;
  EXPECT_EQ(exit_code(d.error().code), 2) << d.error().message;
  EXPECT_NE(d.error().message.find("d.yaml:3"), std::string::npos) << d.error().message;
  EXPECT_NE(d.error().message.find("bad.xml"), std::string::npos) << d.error().message;
  for (const auto& e : c.expect) EXPECT_NE(d.error().message.find(e), std::string::npos) << c.what << ": " << d.error().message;
}

const std::string kLine = "        <Line><Start>0 0</Start><End>0 100</End></Line>\n";
const std::string kFlat = "          <PVI>0 10</PVI>\n          <PVI>100 10</PVI>\n";

INSTANTIATE_TEST_SUITE_P(
    Cases, LandXmlBad,
    ::testing::Values(
        BadLandXml{"missing alignment", kLine, kFlat, ", alignment: Tunnel", {"no Alignment named 'Tunnel'", "'A1'"}},
        BadLandXml{"unknown element", kLine + "        <IrregularLine><Start>0 100</Start><End>0 200</End></IrregularLine>\n", kFlat, "",
                   {"IrregularLine", ":8:", "unknown element in CoordGeom"}},
        BadLandXml{"discontinuous chain", kLine + "        <Line><Start>0.5 100</Start><End>0 200</End></Line>\n", kFlat, "",
                   {"Line", ":8:", "discontinuous chain", "0.5000 m", "Line (line 7)"}},
        BadLandXml{"spiral of zero length",
                   kLine + "        <Spiral length=\"0\" radiusStart=\"INF\" radiusEnd=\"300\" rot=\"cw\"><Start>0 100</Start><End>0 100</End></Spiral>\n",
                   kFlat, "", {"Spiral", ":8:", "length must be positive"}},
        BadLandXml{"spiral ending off its End",
                   kLine + "        <Spiral length=\"50\" radiusStart=\"INF\" radiusEnd=\"300\" rot=\"cw\"><Start>0 100</Start><End>0 150</End></Spiral>\n",
                   kFlat, "", {"Spiral", "ends", "from End"}},
        BadLandXml{"curve whose End is off its circle",
                   kLine + "        <Curve rot=\"cw\"><Start>0 100</Start><Center>-100 100</Center><End>-90 200</End></Curve>\n", kFlat, "",
                   {"Curve", "not one circle"}},
        BadLandXml{"no profile", kLine, "", "", {"ProfAlign", "needs at least two PVI"}},
        BadLandXml{"unknown profile element", kLine, "          <PVI>0 10</PVI>\n          <CircCurve length=\"20\">50 12</CircCurve>\n          <PVI>100 10</PVI>\n", "",
                   {"CircCurve", "supported: PVI, ParaCurve"}},
        BadLandXml{"profile too short", kLine, "          <PVI>0 10</PVI>\n          <PVI>60 10</PVI>\n", "", {"covers stations 0 to 60"}},
        BadLandXml{"bad number", "        <Line><Start>0 zero</Start><End>0 100</End></Line>\n", kFlat, "", {"Start", "northing easting"}}));

TEST(LandXml, MissingAndMalformedFilesAreRefusedByName) {
  test::TempDir dir;
  auto missing = LandXmlAxis::load(dir.path() / "none.xml", {});
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.error().message.find("none.xml"), std::string::npos);
  write(dir.path() / "broken.xml", "<LandXML><Alignments><Alignment name=\"a\">\n<CoordGeom>\n</Alignment></LandXML>\n");
  auto broken = LandXmlAxis::load(dir.path() / "broken.xml", {});
  ASSERT_FALSE(broken);
  EXPECT_EQ(exit_code(broken.error().code), 2);
  EXPECT_NE(broken.error().message.find("broken.xml:3: not well-formed XML"), std::string::npos) << broken.error().message;
  write(dir.path() / "two.xml", "<LandXML><Alignments><Alignment name=\"a\"/><Alignment name=\"b\"/></Alignments></LandXML>\n");
  auto two = LandXmlAxis::load(dir.path() / "two.xml", {});
  ASSERT_FALSE(two);
  EXPECT_NE(two.error().message.find("holds 2 alignments ('a', 'b')"), std::string::npos) << two.error().message;
}

TEST(LandXml, TheShippedExampleDesignLoadsWithItsStationsAndTangentChain) {
  auto d = load_tunnel_design(test::source_dir() / "config/designs/example-landxml.yaml");
  ASSERT_TRUE(d) << d.error().message;
  const auto* ax = d->axis.landxml_alignment();
  ASSERT_NE(ax, nullptr);
  EXPECT_DOUBLE_EQ(d->chainage_offset_m, 1000.0);
  EXPECT_NEAR(d->length(), 80.0, 1e-9);
  ASSERT_EQ(ax->elements().size(), 3u);
  EXPECT_LT(d->axis.frame(0.0).origin.norm(), 1e-9);  // the origin is subtracted
  EXPECT_NEAR(ax->plan(0.0).theta, kPi / 3.0, 1e-6);
  EXPECT_NEAR(ax->plan(60.0).theta, kPi / 3.0 + 40.0 / 300.0, 1e-6);  // the clothoid turns L / 2R
  EXPECT_NEAR(ax->plan(70.0).kappa, 1.0 / 150.0, 1e-8);  // the radius of 4-decimal points
  // The arc's stated End (northing 1071.7357, easting 2034.7817, 4 decimals) is where the chain ends.
  EXPECT_LT((ax->plan(80.0).p - Eigen::Vector2d(34.7817, 71.7357)).norm(), 2e-4);
  EXPECT_NEAR(d->axis.frame(40.0).origin.z(), 0.48 - 0.5 * 0.02 * 15.0 * 15.0 / 30.0, 1e-9);  // the PVI less the middle ordinate
}
