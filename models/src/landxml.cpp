// SPDX-License-Identifier: GPL-3.0-or-later
// LandXML 1.2 alignments as tunnel axes (models/landxml.hpp). The element semantics follow the LandXML
// 1.2 schema (LandXML-1.2.xsd: Alignment, CoordGeom, Line, Curve, Spiral, Profile, ProfAlign, PVI,
// ParaCurve); the clothoid is evaluated from the Fresnel integrals, formulas cited at each function.
#include "lithoscan/models/landxml.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numbers>
#include <sstream>

#include <fmt/format.h>
#include <pugixml.hpp>

#include "lithoscan/core/files.hpp"

namespace lithoscan {
namespace {

constexpr double kLxPi = std::numbers::pi;
constexpr double kLxTwoPi = 2.0 * std::numbers::pi;

// 8-point Gauss-Legendre nodes and weights on [-1, 1] (A&S table 25.4).
constexpr double kGlNode[8] = {-0.9602898564975363, -0.7966664774136267, -0.5255324099163290, -0.1834346424956498,
                               0.1834346424956498,  0.5255324099163290,  0.7966664774136267,  0.9602898564975363};
constexpr double kGlWeight[8] = {0.1012285362903763, 0.2223810344533745, 0.3137066458778873, 0.3626837833783620,
                                 0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763};

// Power series, A&S 7.3.11 and 7.3.13: with z = pi t^2 / 2 and p_k = z^k / k!,
// C(t) = t sum_{n} (-1)^n p_{2n} / (4n + 1), S(t) = t sum_{n} (-1)^n p_{2n+1} / (4n + 3).
std::pair<double, double> lx_fresnel_series(double t) {
  const double z = 0.5 * kLxPi * t * t;
  double p = 1.0, c = 0.0, s = 0.0;
  for (int k = 0; k < 200; ++k) {
    if (k > 0) p *= z / k;
    const double term = p / (2.0 * k + 1.0);
    const double sign = (k / 2) % 2 == 0 ? 1.0 : -1.0;
    if (k % 2 == 0) c += sign * term;
    else s += sign * term;
    if (k > z && term < 1e-18) break;
  }
  return {t * c, t * s};
}

// Asymptotic expansions, A&S 7.3.27 / 7.3.28 with 7.3.9 / 7.3.10: with w = pi t^2,
// pi t f = 1 + sum_{m>=1} (-1)^m (1 3 ... (4m-1)) / w^(2m), pi t g = sum_{m>=0} (-1)^m (1 3 ... (4m+1)) / w^(2m+1),
// C = 1/2 + f sin(pi t^2 / 2) - g cos(pi t^2 / 2), S = 1/2 - f cos(pi t^2 / 2) - g sin(pi t^2 / 2).
std::pair<double, double> lx_fresnel_asymptotic(double t) {
  const double w = kLxPi * t * t, w2 = w * w;
  double fs = 1.0, gs = 1.0 / w, fterm = 1.0, gterm = 1.0 / w;
  for (int m = 1; m < 60; ++m) {
    const double fn = -fterm * (4.0 * m - 3.0) * (4.0 * m - 1.0) / w2;
    const double gn = -gterm * (4.0 * m - 1.0) * (4.0 * m + 1.0) / w2;
    if (std::fabs(fn) > std::fabs(fterm) || std::fabs(gn) > std::fabs(gterm)) break;  // the series starts to diverge
    fs += fn;
    gs += gn;
    fterm = fn;
    gterm = gn;
    if (std::fabs(fn) < 1e-18 && std::fabs(gn) < 1e-18) break;
  }
  const double f = fs / (kLxPi * t), g = gs / (kLxPi * t);
  const double arg = 0.5 * kLxPi * t * t;
  const double sn = std::sin(arg), cs = std::cos(arg);
  return {0.5 + f * sn - g * cs, 0.5 - f * cs - g * sn};
}

}  // namespace

std::pair<double, double> fresnel_cs(double t) noexcept {
  const double a = std::fabs(t);
  const double sign = t < 0 ? -1.0 : 1.0;  // C and S are odd
  std::pair<double, double> r;
  if (a <= 2.5) {
    r = lx_fresnel_series(a);
  } else if (a >= 5.0) {
    r = lx_fresnel_asymptotic(a);
  } else {
    // C(a) + i S(a) = C(2.5) + i S(2.5) + int_2.5^a exp(i pi x^2 / 2) dx, in panels of at most 0.8 rad of phase.
    r = lx_fresnel_series(2.5);
    const int panels = static_cast<int>(std::ceil((a - 2.5) / 0.05));
    const double h = (a - 2.5) / panels;
    for (int k = 0; k < panels; ++k) {
      const double mid = 2.5 + (k + 0.5) * h;
      for (int g = 0; g < 8; ++g) {
        const double x = mid + 0.5 * h * kGlNode[g];
        const double ph = 0.5 * kLxPi * x * x;
        r.first += 0.5 * h * kGlWeight[g] * std::cos(ph);
        r.second += 0.5 * h * kGlWeight[g] * std::sin(ph);
      }
    }
  }
  return {sign * r.first, sign * r.second};
}

namespace {

// ---- evaluation of one element --------------------------------------------------------------------

double lx_heading(const PlanElement& e, double u) {
  const double c = e.length > 0 ? (e.kappa1 - e.kappa0) / e.length : 0.0;
  return e.theta0 + e.kappa0 * u + 0.5 * c * u * u;
}

// The clothoid in Fresnel form: with c = (kappa1 - kappa0) / L, theta(u) = theta0 + kappa0 u + c u^2 / 2
// = phi + (c / 2) (u + kappa0 / c)^2 with phi = theta0 - kappa0^2 / (2c); substituting
// u + kappa0 / c = a tau, a = sqrt(pi / |c|):
//   int_0^u exp(i theta) du' = a exp(i phi) [C(tau1) - C(tau0) + i sgn(c) (S(tau1) - S(tau0))],
// tau0 = kappa0 / (c a), tau1 = (u + kappa0 / c) / a (e.g. Meek & Walton, J. Comput. Appl. Math. 170 (2004)).
Eigen::Vector2d lx_spiral_fresnel(const PlanElement& e, double u) {
  const double c = (e.kappa1 - e.kappa0) / e.length;
  const double a = std::sqrt(kLxPi / std::fabs(c));
  const double phi = e.theta0 - e.kappa0 * e.kappa0 / (2.0 * c);
  const double tau0 = e.kappa0 / (c * a), tau1 = (u + e.kappa0 / c) / a;
  const auto [c0, s0] = fresnel_cs(tau0);
  const auto [c1, s1] = fresnel_cs(tau1);
  const double dc = c1 - c0, ds = (c > 0 ? 1.0 : -1.0) * (s1 - s0);
  return e.start + a * Eigen::Vector2d(std::cos(phi) * dc - std::sin(phi) * ds, std::sin(phi) * dc + std::cos(phi) * ds);
}

// int_0^d exp(i phi(x)) dx and exp(i phi(d)) for phi(x) = a x + b x^2 with |phi| <= 0.01 on [0, d] (d may be
// negative): the exponential's series to phi^4 integrated term by term (error below |d| phi^5 / 120, 1e-12 m).
std::pair<Eigen::Vector2d, Eigen::Vector2d> lx_small_turn(double a, double b, double d) {
  const double d2 = d * d, d3 = d2 * d, d4 = d3 * d, d5 = d4 * d, d6 = d5 * d, d7 = d6 * d, d8 = d7 * d, d9 = d8 * d;
  const double a2 = a * a, b2 = b * b;
  const double i1 = a * d2 / 2 + b * d3 / 3;
  const double i2 = a2 * d3 / 3 + a * b * d4 / 2 + b2 * d5 / 5;
  const double i3 = a2 * a * d4 / 4 + 3 * a2 * b * d5 / 5 + a * b2 * d6 / 2 + b2 * b * d7 / 7;
  const double i4 = a2 * a2 * d5 / 5 + 2 * a2 * a * b * d6 / 3 + 6 * a2 * b2 * d7 / 7 + a * b2 * b * d8 / 2 + b2 * b2 * d9 / 9;
  const double phi = a * d + b * d2, p2 = phi * phi;
  return {Eigen::Vector2d(d - i2 / 2 + i4 / 24, i1 - i3 / 6),
          Eigen::Vector2d(1 - p2 / 2 + p2 * p2 / 24, phi - phi * p2 / 6 + phi * p2 * p2 / 120)};
}

Eigen::Vector2d lx_rotate(const Eigen::Vector2d& dir, const Eigen::Vector2d& v) {
  return {dir.x() * v.x() - dir.y() * v.y(), dir.y() * v.x() + dir.x() * v.y()};
}

// Directions, centres and knots of an element whose kind, start, theta0, length and curvatures are set.
void lx_prepare(PlanElement& e) {
  e.dir0 = Eigen::Vector2d(std::cos(e.theta0), std::sin(e.theta0));
  if (e.kind == PlanElement::Kind::arc) e.center = e.start + Eigen::Vector2d(-e.dir0.y(), e.dir0.x()) / e.kappa0;
  if (e.kind != PlanElement::Kind::spiral) return;
  const double kmax = std::max(std::fabs(e.kappa0), std::fabs(e.kappa1));
  const double step = std::min(1.0, kmax > 0 ? 0.02 / kmax : 1.0);
  const int nk = std::max(2, static_cast<int>(std::ceil(e.length / step)) + 1);
  e.knot_step = e.length / (nk - 1);
  e.knots.resize(static_cast<std::size_t>(nk));
  e.knot_dirs.resize(static_cast<std::size_t>(nk));
  for (int k = 0; k < nk; ++k) {
    const double u = k * e.knot_step, th = lx_heading(e, u);
    e.knots[static_cast<std::size_t>(k)] = k == 0 ? e.start : lx_spiral_fresnel(e, u);
    e.knot_dirs[static_cast<std::size_t>(k)] = Eigen::Vector2d(std::cos(th), std::sin(th));
  }
}

PlanPoint lx_evaluate(const PlanElement& e, double u) {
  PlanPoint r;
  r.theta = lx_heading(e, u);
  switch (e.kind) {
    case PlanElement::Kind::line:
      r.p = e.start + u * e.dir0;
      r.dir = e.dir0;
      r.kappa = 0.0;
      break;
    case PlanElement::Kind::arc:
      r.dir = Eigen::Vector2d(std::cos(r.theta), std::sin(r.theta));
      r.p = e.center + Eigen::Vector2d(r.dir.y(), -r.dir.x()) / e.kappa0;
      r.kappa = e.kappa0;
      break;
    case PlanElement::Kind::spiral: {
      const double uc = std::clamp(u, 0.0, e.length);
      const auto n = static_cast<std::ptrdiff_t>(e.knots.size());
      const std::ptrdiff_t k = std::clamp<std::ptrdiff_t>(static_cast<std::ptrdiff_t>(std::lround(uc / e.knot_step)), 0, n - 1);
      const double uk = static_cast<double>(k) * e.knot_step;
      const double c = (e.kappa1 - e.kappa0) / e.length;
      const auto [integral, turn] = lx_small_turn(e.kappa0 + c * uk, 0.5 * c, u - uk);
      const Eigen::Vector2d& dk = e.knot_dirs[static_cast<std::size_t>(k)];
      r.p = e.knots[static_cast<std::size_t>(k)] + lx_rotate(dk, integral);
      r.dir = lx_rotate(dk, turn);
      r.kappa = e.kappa0 + c * uc;
      break;
    }
  }
  return r;
}

// ---- parsing --------------------------------------------------------------------------------------

struct LxSource {
  std::string file;
  std::string text;
  [[nodiscard]] int line_of(const pugi::xml_node& node) const {
    const auto off = static_cast<std::size_t>(std::max<std::ptrdiff_t>(0, node.offset_debug()));
    return 1 + static_cast<int>(std::count(text.begin(), text.begin() + static_cast<std::ptrdiff_t>(std::min(off, text.size())), '\n'));
  }
  template <typename... Args>
  [[nodiscard]] Error at(Errc code, const pugi::xml_node& node, fmt::format_string<Args...> f, Args&&... args) const {
    return Error{code, fmt::format("{}:{}: {}: {}", file, line_of(node), node.name(), fmt::format(f, std::forward<Args>(args)...))};
  }
};

Result<double> lx_number(const LxSource& src, const pugi::xml_node& node, const char* attr, bool required, double fallback = 0.0) {
  const auto a = node.attribute(attr);
  if (!a) {
    if (required) return fail(src.at(Errc::parse_error, node, "missing attribute '{}'", attr));
    return fallback;
  }
  const std::string v = a.value();
  if (v == "INF" || v == "inf" || v == "Inf" || v == "INFINITY") return std::numeric_limits<double>::infinity();
  char* end = nullptr;
  const double d = std::strtod(v.c_str(), &end);
  if (end == v.c_str() || *end != '\0' || std::isnan(d)) {
    return fail(src.at(Errc::parse_error, node, "attribute {}=\"{}\" is not a number", attr, v));
  }
  return d;
}

// A point child ("northing easting [elevation]") as (easting, northing).
Result<Eigen::Vector2d> lx_point(const LxSource& src, const pugi::xml_node& parent, const char* name, const Eigen::Vector3d& origin) {
  const auto n = parent.child(name);
  if (!n) return fail(src.at(Errc::parse_error, parent, "missing <{}> (a point \"northing easting\")", name));
  if (n.attribute("pntRef")) return fail(src.at(Errc::invalid_argument, n, "point references (pntRef) are not supported: give the coordinates"));
  std::istringstream in(n.child_value());
  double north = 0, east = 0;
  if (!(in >> north >> east) || !std::isfinite(north) || !std::isfinite(east)) {
    return fail(src.at(Errc::parse_error, n, "expected \"northing easting [elevation]\", got '{}'", std::string(n.child_value()).substr(0, 60)));
  }
  return Eigen::Vector2d(east - origin.x(), north - origin.y());
}

Result<int> lx_rotation(const LxSource& src, const pugi::xml_node& node) {
  const std::string rot = node.attribute("rot").value();
  if (rot == "ccw") return 1;
  if (rot == "cw") return -1;
  return fail(src.at(Errc::parse_error, node, "rot must be \"cw\" or \"ccw\" (got \"{}\")", rot));
}

double lx_wrap_positive(double a) {
  a = std::fmod(a, kLxTwoPi);
  return a < 0 ? a + kLxTwoPi : a;
}

std::string lx_describe(const PlanElement& e) {
  const char* kind = e.kind == PlanElement::Kind::line ? "Line" : e.kind == PlanElement::Kind::arc ? "Curve" : "Spiral";
  return fmt::format("{} (line {})", kind, e.line);
}

}  // namespace

Result<LandXmlAxis> LandXmlAxis::load(const std::filesystem::path& file, const Options& options) {
  LxSource src;
  src.file = file.string();
  auto text = read_file(file);
  if (!text) return fail(Errc::not_found, "{}: cannot read the LandXML file", src.file);
  src.text = std::move(*text);
  pugi::xml_document doc;
  const auto parsed = doc.load_buffer(src.text.data(), src.text.size(), pugi::parse_default | pugi::parse_ws_pcdata_single);
  if (!parsed) {
    const auto off = static_cast<std::size_t>(std::max<std::ptrdiff_t>(0, parsed.offset));
    const int line = 1 + static_cast<int>(std::count(src.text.begin(), src.text.begin() + static_cast<std::ptrdiff_t>(std::min(off, src.text.size())), '\n'));
    return fail(Errc::parse_error, "{}:{}: not well-formed XML: {}", src.file, line, parsed.description());
  }
  const auto root = doc.child("LandXML");
  if (!root) return fail(Errc::parse_error, "{}: not a LandXML file (no <LandXML> root element)", src.file);
  if (const auto imperial = root.child("Units").child("Imperial")) {
    return fail(src.at(Errc::invalid_argument, imperial, "only metric LandXML is supported (Units/Metric with linearUnit=\"meter\")"));
  }
  if (const auto metric = root.child("Units").child("Metric")) {
    const std::string unit = metric.attribute("linearUnit").value();
    if (!unit.empty() && unit != "meter") {
      return fail(src.at(Errc::invalid_argument, metric, "linearUnit \"{}\": only \"meter\" is supported", unit));
    }
  }
  // The alignment.
  std::vector<pugi::xml_node> all;
  std::string names;
  for (const auto& group : root.children("Alignments")) {
    for (const auto& a : group.children("Alignment")) {
      all.push_back(a);
      names += fmt::format("{}'{}'", names.empty() ? "" : ", ", a.attribute("name").value());
    }
  }
  pugi::xml_node al;
  if (options.alignment.empty()) {
    if (all.size() != 1) {
      return fail(Errc::invalid_argument, "{}: holds {} alignments ({}): name one (axis: alignment: NAME)", src.file, all.size(),
                  names.empty() ? "none" : names);
    }
    al = all.front();
  } else {
    for (const auto& a : all) {
      if (options.alignment == a.attribute("name").value()) al = a;
    }
    if (!al) return fail(Errc::not_found, "{}: no Alignment named '{}' (alignments: {})", src.file, options.alignment, names.empty() ? "none" : names);
  }
  LandXmlAxis ax;
  ax.file_ = src.file;
  ax.options_ = options;
  ax.options_.alignment = al.attribute("name").value();
  auto sta = lx_number(src, al, "staStart", false, 0.0);
  if (!sta) return fail(sta.error());
  ax.station_start_ = *sta;
  const auto geom = al.child("CoordGeom");
  if (!geom) return fail(src.at(Errc::parse_error, al, "'{}' has no CoordGeom (the plan geometry)", ax.options_.alignment));
  const double tol = options.tolerance_m;
  double h = 0.0;
  Eigen::Vector2d end_prev = Eigen::Vector2d::Zero();
  double theta_prev = 0.0;
  for (const auto& el : geom.children()) {
    if (el.type() != pugi::node_element) continue;
    const std::string kind = el.name();
    PlanElement e;
    e.line = src.line_of(el);
    e.h0 = h;
    if (kind == "Line") {
      e.kind = PlanElement::Kind::line;
      auto a = lx_point(src, el, "Start", options.origin);
      if (!a) return fail(a.error());
      auto b = lx_point(src, el, "End", options.origin);
      if (!b) return fail(b.error());
      e.start = *a;
      e.length = (*b - *a).norm();
      if (!(e.length > 1e-9)) return fail(src.at(Errc::invalid_argument, el, "Start and End are the same point (a line of zero length)"));
      e.theta0 = std::atan2(b->y() - a->y(), b->x() - a->x());
      auto length = lx_number(src, el, "length", false, e.length);
      if (!length) return fail(length.error());
      if (std::fabs(*length - e.length) > tol) {
        return fail(src.at(Errc::invalid_argument, el, "length {} but Start and End are {:.4f} m apart", *length, e.length));
      }
      e.length = *length;  // the stated length sets the stations (the points agree within the tolerance)
    } else if (kind == "Curve") {
      e.kind = PlanElement::Kind::arc;
      auto rot = lx_rotation(src, el);
      if (!rot) return fail(rot.error());
      auto a = lx_point(src, el, "Start", options.origin);
      if (!a) return fail(a.error());
      auto c = lx_point(src, el, "Center", options.origin);
      if (!c) return fail(c.error());
      auto b = lx_point(src, el, "End", options.origin);
      if (!b) return fail(b.error());
      const double r = (*a - *c).norm();
      if (!(r > 1e-6)) return fail(src.at(Errc::invalid_argument, el, "Start lies on the Center (radius 0)"));
      if (std::fabs((*b - *c).norm() - r) > tol) {
        return fail(src.at(Errc::invalid_argument, el, "End is {:.4f} m from the Center, Start {:.4f} m: not one circle", (*b - *c).norm(), r));
      }
      auto radius = lx_number(src, el, "radius", false, r);
      if (!radius) return fail(radius.error());
      if (std::fabs(*radius - r) > tol) return fail(src.at(Errc::invalid_argument, el, "radius {} but Start is {:.4f} m from the Center", *radius, r));
      const double a0 = std::atan2(a->y() - c->y(), a->x() - c->x()), a1 = std::atan2(b->y() - c->y(), b->x() - c->x());
      const double sweep = lx_wrap_positive(*rot > 0 ? a1 - a0 : a0 - a1);
      e.start = *a;
      e.length = r * sweep;
      if (!(e.length > 1e-9)) return fail(src.at(Errc::invalid_argument, el, "Start and End are the same point (an arc of zero length)"));
      auto length = lx_number(src, el, "length", false, e.length);
      if (!length) return fail(length.error());
      if (std::fabs(*length - e.length) > tol) {
        return fail(src.at(Errc::invalid_argument, el, "length {} but the arc from Start to End turning {} is {:.4f} m long", *length,
                           *rot > 0 ? "ccw" : "cw", e.length));
      }
      e.length = *length;
      e.kappa0 = e.kappa1 = *rot / r;
      e.theta0 = a0 + *rot * 0.5 * kLxPi;
    } else if (kind == "Spiral") {
      e.kind = PlanElement::Kind::spiral;
      const std::string type = el.attribute("spiType").value();
      if (!type.empty() && type != "clothoid") {
        return fail(src.at(Errc::invalid_argument, el, "spiType \"{}\": only clothoid spirals are supported", type));
      }
      auto length = lx_number(src, el, "length", true);
      if (!length) return fail(length.error());
      if (!(*length > 1e-9) || !std::isfinite(*length)) return fail(src.at(Errc::invalid_argument, el, "length must be positive (got {})", *length));
      auto rs = lx_number(src, el, "radiusStart", true);
      if (!rs) return fail(rs.error());
      auto re = lx_number(src, el, "radiusEnd", true);
      if (!re) return fail(re.error());
      if (!(*rs > 0) || !(*re > 0)) return fail(src.at(Errc::invalid_argument, el, "radiusStart and radiusEnd must be positive or INF"));
      auto rot = lx_rotation(src, el);
      if (!rot) return fail(rot.error());
      auto a = lx_point(src, el, "Start", options.origin);
      if (!a) return fail(a.error());
      e.start = *a;
      e.length = *length;
      e.kappa0 = std::isinf(*rs) ? 0.0 : *rot / *rs;
      e.kappa1 = std::isinf(*re) ? 0.0 : *rot / *re;
      if (std::fabs(e.kappa1 - e.kappa0) * e.length < 1e-12) {
        return fail(src.at(Errc::invalid_argument, el, "radiusStart equals radiusEnd: not a spiral (use a Line or a Curve)"));
      }
      if (el.child("PI")) {
        auto pi = lx_point(src, el, "PI", options.origin);
        if (!pi) return fail(pi.error());
        if (!((*pi - *a).norm() > 1e-9)) return fail(src.at(Errc::invalid_argument, el, "PI equals Start: no start direction"));
        e.theta0 = std::atan2(pi->y() - a->y(), pi->x() - a->x());
      } else if (h > 0.0) {
        e.theta0 = theta_prev;  // tangent to the element before
      } else {
        return fail(src.at(Errc::parse_error, el, "missing <PI>: the first element's start direction is unknown"));
      }
      lx_prepare(e);
      if (el.child("End")) {
        auto b = lx_point(src, el, "End", options.origin);
        if (!b) return fail(b.error());
        const double off = (e.knots.back() - *b).norm();
        if (off > tol) {
          return fail(src.at(Errc::invalid_argument, el,
                             "the clothoid from Start, its direction, length {} and radii {} to {} ends {:.4f} m from End (check rot, "
                             "radiusStart and radiusEnd)", e.length, *rs, *re, off));
        }
      }
    } else {
      return fail(src.at(Errc::invalid_argument, el, "unknown element in CoordGeom (supported: Line, Curve, Spiral)"));
    }
    if (e.kind != PlanElement::Kind::spiral) lx_prepare(e);
    if (!ax.elements_.empty()) {
      const double gap = (e.start - end_prev).norm();
      if (gap > tol) {
        return fail(src.at(Errc::invalid_argument, el, "discontinuous chain: starts {:.4f} m from the end of the {} before (tolerance {} m)", gap,
                           lx_describe(ax.elements_.back()), tol));
      }
    }
    const PlanPoint end = lx_evaluate(e, e.length);
    end_prev = end.p;
    theta_prev = end.theta;
    h += e.length;
    ax.max_kappa_ = std::max({ax.max_kappa_, std::fabs(e.kappa0), std::fabs(e.kappa1)});
    ax.elements_.push_back(std::move(e));
  }
  if (ax.elements_.empty()) return fail(src.at(Errc::invalid_argument, geom, "no Line, Curve or Spiral in '{}'", ax.options_.alignment));
  ax.length_ = h;

  // The profile.
  pugi::xml_node prof;
  std::string prof_names;
  for (const auto& p : al.children("Profile")) {
    for (const auto& pa : p.children("ProfAlign")) {
      prof_names += fmt::format("{}'{}'", prof_names.empty() ? "" : ", ", pa.attribute("name").value());
      if (!prof && (options.prof_align.empty() || options.prof_align == pa.attribute("name").value())) prof = pa;
    }
  }
  if (!prof) {
    if (options.prof_align.empty()) {
      return fail(src.at(Errc::parse_error, al, "'{}' has no Profile/ProfAlign (the vertical alignment)", ax.options_.alignment));
    }
    return fail(src.at(Errc::not_found, al, "no ProfAlign named '{}' (profiles: {})", options.prof_align, prof_names.empty() ? "none" : prof_names));
  }
  ax.options_.prof_align = prof.attribute("name").value();
  for (const auto& el : prof.children()) {
    if (el.type() != pugi::node_element) continue;
    const std::string kind = el.name();
    Pvi v;
    if (kind == "ParaCurve") {
      auto length = lx_number(src, el, "length", true);
      if (!length) return fail(length.error());
      if (!(*length > 0) || !std::isfinite(*length)) return fail(src.at(Errc::invalid_argument, el, "length must be positive (got {})", *length));
      v.curve = *length;
    } else if (kind != "PVI") {
      return fail(src.at(Errc::invalid_argument, el, "unknown element in ProfAlign (supported: PVI, ParaCurve)"));
    }
    std::istringstream in(el.child_value());
    double station = 0, elev = 0;
    if (!(in >> station >> elev) || !std::isfinite(station) || !std::isfinite(elev)) {
      return fail(src.at(Errc::parse_error, el, "expected \"station elevation\", got '{}'", std::string(el.child_value()).substr(0, 60)));
    }
    v.h = station - ax.station_start_;
    v.z = elev - options.origin.z();
    if (!ax.pvis_.empty() && !(v.h > ax.pvis_.back().h)) {
      return fail(src.at(Errc::invalid_argument, el, "station {} does not follow the one before ({})", station, ax.pvis_.back().h + ax.station_start_));
    }
    ax.pvis_.push_back(v);
  }
  if (ax.pvis_.size() < 2) return fail(src.at(Errc::invalid_argument, prof, "needs at least two PVI (got {})", ax.pvis_.size()));
  if (ax.pvis_.front().curve > 0 || ax.pvis_.back().curve > 0) {
    return fail(src.at(Errc::invalid_argument, prof, "the first and the last point must be a PVI, not a ParaCurve"));
  }
  for (std::size_t i = 1; i + 1 < ax.pvis_.size(); ++i) {
    const auto& v = ax.pvis_[i];
    const double lo = ax.pvis_[i - 1].h + 0.5 * ax.pvis_[i - 1].curve, hi = ax.pvis_[i + 1].h - 0.5 * ax.pvis_[i + 1].curve;
    if (v.h - 0.5 * v.curve < lo - 1e-9 || v.h + 0.5 * v.curve > hi + 1e-9) {
      return fail(Errc::invalid_argument, "{}: ProfAlign '{}': the ParaCurve of length {} at station {} overlaps its neighbours", src.file,
                  ax.options_.prof_align, v.curve, v.h + ax.station_start_);
    }
  }
  if (ax.pvis_.front().h > tol || ax.pvis_.back().h < ax.length_ - tol) {
    return fail(src.at(Errc::invalid_argument, prof, "covers stations {} to {}, the alignment {} to {}", ax.pvis_.front().h + ax.station_start_,
                       ax.pvis_.back().h + ax.station_start_, ax.station_start_, ax.station_start_ + ax.length_));
  }
  for (std::size_t i = 0; i + 1 < ax.pvis_.size(); ++i) {
    ax.max_grade_ = std::max(ax.max_grade_, std::fabs((ax.pvis_[i + 1].z - ax.pvis_[i].z) / (ax.pvis_[i + 1].h - ax.pvis_[i].h)));
  }
  if (!(ax.max_grade_ < 1.0)) return fail(src.at(Errc::invalid_argument, prof, "a grade of {:.3f}: at most 1 (45 degrees)", ax.max_grade_));
  ax.build_lookup();
  return ax;
}

std::size_t LandXmlAxis::element_at(double h) const noexcept {
  auto it = std::upper_bound(elements_.begin(), elements_.end(), h, [](double v, const PlanElement& e) { return v < e.h0; });
  return it == elements_.begin() ? 0 : static_cast<std::size_t>(it - elements_.begin() - 1);
}

PlanPoint LandXmlAxis::plan(double h) const noexcept {
  if (h < 0.0) {
    const auto& e = elements_.front();
    PlanPoint r;
    r.theta = e.theta0;
    r.dir = e.dir0;
    r.p = e.start + h * e.dir0;
    return r;
  }
  if (h > length_) {
    const auto& e = elements_.back();
    PlanPoint r = lx_evaluate(e, e.length);
    r.p += (h - length_) * r.dir;
    r.kappa = 0.0;
    return r;
  }
  const auto& e = elements_[element_at(h)];
  return lx_evaluate(e, std::min(h - e.h0, e.length));
}

LandXmlAxis::Height LandXmlAxis::height(double h) const noexcept {
  const auto& p = pvis_;
  const std::size_t n = p.size();
  auto grade = [&](std::size_t i) { return (p[i + 1].z - p[i].z) / (p[i + 1].h - p[i].h); };  // from PVI i to i + 1
  // Inside a vertical curve? (A parabola from BVC = PVI - L/2 to EVC = PVI + L/2, tangent to both grades.)
  auto it = std::upper_bound(p.begin(), p.end(), h, [](double v, const Pvi& q) { return v < q.h; });
  const std::size_t i = it == p.begin() ? 0 : std::min(n - 2, static_cast<std::size_t>(it - p.begin() - 1));
  for (std::size_t j : {i, i + 1}) {
    if (j == 0 || j + 1 >= n || p[j].curve <= 0) continue;
    const double bvc = p[j].h - 0.5 * p[j].curve;
    if (h < bvc || h > p[j].h + 0.5 * p[j].curve) continue;
    const double g1 = grade(j - 1), g2 = grade(j), len = p[j].curve, x = h - bvc;
    return {p[j].z - g1 * 0.5 * len + g1 * x + (g2 - g1) * x * x / (2.0 * len), g1 + (g2 - g1) * x / len, (g2 - g1) / len};
  }
  const double g = grade(i);
  return {p[i].z + g * (h - p[i].h), g, 0.0};
}

TunnelAxis::Frame LandXmlAxis::frame(double h) const noexcept {
  const PlanPoint pp = plan(h);
  const Height z = height(h);
  TunnelAxis::Frame f;
  f.origin = Eigen::Vector3d(pp.p.x(), pp.p.y(), z.z);
  f.t = Eigen::Vector3d(pp.dir.x(), pp.dir.y(), z.dz).normalized();
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  f.v = (up - up.dot(f.t) * f.t).normalized();
  f.l = f.t.cross(f.v);
  return f;
}

void LandXmlAxis::build_lookup() {
  constexpr double kBand = 25.0;  // candidate lists for cells within this distance of the axis
  sample_step_ = std::max(1.0, length_ / 50000.0);
  const int n = std::max(1, static_cast<int>(std::ceil(length_ / sample_step_)));
  sample_step_ = length_ / n;
  samples_.resize(static_cast<std::size_t>(n) + 1);
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = Eigen::Vector2d::Constant(-1e300);
  for (int k = 0; k <= n; ++k) {
    samples_[static_cast<std::size_t>(k)] = plan(k * sample_step_).p;
    lo = lo.cwiseMin(samples_[static_cast<std::size_t>(k)]);
    hi = hi.cwiseMax(samples_[static_cast<std::size_t>(k)]);
  }
  // Cells of 1 m, coarser when the band would hold more than about two million of them.
  cell_ = std::max(1.0, std::sqrt(length_ * 2.0 * kBand / 2e6));
  lo -= Eigen::Vector2d::Constant(kBand + cell_);
  hi += Eigen::Vector2d::Constant(kBand + cell_);
  const Eigen::Vector2d ext = hi - lo;
  cell_ = std::max(cell_, std::sqrt(ext.x() * ext.y() / 4e6));  // at most about four million cells
  grid_origin_ = lo;
  grid_w_ = static_cast<int>(std::floor(ext.x() / cell_)) + 1;
  grid_h_ = static_cast<int>(std::floor(ext.y() / cell_)) + 1;
  const std::size_t ncell = static_cast<std::size_t>(grid_w_) * static_cast<std::size_t>(grid_h_);
  auto cell_range = [&](const Eigen::Vector2d& a, const Eigen::Vector2d& b, double grow, int& x0, int& y0, int& x1, int& y1) {
    const Eigen::Vector2d clo = (a.cwiseMin(b) - Eigen::Vector2d::Constant(grow) - grid_origin_) / cell_;
    const Eigen::Vector2d chi = (a.cwiseMax(b) + Eigen::Vector2d::Constant(grow) - grid_origin_) / cell_;
    x0 = std::max(0, static_cast<int>(std::floor(clo.x())));
    y0 = std::max(0, static_cast<int>(std::floor(clo.y())));
    x1 = std::min(grid_w_ - 1, static_cast<int>(std::floor(chi.x())));
    y1 = std::min(grid_h_ - 1, static_cast<int>(std::floor(chi.y())));
  };
  // Chords touching each cell (two passes: count, fill).
  cell_first_.assign(ncell + 1, 0);
  std::vector<std::uint8_t> in_band(ncell, 0);
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<std::uint32_t> fill;
    if (pass == 1) {
      for (std::size_t c = 0; c < ncell; ++c) cell_first_[c + 1] += cell_first_[c];
      cell_items_.resize(cell_first_.back());
      fill.assign(cell_first_.begin(), cell_first_.end() - 1);
    }
    for (int k = 0; k < n; ++k) {
      const Eigen::Vector2d a = samples_[static_cast<std::size_t>(k)], b = samples_[static_cast<std::size_t>(k) + 1];
      int x0 = 0, y0 = 0, x1 = 0, y1 = 0;
      cell_range(a, b, 0.0, x0, y0, x1, y1);
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) {
          const std::size_t c = static_cast<std::size_t>(y) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(x);
          if (pass == 0) ++cell_first_[c + 1];
          else cell_items_[fill[c]++] = static_cast<std::uint32_t>(k);
        }
      }
      if (pass == 0) {
        cell_range(a, b, kBand, x0, y0, x1, y1);
        for (int y = y0; y <= y1; ++y) {
          for (int x = x0; x <= x1; ++x) in_band[static_cast<std::size_t>(y) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(x)] = 1;
        }
      }
    }
  }
  // Candidates of the cells in the band.
  cand_first_.assign(ncell + 1, 0);
  cand_items_.clear();
  std::vector<std::uint32_t> stamp(static_cast<std::size_t>(n), std::numeric_limits<std::uint32_t>::max());
  const double half_diag = 0.5 * std::sqrt(2.0) * cell_;
  for (std::size_t c = 0; c < ncell; ++c) {
    if (in_band[c]) {
      const int cx = static_cast<int>(c % static_cast<std::size_t>(grid_w_)), cy = static_cast<int>(c / static_cast<std::size_t>(grid_w_));
      const Eigen::Vector2d centre = grid_origin_ + cell_ * Eigen::Vector2d(cx + 0.5, cy + 0.5);
      const double reach = std::sqrt(ring_nearest(centre).first) + 2.0 * half_diag + 1e-9;
      int x0 = 0, y0 = 0, x1 = 0, y1 = 0;
      cell_range(centre, centre, reach, x0, y0, x1, y1);
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) {
          const std::size_t cc = static_cast<std::size_t>(y) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(x);
          for (std::uint32_t i = cell_first_[cc]; i < cell_first_[cc + 1]; ++i) {
            const std::uint32_t k = cell_items_[i];
            if (stamp[k] == static_cast<std::uint32_t>(c)) continue;
            stamp[k] = static_cast<std::uint32_t>(c);
            double d2 = std::numeric_limits<double>::max(), hh = 0.0;
            chord_distance(k, centre, d2, hh);
            if (d2 <= reach * reach) cand_items_.push_back(k);
          }
        }
      }
    }
    cand_first_[c + 1] = static_cast<std::uint32_t>(cand_items_.size());
  }
}

