// SPDX-License-Identifier: GPL-3.0-or-later
// TunnelDesign: the designed tunnel (an axis and a cross-section profile swept along it), read from the
// design YAML of docs/processing-tunnel.md. The simulated laser scanner builds its tunnel scene from it
// and processing/tunnel measures over/under-excavation against it, so the ground truth and the
// measurement share one definition of chainage, profile coordinates and deviation (like PoreModel for
// the confocal pair). All lengths in metres. Immutable after construction: every const method is
// thread-safe and allocation-free, so per-point work can run on any number of threads.
//
// Frame (the definition, for every axis type): at chainage s the axis point is C(s) with unit
// tangent t; v = unit(up - (up.t) t); l = t x v. A point P has profile coordinates x = (P - C(s)).l,
// y = (P - C(s)).v, where s is chosen so that (P - C(s)).t = 0 (for a straight axis: s = (P - start).t).
// Deviation is the signed distance to the profile in that cross-section plane, positive outside.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan {

class LandXmlAxis;  // models/landxml.hpp

// One piece of a closed profile curve, oriented counter-clockwise in (x, y) (the inside on the left).
struct ProfileSegment {
  enum class Kind : std::uint8_t { line, arc };
  Kind kind = Kind::line;
  Eigen::Vector2d a = Eigen::Vector2d::Zero();  // start point
  Eigen::Vector2d b = Eigen::Vector2d::Zero();  // end point
  Eigen::Vector2d center = Eigen::Vector2d::Zero();  // arcs
  double radius = 0.0;                               // arcs
  double angle0 = 0.0;                               // arcs: from angle0 to angle1 > angle0 (radians)
  double angle1 = 0.0;
  double u0 = 0.0;       // developed length at the start
  double length = 0.0;
  bool chord = false;    // the bottom line that closes a profile cut at bottom_y
};

// Nearest point of a profile to a query point (x, y).
struct ProfileHit {
  double distance = 0.0;        // signed: positive outside
  double u = 0.0;               // developed length along the curve of the nearest point
  Eigen::Vector2d foot = Eigen::Vector2d::Zero();
  Eigen::Vector2d normal = Eigen::Vector2d::UnitY();  // outward unit normal at the foot
  double curvature = 0.0;       // 1/radius on arcs (convex outward), 0 on lines
};

// A closed curve of lines and arcs with a nearest-point query (a uniform grid of candidate segments
// makes it O(1) for polylines of thousands of vertices).
class ProfileCurve {
 public:
  ProfileCurve() = default;
  explicit ProfileCurve(std::vector<ProfileSegment> segments);

  [[nodiscard]] ProfileHit nearest(const Eigen::Vector2d& q) const noexcept;
  // A lower bound of |distance| (cheap; for ray marching far from the curve).
  [[nodiscard]] double distance_lower_bound(const Eigen::Vector2d& q) const noexcept;
  // The lower bound with the side it is on (+1 outside, -1 inside), or side 0 when q's grid cell
  // touches the curve (then call nearest()). Exact for curves without a grid.
  struct Bound {
    double distance = 0.0;
    int side = 0;
  };
  [[nodiscard]] Bound signed_lower_bound(const Eigen::Vector2d& q) const noexcept;
  // The point and outward normal at developed length u (clamped to [0, length]).
  [[nodiscard]] std::pair<Eigen::Vector2d, Eigen::Vector2d> at(double u) const noexcept;

  [[nodiscard]] const std::vector<ProfileSegment>& segments() const noexcept { return segments_; }
  [[nodiscard]] double length() const noexcept { return length_; }
  [[nodiscard]] double min_y() const noexcept { return min_.y(); }
  [[nodiscard]] double max_y() const noexcept { return max_.y(); }
  [[nodiscard]] double min_x() const noexcept { return min_.x(); }
  [[nodiscard]] double max_x() const noexcept { return max_.x(); }

 private:
  struct Cell {
    std::uint32_t first = 0, count = 0;
    float lower_bound = 0.0f;
    std::int8_t side = 0;  // side of the whole cell when it does not touch the curve
  };
  void nearest_on(std::size_t segment, const Eigen::Vector2d& q, ProfileHit& best, double& best_d2) const noexcept;
  void build_grid();

