// SPDX-License-Identifier: GPL-3.0-or-later
// A tunnel axis from a LandXML 1.2 Alignment (docs/processing-tunnel.md, "Axis from LandXML"): the plan
// geometry of its CoordGeom (Line, Curve = circular arc, Spiral = clothoid) and the vertical geometry of
// a Profile/ProfAlign (PVI and ParaCurve). Parsed with pugixml. Coordinates: LandXML writes points as
// "northing easting [elevation]"; here x = easting, y = northing, z = elevation, minus an optional origin.
//
// Chainage h runs from 0 at the alignment's start along the *horizontal* alignment (the station of
// LandXML minus staStart, the surveyor's chainage), not along the 3D axis. Beyond both ends the axis
// continues along its end tangent with the end grade. Immutable after load(): every const method is
// thread-safe and allocation-free.
#pragma once

#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"
#include "lithoscan/models/tunnel_design.hpp"

namespace lithoscan {

// The Fresnel integrals C(t) = int_0^t cos(pi x^2 / 2) dx and S(t) = int_0^t sin(pi x^2 / 2) dx
// (Abramowitz & Stegun 7.3.1, 7.3.2): the power series (A&S 7.3.11, 7.3.13) for |t| <= 2.5, the
// asymptotic expansion of the auxiliary functions f and g (A&S 7.3.9, 7.3.10, 7.3.27, 7.3.28) for
// |t| >= 5, and between them the series' value at 2.5 plus Gauss-Legendre quadrature of the integrand.
// Absolute error below 1e-12 everywhere.
std::pair<double, double> fresnel_cs(double t) noexcept;

// One element of the plan geometry. Heading theta from +x (east) counter-clockwise, curvature kappa
// signed (+ turning left, counter-clockwise), varying linearly from kappa0 to kappa1 (a clothoid; equal
// on lines and arcs).
struct PlanElement {
  enum class Kind : std::uint8_t { line, arc, spiral };
  Kind kind = Kind::line;
  double h0 = 0.0;                      // chainage of the start
  double length = 0.0;
  Eigen::Vector2d start = Eigen::Vector2d::Zero();
  double theta0 = 0.0;
  double kappa0 = 0.0, kappa1 = 0.0;
  int line = 0;                         // in the file, for messages
  Eigen::Vector2d dir0 = Eigen::Vector2d::UnitX();    // (cos theta0, sin theta0)
  Eigen::Vector2d center = Eigen::Vector2d::Zero();   // arcs
  // Spirals: exact positions (from the Fresnel integrals) and unit tangents at knots every `knot_step`
  // (at most 1 m, and less where the heading would change by more than 0.01 rad in half a step); between
  // knots the heading's change phi is below 0.01 rad and int exp(i phi) is integrated from its series.
  double knot_step = 0.0;
  std::vector<Eigen::Vector2d> knots, knot_dirs;
};

struct PlanPoint {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  Eigen::Vector2d dir = Eigen::Vector2d::UnitX();  // unit tangent (cos theta, sin theta)
  double theta = 0.0;
  double kappa = 0.0;
};

// The alignment: plan and profile, and the axis frame of the tunnel design built on it.
class LandXmlAxis {
 public:
  struct Options {
    std::string alignment;        // Alignment@name; empty: the file must hold exactly one
    std::string prof_align;       // ProfAlign@name; empty: the first of the alignment's Profile
    Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // subtracted from (easting, northing, elevation)
    double tolerance_m = 0.005;   // allowed gap between elements, and between a stated and computed end
  };
  // Errors (Errc::parse_error / invalid_argument / not_found) name the file, its line and the element.
  static Result<LandXmlAxis> load(const std::filesystem::path& file, const Options& options);

  [[nodiscard]] double length() const noexcept { return length_; }
  [[nodiscard]] double station_start() const noexcept { return station_start_; }
  [[nodiscard]] const std::vector<PlanElement>& elements() const noexcept { return elements_; }
  [[nodiscard]] const std::string& file() const noexcept { return file_; }
  [[nodiscard]] const Options& options() const noexcept { return options_; }

  // Plan position, heading and curvature at chainage h (outside [0, length]: along the end tangents).
  [[nodiscard]] PlanPoint plan(double h) const noexcept;
  // Elevation and its first two derivatives per horizontal metre at chainage h.
  struct Height {
    double z = 0.0, dz = 0.0, ddz = 0.0;
  };
  [[nodiscard]] Height height(double h) const noexcept;
  // The axis point (origin subtracted) and the design frame of tunnel_design.hpp (up = +z).
  [[nodiscard]] TunnelAxis::Frame frame(double h) const noexcept;
  // The chainage h of P's foot on the axis ((P - C(h)).C'(h) = 0) and its profile coordinates.
  [[nodiscard]] TunnelAxis::Local local(const Eigen::Vector3d& p) const noexcept;
  [[nodiscard]] double lipschitz(double reach) const noexcept;

 private:
  struct Pvi {
    double h = 0.0, z = 0.0, curve = 0.0;  // chainage, elevation, ParaCurve length (0 = none)
  };
  void build_lookup();
  [[nodiscard]] std::size_t element_at(double h) const noexcept;
  [[nodiscard]] double coarse_foot(const Eigen::Vector2d& q) const noexcept;
  // Nearest chord by a ring search over the cells the chords touch: squared distance and chainage.
  [[nodiscard]] std::pair<double, double> ring_nearest(const Eigen::Vector2d& q) const noexcept;
  void chord_distance(std::uint32_t k, const Eigen::Vector2d& q, double& best_d2, double& best_h) const noexcept;

  std::string file_;
  Options options_;
  double station_start_ = 0.0;
  double length_ = 0.0;
  std::vector<PlanElement> elements_;
  std::vector<Pvi> pvis_;
  double max_kappa_ = 0.0, max_grade_ = 0.0;
  // The plan sampled every sample_step_ (chords), bucketed in a uniform grid for the first guess of a foot:
  // the chords each cell touches, and for the cells within kBand of the axis the chords that can be
  // nearest to any point of the cell (from the cell centre's nearest distance d: those within d + 2 x the
  // half diagonal), so that a point near the tunnel tests a handful of chords.
  double sample_step_ = 1.0;
  std::vector<Eigen::Vector2d> samples_;
  std::vector<std::uint32_t> cell_first_, cell_items_;  // CSR: chords touching each cell
  std::vector<std::uint32_t> cand_first_, cand_items_;  // CSR: candidate chords of each cell (empty far away)
  Eigen::Vector2d grid_origin_ = Eigen::Vector2d::Zero();
  double cell_ = 4.0;
  int grid_w_ = 0, grid_h_ = 0;
};

}  // namespace lithoscan