void LandXmlAxis::chord_distance(std::uint32_t k, const Eigen::Vector2d& q, double& best_d2, double& best_h) const noexcept {
  const Eigen::Vector2d& a = samples_[k];
  const Eigen::Vector2d ab = samples_[k + 1] - a;
  const double l2 = ab.squaredNorm();
  const double t = l2 > 0 ? std::clamp((q - a).dot(ab) / l2, 0.0, 1.0) : 0.0;
  const double d2 = (q - (a + t * ab)).squaredNorm();
  if (d2 < best_d2) {
    best_d2 = d2;
    best_h = (k + t) * sample_step_;
  }
}

std::pair<double, double> LandXmlAxis::ring_nearest(const Eigen::Vector2d& q) const noexcept {
  double best = std::numeric_limits<double>::max(), best_h = 0.0;
  const Eigen::Vector2d g = (q - grid_origin_) / cell_;
  const int cx = static_cast<int>(std::floor(g.x())), cy = static_cast<int>(std::floor(g.y()));
  if (cx < 0 || cy < 0 || cx >= grid_w_ || cy >= grid_h_) {  // beyond the band around the axis: every chord
    for (std::uint32_t k = 0; k + 1 < samples_.size(); ++k) chord_distance(k, q, best, best_h);
    return {best, best_h};
  }
  const int max_ring = std::max(grid_w_, grid_h_);
  for (int r = 0; r <= max_ring; ++r) {
    for (int y = cy - r; y <= cy + r; ++y) {
      if (y < 0 || y >= grid_h_) continue;
      const bool edge_row = y == cy - r || y == cy + r;
      for (int x = cx - r; x <= cx + r; x += edge_row ? 1 : 2 * std::max(r, 1)) {
        if (x < 0 || x >= grid_w_) continue;
        const std::size_t c = static_cast<std::size_t>(y) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(x);
        for (std::uint32_t i = cell_first_[c]; i < cell_first_[c + 1]; ++i) chord_distance(cell_items_[i], q, best, best_h);
        if (r == 0) break;
      }
    }
    // Chords not yet seen lie in rings beyond r: at least r cells away.
    if (best < std::numeric_limits<double>::max() && std::sqrt(best) <= r * cell_) break;
  }
  return {best, best_h};
}