  std::vector<ProfileSegment> segments_;
  std::vector<Eigen::Vector2d> vertex_normals_;  // pseudo-normal at the start vertex of each segment
  double length_ = 0.0;
  Eigen::Vector2d min_ = Eigen::Vector2d::Zero(), max_ = Eigen::Vector2d::Zero();
  // Grid (only for curves with many segments).
  std::vector<Cell> cells_;
  std::vector<std::uint32_t> candidates_;
  Eigen::Vector2d grid_origin_ = Eigen::Vector2d::Zero();
  double cell_size_ = 0.0;
  int grid_w_ = 0, grid_h_ = 0;
  // A finer grid near the curve: each cell lists the segments within `fine_reach_` of it, so a query
  // whose best candidate lies within that reach has its exact answer from a handful of segments.
  std::vector<std::uint32_t> fine_first_;  // CSR offsets, (fine_w_ * fine_h_ + 1)
  std::vector<std::uint32_t> fine_items_;
  double fine_size_ = 0.0, fine_reach_ = 0.0;
  int fine_w_ = 0, fine_h_ = 0;
};

// The cross-section: a closed shape (circle, horseshoe, polygon) cut at bottom_y. The design surface is
// the part above bottom_y and, unless open_bottom, the bottom chord (the invert) too.
class TunnelProfile {
 public:
  enum class Type : std::uint8_t { circular, horseshoe, polyline };

  static Result<TunnelProfile> circular(double radius_m, std::optional<double> bottom_y_m, bool open_bottom);
  static Result<TunnelProfile> horseshoe(double arch_radius_m, double wall_height_m, std::optional<double> bottom_y_m,
                                         bool open_bottom);
  // `polygon`: the closed outline (either orientation, not repeating the first vertex).
  static Result<TunnelProfile> polyline(std::vector<Eigen::Vector2d> polygon, std::optional<double> bottom_y_m,
                                        bool open_bottom);

  [[nodiscard]] Type type() const noexcept { return type_; }
  [[nodiscard]] bool open_bottom() const noexcept { return open_bottom_; }
  [[nodiscard]] std::optional<double> bottom_y() const noexcept { return bottom_y_; }
  // The design curve: the cut shape, closed by the chord when it was cut (u from 0 at the right end of
  // the chord, counter-clockwise over the crown; the chord, if any, comes last).
  [[nodiscard]] const ProfileCurve& design() const noexcept { return design_; }
  // The uncut closed shape (the simulator builds the walls from it, also below bottom_y; behind an open
  // bottom a horseshoe's side walls continue 2 m or half the radius below the cut).
  [[nodiscard]] const ProfileCurve& closed() const noexcept { return closed_; }
  // Developed length of the design surface (excluding the chord when open_bottom).
  [[nodiscard]] double surface_length() const noexcept { return surface_length_; }
  // True when the profile is a closed loop with no cut (u is periodic with period surface_length()).
  [[nodiscard]] bool periodic() const noexcept { return periodic_; }

  // Parameters as read (for reports and to_yaml).
  double radius_m = 0.0;        // circular radius or arch radius
  double wall_height_m = 0.0;   // horseshoe
  std::vector<Eigen::Vector2d> polygon;  // polyline, in profile coordinates, counter-clockwise

 private:
  void close_without_cut();  // no bottom_y_m: the whole closed shape is the design, u periodic

  Type type_ = Type::circular;
  bool open_bottom_ = true;
  std::optional<double> bottom_y_;
  ProfileCurve design_;
  ProfileCurve closed_;
  double surface_length_ = 0.0;
  bool periodic_ = false;
};

// The axis: straight (start, end), curved (a horizontal circular arc with a constant grade), or a
// LandXML alignment (models/landxml.hpp: lines, arcs, clothoids, grades and parabolic vertical curves).
class TunnelAxis {
 public:
  enum class Type : std::uint8_t { straight, curved, landxml };

  static Result<TunnelAxis> straight(const Eigen::Vector3d& start, const Eigen::Vector3d& end, const Eigen::Vector3d& up);
  // `heading_deg`: direction at the start in the plane normal to `up`, from the projection of +x towards
  // the projection of +y. `radius_m` > 0 turns left (counter-clockwise seen from above), < 0 right.
  // `grade`: rise per horizontal metre. `length_m`: chainage length along the (3D) axis.
  static Result<TunnelAxis> curved(const Eigen::Vector3d& start, double heading_deg, double radius_m, double length_m,
                                   double grade, const Eigen::Vector3d& up);
  // Chainage = the alignment's horizontal chainage from its start; up = +z.
  static Result<TunnelAxis> landxml(std::shared_ptr<const LandXmlAxis> alignment);

  struct Frame {
    Eigen::Vector3d origin, t, v, l;
  };
  [[nodiscard]] Frame frame(double s) const noexcept;
  // Chainage and profile coordinates of P (s may fall outside [0, length()]).
  struct Local {
    double s = 0.0, x = 0.0, y = 0.0;
  };
  [[nodiscard]] Local local(const Eigen::Vector3d& p) const noexcept;
  [[nodiscard]] Eigen::Vector3d point(double s, double x, double y) const noexcept;

  [[nodiscard]] Type type() const noexcept { return type_; }
  [[nodiscard]] const char* type_name() const noexcept;
  [[nodiscard]] double length() const noexcept { return length_; }
  [[nodiscard]] const LandXmlAxis* landxml_alignment() const noexcept { return landxml_.get(); }
  // Largest ratio between 3D distances and distances in (s, x, y) within `reach` of the axis (1 for a
  // straight axis): ray marchers divide their steps by it.
  [[nodiscard]] double lipschitz(double reach) const noexcept;

  Eigen::Vector3d start = Eigen::Vector3d::Zero();
  Eigen::Vector3d end = Eigen::Vector3d::Zero();     // straight
  Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  double heading_deg = 0.0, radius_m = 0.0, grade = 0.0;  // curved

 private:
  Type type_ = Type::straight;
  double length_ = 0.0;
  // straight
  Frame frame0_{};
  // curved
  Eigen::Vector3d center_ = Eigen::Vector3d::Zero();  // of the horizontal circle, at the start's height
  Eigen::Vector3d rho0_ = Eigen::Vector3d::Zero();    // start - center (horizontal)
  Eigen::Vector3d up_unit_ = Eigen::Vector3d::UnitZ();
  double sigma_ = 1.0;       // +1 left, -1 right
  double abs_radius_ = 1.0;
  double horizontal_length_ = 0.0;
  double stretch_ = 1.0;     // sqrt(1 + grade^2): chainage per horizontal metre
  // landxml
  std::shared_ptr<const LandXmlAxis> landxml_;
};

// Where a point is relative to the design.
struct DesignPoint {
  double s = 0.0;            // chainage from the axis start (m)
  double x = 0.0, y = 0.0;   // profile coordinates (m)
  double deviation = 0.0;    // signed distance to the profile in the section plane; + over-excavation
  double u = 0.0;            // developed length along the profile of the nearest design point
  double angle_deg = 0.0;    // angle of the nearest design point about the profile origin, 90 = crown
  double curvature = 0.0;    // of the profile at the nearest point (1/m)
  bool in_span = false;      // 0 <= s <= length
  bool on_surface = false;   // the nearest profile point belongs to the design surface (not the open bottom)
  [[nodiscard]] bool measurable() const noexcept { return in_span && on_surface; }
};

class TunnelDesign {
 public:
  std::string name;
  std::string units = "m";
  double allowable_error_m = 0.15;
  double chainage_offset_m = 0.0;  // reported chainage = s + offset (extension: chainage_at_start_m)
  std::string crs;                 // coordinate reference system of the design's coordinates: "EPSG:n" or WKT (optional)
  TunnelAxis axis;
  TunnelProfile profile;
  std::string source;              // file it was read from, for messages

  [[nodiscard]] DesignPoint locate(const Eigen::Vector3d& p) const noexcept;
  // The point at chainage s, developed length u along the design curve and deviation d.
  [[nodiscard]] Eigen::Vector3d surface_point(double s, double u, double deviation) const noexcept;
  [[nodiscard]] double length() const noexcept { return axis.length(); }

  // The design as YAML in the schema it was read from (polyline profiles inline).
  [[nodiscard]] std::string to_yaml() const;
};

// Reads a design document (docs/processing-tunnel.md). Errors name the file, line and key.
Result<TunnelDesign> parse_tunnel_design(const ConfigNode& node);
Result<TunnelDesign> load_tunnel_design(const std::filesystem::path& file);

// Angle of a profile point about the profile origin in degrees, in (-90, 270]: 0 = right springline,
// 90 = crown, 180 = left springline.
double profile_angle_deg(const Eigen::Vector2d& p) noexcept;

}  // namespace lithoscan