// The chainage of the nearest point of the sampled plan (chords every sample_step_) to q.
double LandXmlAxis::coarse_foot(const Eigen::Vector2d& q) const noexcept {
  const Eigen::Vector2d g = (q - grid_origin_) / cell_;
  const int cx = static_cast<int>(std::floor(g.x())), cy = static_cast<int>(std::floor(g.y()));
  if (cx >= 0 && cy >= 0 && cx < grid_w_ && cy < grid_h_) {
    const std::size_t c = static_cast<std::size_t>(cy) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(cx);
    if (cand_first_[c] < cand_first_[c + 1]) {
      double best = std::numeric_limits<double>::max(), best_h = 0.0;
      for (std::uint32_t i = cand_first_[c]; i < cand_first_[c + 1]; ++i) chord_distance(cand_items_[i], q, best, best_h);
      return best_h;
    }
  }
  return ring_nearest(q).second;
}

TunnelAxis::Local LandXmlAxis::local(const Eigen::Vector3d& p) const noexcept {
  // First guess from the plan, then Newton on f(h) = (P - C(h)).C'(h) with C' = (cos theta, sin theta, z'),
  // f'(h) = -|C'|^2 + (P - C).C'' and C'' = (-kappa sin theta, kappa cos theta, z'').
  double h = coarse_foot(p.head<2>());
  for (int it = 0; it < 12; ++it) {
    const PlanPoint pp = plan(h);
    const Height z = height(h);
    const Eigen::Vector3d c(pp.p.x(), pp.p.y(), z.z);
    const Eigen::Vector3d d1(pp.dir.x(), pp.dir.y(), z.dz);
    const Eigen::Vector3d d2(-pp.kappa * pp.dir.y(), pp.kappa * pp.dir.x(), z.ddz);
    const Eigen::Vector3d w = p - c;
    const double f = w.dot(d1);
    const double df = -d1.squaredNorm() + w.dot(d2);
    if (!(df < -1e-9)) break;  // far beyond the centre of curvature: keep the plan's guess
    const double step = std::clamp(-f / df, -2.0 * sample_step_, 2.0 * sample_step_);
    h += step;
    if (std::fabs(step) < 1e-10) break;
  }
  const TunnelAxis::Frame f = frame(h);
  const Eigen::Vector3d d = p - f.origin;
  return {h, d.dot(f.l), d.dot(f.v)};
}

double LandXmlAxis::lipschitz(double reach) const noexcept {
  const double stretch = std::sqrt(1.0 + max_grade_ * max_grade_);
  if (max_kappa_ <= 0.0) return stretch;
  const double r = 1.0 / max_kappa_;
  return std::max(1.0, r / std::max(r - reach, 0.5 * r)) * stretch;
}

}  // namespace lithoscan
