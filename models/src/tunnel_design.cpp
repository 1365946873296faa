// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/models/tunnel_design.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <numbers>
#include <sstream>

#include <Eigen/Geometry>
#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/models/landxml.hpp"

namespace lithoscan {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kTwoPi = 2.0 * std::numbers::pi;
constexpr std::size_t kGridThreshold = 16;  // segments above which the curve builds a lookup grid

Eigen::Vector2d line_normal(const ProfileSegment& s) {
  const Eigen::Vector2d d = (s.b - s.a).normalized();
  return {d.y(), -d.x()};
}

Eigen::Vector2d start_normal(const ProfileSegment& s) {
  if (s.kind == ProfileSegment::Kind::arc) return {std::cos(s.angle0), std::sin(s.angle0)};
  return line_normal(s);
}

Eigen::Vector2d end_normal(const ProfileSegment& s) {
  if (s.kind == ProfileSegment::Kind::arc) return {std::cos(s.angle1), std::sin(s.angle1)};
  return line_normal(s);
}

ProfileSegment make_line(const Eigen::Vector2d& a, const Eigen::Vector2d& b, bool chord = false) {
  ProfileSegment s;
  s.kind = ProfileSegment::Kind::line;
  s.a = a;
  s.b = b;
  s.length = (b - a).norm();
  s.chord = chord;
  return s;
}

ProfileSegment make_arc(const Eigen::Vector2d& center, double radius, double angle0, double angle1) {
  ProfileSegment s;
  s.kind = ProfileSegment::Kind::arc;
  s.center = center;
  s.radius = radius;
  s.angle0 = angle0;
  s.angle1 = angle1;
  s.a = center + radius * Eigen::Vector2d(std::cos(angle0), std::sin(angle0));
  s.b = center + radius * Eigen::Vector2d(std::cos(angle1), std::sin(angle1));
  s.length = radius * (angle1 - angle0);
  return s;
}

// Unsigned distance from q to a segment (for building the grid).
double segment_distance(const ProfileSegment& s, const Eigen::Vector2d& q) {
  if (s.kind == ProfileSegment::Kind::line) {
    const Eigen::Vector2d ab = s.b - s.a;
    const double l2 = ab.squaredNorm();
    const double t = l2 > 0 ? std::clamp((q - s.a).dot(ab) / l2, 0.0, 1.0) : 0.0;
    return (q - (s.a + t * ab)).norm();
  }
  const Eigen::Vector2d w = q - s.center;
  double rel = std::atan2(w.y(), w.x()) - s.angle0;
  rel -= kTwoPi * std::floor(rel / kTwoPi);
  if (rel <= s.angle1 - s.angle0) return std::fabs(w.norm() - s.radius);
  return std::min((q - s.a).norm(), (q - s.b).norm());
}

}  // namespace

double profile_angle_deg(const Eigen::Vector2d& p) noexcept {
  double a = std::atan2(p.y(), p.x()) * 180.0 / kPi;
  if (a <= -90.0) a += 360.0;
  return a;
}

// ---------------------------------------------------------------------------------------------------
// ProfileCurve

ProfileCurve::ProfileCurve(std::vector<ProfileSegment> segments) : segments_(std::move(segments)) {
  double u = 0.0;
  min_ = Eigen::Vector2d::Constant(std::numeric_limits<double>::max());
  max_ = -min_;
  for (auto& s : segments_) {
    s.u0 = u;
    u += s.length;
    min_ = min_.cwiseMin(s.a).cwiseMin(s.b);
    max_ = max_.cwiseMax(s.a).cwiseMax(s.b);
    if (s.kind == ProfileSegment::Kind::arc) {
      // Include the arc's extreme points.
      for (double e = -kPi; e <= 2.5 * kPi; e += kPi / 2) {
        if (e >= s.angle0 && e <= s.angle1) {
          const Eigen::Vector2d p = s.center + s.radius * Eigen::Vector2d(std::cos(e), std::sin(e));
          min_ = min_.cwiseMin(p);
          max_ = max_.cwiseMax(p);
        }
      }
    }
  }
  length_ = u;
  const std::size_t n = segments_.size();
  vertex_normals_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const auto& prev = segments_[(i + n - 1) % n];
    Eigen::Vector2d m = end_normal(prev) + start_normal(segments_[i]);
    if (m.squaredNorm() < 1e-18) m = start_normal(segments_[i]);
    vertex_normals_[i] = m.normalized();
  }
  if (n > kGridThreshold) build_grid();
}

void ProfileCurve::build_grid() {
  const Eigen::Vector2d extent = max_ - min_;
  const double margin = 0.25 * extent.maxCoeff() + 0.5;
  grid_origin_ = min_ - Eigen::Vector2d::Constant(margin);
  const Eigen::Vector2d size = extent + Eigen::Vector2d::Constant(2 * margin);
  cell_size_ = std::max(size.maxCoeff() / 48.0, 1e-3);
  grid_w_ = static_cast<int>(std::ceil(size.x() / cell_size_));
  grid_h_ = static_cast<int>(std::ceil(size.y() / cell_size_));
  cells_.assign(static_cast<std::size_t>(grid_w_) * static_cast<std::size_t>(grid_h_), Cell{});
  const double half_diagonal = cell_size_ * std::sqrt(0.5);
  std::vector<double> d(segments_.size());
  for (int gy = 0; gy < grid_h_; ++gy) {
    for (int gx = 0; gx < grid_w_; ++gx) {
      const Eigen::Vector2d c = grid_origin_ + cell_size_ * Eigen::Vector2d(gx + 0.5, gy + 0.5);
      double dmin = std::numeric_limits<double>::max();
      for (std::size_t i = 0; i < segments_.size(); ++i) {
        d[i] = segment_distance(segments_[i], c);
        dmin = std::min(dmin, d[i]);
      }
      Cell& cell = cells_[static_cast<std::size_t>(gy) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(gx)];
      cell.first = static_cast<std::uint32_t>(candidates_.size());
      // Any point of the cell is within half_diagonal of c, so its nearest segment is within
      // dmin + 2 half_diagonal of c.
      for (std::size_t i = 0; i < segments_.size(); ++i) {
        if (d[i] <= dmin + 2.0 * half_diagonal + 1e-12) candidates_.push_back(static_cast<std::uint32_t>(i));
      }
      cell.count = static_cast<std::uint32_t>(candidates_.size()) - cell.first;
      cell.lower_bound = static_cast<float>(std::max(0.0, dmin - half_diagonal));
      if (cell.lower_bound > 0.0f) {
        ProfileHit hit;
        double best = std::numeric_limits<double>::max();
        for (std::uint32_t k = 0; k < cell.count; ++k) nearest_on(candidates_[cell.first + k], c, hit, best);
        cell.side = hit.distance > 0 ? 1 : -1;
      }
    }
  }
  // The fine grid: 8 x 8 fine cells per coarse cell; every segment listed in the cells its bounding box,
  // grown by the reach, overlaps. The reach covers the band where measured points lie (over/under-break).
  fine_size_ = cell_size_ / 8.0;
  fine_reach_ = std::max(fine_size_, 0.3);
  fine_w_ = grid_w_ * 8;
  fine_h_ = grid_h_ * 8;
  const std::size_t nf = static_cast<std::size_t>(fine_w_) * static_cast<std::size_t>(fine_h_);
  std::vector<std::uint32_t> count(nf + 1, 0);
  auto box_cells = [&](const ProfileSegment& sg, auto&& visit) {
    Eigen::Vector2d lo = sg.a.cwiseMin(sg.b), hi = sg.a.cwiseMax(sg.b);
    if (sg.kind == ProfileSegment::Kind::arc) {
      for (int k = 0; k <= 16; ++k) {
        const double t = sg.angle0 + (sg.angle1 - sg.angle0) * k / 16.0;
        const Eigen::Vector2d q = sg.center + sg.radius * Eigen::Vector2d(std::cos(t), std::sin(t));
        lo = lo.cwiseMin(q);
        hi = hi.cwiseMax(q);
      }
      lo.array() -= sg.radius * 0.02;
      hi.array() += sg.radius * 0.02;
    }
    lo.array() -= fine_reach_;
    hi.array() += fine_reach_;
    const int x0 = std::max(0, static_cast<int>(std::floor((lo.x() - grid_origin_.x()) / fine_size_)));
    const int y0 = std::max(0, static_cast<int>(std::floor((lo.y() - grid_origin_.y()) / fine_size_)));
    const int x1 = std::min(fine_w_ - 1, static_cast<int>(std::floor((hi.x() - grid_origin_.x()) / fine_size_)));
    const int y1 = std::min(fine_h_ - 1, static_cast<int>(std::floor((hi.y() - grid_origin_.y()) / fine_size_)));
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) visit(static_cast<std::size_t>(y) * static_cast<std::size_t>(fine_w_) + static_cast<std::size_t>(x));
    }
  };
  for (const auto& sg : segments_) box_cells(sg, [&](std::size_t c) { ++count[c + 1]; });
  for (std::size_t c = 0; c < nf; ++c) count[c + 1] += count[c];
  fine_first_ = count;
  fine_items_.resize(count[nf]);
  std::vector<std::uint32_t> fill(count.begin(), count.end() - 1);
  for (std::size_t i = 0; i < segments_.size(); ++i) {
    box_cells(segments_[i], [&](std::size_t c) { fine_items_[fill[c]++] = static_cast<std::uint32_t>(i); });
  }
}

void ProfileCurve::nearest_on(std::size_t index, const Eigen::Vector2d& q, ProfileHit& best, double& best_d2) const noexcept {
  const ProfileSegment& s = segments_[index];
  const std::size_t n = segments_.size();
  if (s.kind == ProfileSegment::Kind::line) {
    const Eigen::Vector2d ab = s.b - s.a;
    const double l2 = ab.squaredNorm();
    double t = l2 > 0 ? (q - s.a).dot(ab) / l2 : 0.0;
    t = std::clamp(t, 0.0, 1.0);
    const Eigen::Vector2d foot = s.a + t * ab;
    const double d2 = (q - foot).squaredNorm();
    if (d2 >= best_d2) return;
    best_d2 = d2;
    best.foot = foot;
    best.u = s.u0 + t * s.length;
    best.curvature = 0.0;
    best.normal = t <= 0.0 ? vertex_normals_[index] : t >= 1.0 ? vertex_normals_[(index + 1) % n] : line_normal(s);
    const double side = (q - foot).dot(best.normal);
    best.distance = std::copysign(std::sqrt(d2), side);
    return;
  }
  const Eigen::Vector2d w = q - s.center;
  const double r = w.norm();
  double phi = std::atan2(w.y(), w.x());
  double rel = phi - s.angle0;
  rel -= kTwoPi * std::floor(rel / kTwoPi);
  if (rel <= s.angle1 - s.angle0 && r > 0.0) {
    const double d2 = (r - s.radius) * (r - s.radius);
    if (d2 >= best_d2) return;
    best_d2 = d2;
    phi = s.angle0 + rel;
    best.normal = Eigen::Vector2d(std::cos(phi), std::sin(phi));
    best.foot = s.center + s.radius * best.normal;
    best.u = s.u0 + s.radius * rel;
    best.curvature = 1.0 / s.radius;
    best.distance = r - s.radius;
    return;
  }
  const double da = (q - s.a).squaredNorm();
  const double db = (q - s.b).squaredNorm();
  const bool at_start = da <= db;
  const double d2 = at_start ? da : db;
  if (d2 >= best_d2) return;
  best_d2 = d2;
  best.foot = at_start ? s.a : s.b;
  best.u = at_start ? s.u0 : s.u0 + s.length;
  best.curvature = 1.0 / s.radius;
  best.normal = at_start ? vertex_normals_[index] : vertex_normals_[(index + 1) % n];
  best.distance = std::copysign(std::sqrt(d2), (q - best.foot).dot(best.normal));
}

ProfileHit ProfileCurve::nearest(const Eigen::Vector2d& q) const noexcept {
  ProfileHit best;
  double best_d2 = std::numeric_limits<double>::max();
  if (!cells_.empty()) {
    // Near the curve: the fine cell's few segments give the answer when it lies within their reach.
    const int fx = static_cast<int>(std::floor((q.x() - grid_origin_.x()) / fine_size_));
    const int fy = static_cast<int>(std::floor((q.y() - grid_origin_.y()) / fine_size_));
    if (fx >= 0 && fy >= 0 && fx < fine_w_ && fy < fine_h_) {
      const std::size_t c = static_cast<std::size_t>(fy) * static_cast<std::size_t>(fine_w_) + static_cast<std::size_t>(fx);
      for (std::uint32_t k = fine_first_[c]; k < fine_first_[c + 1]; ++k) nearest_on(fine_items_[k], q, best, best_d2);
      // Every segment not listed lies farther than the reach from the whole cell.
      if (best_d2 <= fine_reach_ * fine_reach_) return best;
    }
    const int gx = static_cast<int>(std::floor((q.x() - grid_origin_.x()) / cell_size_));
    const int gy = static_cast<int>(std::floor((q.y() - grid_origin_.y()) / cell_size_));
    if (gx >= 0 && gy >= 0 && gx < grid_w_ && gy < grid_h_) {
      const Cell& c = cells_[static_cast<std::size_t>(gy) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(gx)];
      for (std::uint32_t k = 0; k < c.count; ++k) nearest_on(candidates_[c.first + k], q, best, best_d2);
      return best;
    }
  }
  for (std::size_t i = 0; i < segments_.size(); ++i) nearest_on(i, q, best, best_d2);
  return best;
}

double ProfileCurve::distance_lower_bound(const Eigen::Vector2d& q) const noexcept {
  if (cells_.empty()) return std::fabs(nearest(q).distance);
  const int gx = static_cast<int>(std::floor((q.x() - grid_origin_.x()) / cell_size_));
  const int gy = static_cast<int>(std::floor((q.y() - grid_origin_.y()) / cell_size_));
  if (gx >= 0 && gy >= 0 && gx < grid_w_ && gy < grid_h_) {
    return cells_[static_cast<std::size_t>(gy) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(gx)].lower_bound;
  }
  // Outside the grid: the distance to the bounding box is a lower bound.
  const Eigen::Vector2d outside = (min_ - q).cwiseMax(q - max_).cwiseMax(Eigen::Vector2d::Zero());
  return outside.norm();
}

ProfileCurve::Bound ProfileCurve::signed_lower_bound(const Eigen::Vector2d& q) const noexcept {
  if (cells_.empty()) {
    const double d = nearest(q).distance;
    return {std::fabs(d), d > 0 ? 1 : -1};
  }
  const int gx = static_cast<int>(std::floor((q.x() - grid_origin_.x()) / cell_size_));
  const int gy = static_cast<int>(std::floor((q.y() - grid_origin_.y()) / cell_size_));
  if (gx >= 0 && gy >= 0 && gx < grid_w_ && gy < grid_h_) {
    const Cell& c = cells_[static_cast<std::size_t>(gy) * static_cast<std::size_t>(grid_w_) + static_cast<std::size_t>(gx)];
    return {c.lower_bound, c.side};
  }
  return {distance_lower_bound(q), 1};  // outside the grid is outside the curve's bounding box
}

std::pair<Eigen::Vector2d, Eigen::Vector2d> ProfileCurve::at(double u) const noexcept {
  if (segments_.empty()) return {Eigen::Vector2d::Zero(), Eigen::Vector2d::UnitY()};
  u = std::clamp(u, 0.0, length_);
  auto it = std::upper_bound(segments_.begin(), segments_.end(), u, [](double v, const ProfileSegment& s) { return v < s.u0; });
  const ProfileSegment& s = *(it == segments_.begin() ? it : std::prev(it));
  const double local = std::clamp(u - s.u0, 0.0, s.length);
  if (s.kind == ProfileSegment::Kind::line) {
    const double t = s.length > 0 ? local / s.length : 0.0;
    return {s.a + t * (s.b - s.a), line_normal(s)};
  }
  const double phi = s.angle0 + local / s.radius;
  const Eigen::Vector2d n(std::cos(phi), std::sin(phi));
  return {s.center + s.radius * n, n};
}

// ---------------------------------------------------------------------------------------------------
// TunnelProfile

void TunnelProfile::close_without_cut() {
  design_ = closed_;
  periodic_ = true;
  open_bottom_ = false;
  surface_length_ = design_.length();
}

Result<TunnelProfile> TunnelProfile::circular(double radius_m, std::optional<double> bottom_y_m, bool open_bottom) {
  if (!(radius_m > 0.0)) return fail(Errc::invalid_argument, "radius_m must be positive (got {})", radius_m);
  TunnelProfile p;
  p.type_ = Type::circular;
  p.radius_m = radius_m;
  p.open_bottom_ = open_bottom;
  p.closed_ = ProfileCurve({make_arc(Eigen::Vector2d::Zero(), radius_m, -kPi / 2, 1.5 * kPi)});
  if (!bottom_y_m || *bottom_y_m <= -radius_m) {
    p.close_without_cut();
    return p;
  }
  const double b = *bottom_y_m;
  if (b >= radius_m) {
    return fail(Errc::invalid_argument, "bottom_y_m ({}) must lie below the crown (radius {})", b, radius_m);
  }
  p.bottom_y_ = b;
  const double a0 = std::asin(b / radius_m);
  auto arc = make_arc(Eigen::Vector2d::Zero(), radius_m, a0, kPi - a0);
  auto chord = make_line(arc.b, arc.a, true);
  p.surface_length_ = arc.length + (open_bottom ? 0.0 : chord.length);
  p.design_ = ProfileCurve({arc, chord});
  return p;
}

Result<TunnelProfile> TunnelProfile::horseshoe(double arch_radius_m, double wall_height_m, std::optional<double> bottom_y_m,
                                               bool open_bottom) {
  const double r = arch_radius_m;
  const double h = wall_height_m;
  if (!(r > 0.0)) return fail(Errc::invalid_argument, "arch_radius_m must be positive (got {})", r);
  if (!(h >= 0.0)) return fail(Errc::invalid_argument, "wall_height_m must not be negative (got {})", h);
  TunnelProfile p;
  p.type_ = Type::horseshoe;
  p.radius_m = r;
  p.wall_height_m = h;
  p.open_bottom_ = open_bottom;
  // The closed shape behind an open bottom continues the side walls well below the cut (the simulator
  // offsets it to build the excavated walls, which must not end in a ledge at the floor).
  const double foot = (bottom_y_m && open_bottom) ? std::min(-h, *bottom_y_m) - std::max(2.0, 0.5 * r) : -h;
  const Eigen::Vector2d br(r, foot), bl(-r, foot), sr(r, 0.0), sl(-r, 0.0);
  std::vector<ProfileSegment> closed;
  if (foot < 0) closed.push_back(make_line(br, sr));
  closed.push_back(make_arc(Eigen::Vector2d::Zero(), r, 0.0, kPi));
  if (foot < 0) closed.push_back(make_line(sl, bl));
  closed.push_back(make_line(foot < 0 ? bl : sl, foot < 0 ? br : sr));
  // Start the closed loop at the bottom (the middle of the invert), like the circle.
  if (!closed.empty()) {
    ProfileSegment inv = closed.back();
    closed.pop_back();
    const Eigen::Vector2d mid = 0.5 * (inv.a + inv.b);
    std::vector<ProfileSegment> loop{make_line(mid, inv.b)};
    loop.insert(loop.end(), closed.begin(), closed.end());
    loop.push_back(make_line(inv.a, mid));
    p.closed_ = ProfileCurve(std::move(loop));
  }
  if (!bottom_y_m) {
    p.close_without_cut();
    return p;
  }
  const double b = *bottom_y_m;
  if (b < -h - 1e-9) {
    return fail(Errc::invalid_argument,
                "bottom_y_m ({}) lies below the foot of the side walls (-wall_height_m = {}); the horseshoe has no "
                "outline there",
                b, -h);
  }
  if (b >= r) return fail(Errc::invalid_argument, "bottom_y_m ({}) must lie below the crown ({})", b, r);
  p.bottom_y_ = b;
  std::vector<ProfileSegment> design;
  if (b < 0.0) {
    design.push_back(make_line({r, b}, sr));
    design.push_back(make_arc(Eigen::Vector2d::Zero(), r, 0.0, kPi));
    design.push_back(make_line(sl, {-r, b}));
  } else {
    const double a0 = std::asin(b / r);
    design.push_back(make_arc(Eigen::Vector2d::Zero(), r, a0, kPi - a0));
  }
  auto chord = make_line(design.back().b, design.front().a, true);
  p.surface_length_ = 0.0;
  for (const auto& s : design) p.surface_length_ += s.length;
  if (!open_bottom) p.surface_length_ += chord.length;
  design.push_back(chord);
  p.design_ = ProfileCurve(std::move(design));
  return p;
}

Result<TunnelProfile> TunnelProfile::polyline(std::vector<Eigen::Vector2d> poly, std::optional<double> bottom_y_m,
                                              bool open_bottom) {
  // Drop repeated vertices (and a closing vertex equal to the first).
  std::vector<Eigen::Vector2d> pts;
  for (const auto& q : poly) {
    if (pts.empty() || (q - pts.back()).norm() > 1e-6) pts.push_back(q);
  }
  while (pts.size() > 1 && (pts.front() - pts.back()).norm() <= 1e-6) pts.pop_back();
  if (pts.size() < 3) return fail(Errc::invalid_argument, "a polyline needs at least 3 distinct points (got {})", pts.size());
  double area2 = 0.0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const auto& a = pts[i];
    const auto& b = pts[(i + 1) % pts.size()];
    area2 += a.x() * b.y() - b.x() * a.y();
  }
  if (std::fabs(area2) < 1e-9) return fail(Errc::invalid_argument, "the polyline encloses no area");
  if (area2 < 0) std::reverse(pts.begin(), pts.end());
  TunnelProfile p;
  p.type_ = Type::polyline;
  p.polygon = pts;
  p.open_bottom_ = open_bottom;
  const std::size_t n = pts.size();
  std::size_t lowest = 0;
  for (std::size_t i = 1; i < n; ++i) {
    if (pts[i].y() < pts[lowest].y() || (pts[i].y() == pts[lowest].y() && pts[i].x() > pts[lowest].x())) lowest = i;
  }
  std::vector<ProfileSegment> closed;
  for (std::size_t k = 0; k < n; ++k) {
    const auto& a = pts[(lowest + k) % n];
    const auto& b = pts[(lowest + k + 1) % n];
    closed.push_back(make_line(a, b));
  }
  p.closed_ = ProfileCurve(closed);
  if (!bottom_y_m || *bottom_y_m <= p.closed_.min_y()) {
    p.close_without_cut();
    return p;
  }
  const double b = *bottom_y_m;
  if (b >= p.closed_.max_y()) return fail(Errc::invalid_argument, "bottom_y_m ({}) lies above the whole profile", b);
  p.bottom_y_ = b;
  // Find the crossings of y = b: one upward (right side for a counter-clockwise outline), one downward.
  std::vector<std::size_t> up, down;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& a = pts[i];
    const auto& c = pts[(i + 1) % n];
    if (a.y() < b && c.y() >= b) up.push_back(i);
    if (a.y() >= b && c.y() < b) down.push_back(i);
  }
  if (up.size() != 1 || down.size() != 1) {
    return fail(Errc::invalid_argument,
                "the polyline crosses bottom_y_m = {} {} times; a tunnel outline must cross it exactly twice", b,
                up.size() + down.size());
  }
  auto cross = [&](std::size_t i) {
    const auto& a = pts[i];
    const auto& c = pts[(i + 1) % n];
    const double t = (b - a.y()) / (c.y() - a.y());
    return Eigen::Vector2d(a.x() + t * (c.x() - a.x()), b);
  };
  const Eigen::Vector2d x_up = cross(up[0]);
  const Eigen::Vector2d x_down = cross(down[0]);
  std::vector<Eigen::Vector2d> chain{x_up};
  for (std::size_t i = (up[0] + 1) % n;; i = (i + 1) % n) {
    chain.push_back(pts[i]);
    if (i == down[0]) break;
  }
  chain.push_back(x_down);
  std::vector<ProfileSegment> design;
  for (std::size_t i = 0; i + 1 < chain.size(); ++i) {
    if ((chain[i + 1] - chain[i]).norm() > 1e-9) design.push_back(make_line(chain[i], chain[i + 1]));
  }
  p.surface_length_ = 0.0;
  for (const auto& s : design) p.surface_length_ += s.length;
  auto chord = make_line(x_down, x_up, true);
  if (!open_bottom) p.surface_length_ += chord.length;
  design.push_back(chord);
  p.design_ = ProfileCurve(std::move(design));
  return p;
}

// ---------------------------------------------------------------------------------------------------
// TunnelAxis

namespace {

Eigen::Vector3d rotate_about(const Eigen::Vector3d& axis_unit, const Eigen::Vector3d& w, double angle) {
  return w * std::cos(angle) + axis_unit.cross(w) * std::sin(angle);
}

}  // namespace

Result<TunnelAxis> TunnelAxis::straight(const Eigen::Vector3d& start, const Eigen::Vector3d& end, const Eigen::Vector3d& up) {
  TunnelAxis a;
  a.type_ = Type::straight;
  a.start = start;
  a.end = end;
  a.up = up;
  const Eigen::Vector3d d = end - start;
  a.length_ = d.norm();
  if (!(a.length_ > 1e-6)) return fail(Errc::invalid_argument, "start and end are the same point");
  const Eigen::Vector3d t = d / a.length_;
  const Eigen::Vector3d vv = up - up.dot(t) * t;
  if (!(up.norm() > 0.0) || vv.norm() < 1e-6 * up.norm()) {
    return fail(Errc::invalid_argument, "up must not be parallel to the axis");
  }
  a.frame0_.origin = start;
  a.frame0_.t = t;
  a.frame0_.v = vv.normalized();
  a.frame0_.l = t.cross(a.frame0_.v);
  return a;
}

Result<TunnelAxis> TunnelAxis::curved(const Eigen::Vector3d& start, double heading_deg, double radius_m, double length_m,
                                      double grade, const Eigen::Vector3d& up) {
  TunnelAxis a;
  a.type_ = Type::curved;
  a.start = start;
  a.up = up;
  a.heading_deg = heading_deg;
  a.radius_m = radius_m;
  a.grade = grade;
  if (!(up.norm() > 0.0)) return fail(Errc::invalid_argument, "up must not be zero");
  if (!(std::fabs(radius_m) >= 1.0)) return fail(Errc::invalid_argument, "radius_m must be at least 1 m in magnitude (got {})", radius_m);
  if (!(length_m > 0.0)) return fail(Errc::invalid_argument, "length_m must be positive (got {})", length_m);
  if (!(std::fabs(grade) < 1.0)) return fail(Errc::invalid_argument, "grade must be between -1 and 1 (got {})", grade);
  const Eigen::Vector3d u = up.normalized();
  Eigen::Vector3d ex = Eigen::Vector3d::UnitX() - u.x() * u;
  if (ex.norm() < 1e-6) ex = Eigen::Vector3d::UnitY() - u.y() * u;
  ex.normalize();
  const Eigen::Vector3d ey = u.cross(ex);
  const double hd = heading_deg * kPi / 180.0;
  const Eigen::Vector3d h0 = std::cos(hd) * ex + std::sin(hd) * ey;
  a.up_unit_ = u;
  a.sigma_ = radius_m > 0 ? 1.0 : -1.0;
  a.abs_radius_ = std::fabs(radius_m);
  a.center_ = start + radius_m * u.cross(h0);
  a.rho0_ = start - a.center_;
  a.stretch_ = std::sqrt(1.0 + grade * grade);
  a.length_ = length_m;
  a.horizontal_length_ = length_m / a.stretch_;
  if (a.horizontal_length_ / a.abs_radius_ > kPi) {
    return fail(Errc::invalid_argument, "a curved axis may turn at most 180 degrees (length_m {} on radius_m {} turns {:.0f})",
                length_m, radius_m, a.horizontal_length_ / a.abs_radius_ * 180.0 / kPi);
  }
  a.end = a.frame(length_m).origin;
  return a;
}

Result<TunnelAxis> TunnelAxis::landxml(std::shared_ptr<const LandXmlAxis> alignment) {
  if (!alignment) return fail(Errc::internal, "no LandXML alignment");
  TunnelAxis a;
  a.type_ = Type::landxml;
  a.length_ = alignment->length();
  a.landxml_ = std::move(alignment);
  a.start = a.frame(0.0).origin;
  a.end = a.frame(a.length_).origin;
  return a;
}

const char* TunnelAxis::type_name() const noexcept {
  switch (type_) {
    case Type::straight: return "straight";
    case Type::curved: return "curved";
    case Type::landxml: return "landxml";
  }
  return "straight";
}

TunnelAxis::Frame TunnelAxis::frame(double s) const noexcept {
  if (type_ == Type::landxml) return landxml_->frame(s);
  if (type_ == Type::straight) {
    Frame f = frame0_;
    f.origin = start + s * frame0_.t;
    return f;
  }
  const double h = s / stretch_;
  const double theta = sigma_ * h / abs_radius_;
  const Eigen::Vector3d rho = rotate_about(up_unit_, rho0_, theta);
  Frame f;
  f.origin = center_ + rho + up_unit_ * (grade * h);
  const Eigen::Vector3d d1 = (sigma_ / abs_radius_) * up_unit_.cross(rho) + grade * up_unit_;
  f.t = d1.normalized();
  f.v = (up_unit_ - up_unit_.dot(f.t) * f.t).normalized();
  f.l = f.t.cross(f.v);
  return f;
}

TunnelAxis::Local TunnelAxis::local(const Eigen::Vector3d& p) const noexcept {
  if (type_ == Type::landxml) return landxml_->local(p);
  if (type_ == Type::straight) {
    const Eigen::Vector3d d = p - start;
    return {d.dot(frame0_.t), d.dot(frame0_.l), d.dot(frame0_.v)};
  }
  // The foot of P on the helix solves (P - C(h)).C'(h) = 0. With r and psi the horizontal distance and
  // angle of P about the circle's centre (psi from rho0, positive about up) and z its height, this is the
  // scalar equation sigma r sin(psi - sigma h / R) + g (z - g h) = 0: exact for g = 0 at h = sigma psi R,
  // a couple of Newton steps otherwise.
  const Eigen::Vector3d w = p - center_;
  const double z = w.dot(up_unit_);
  const Eigen::Vector3d wh = w - z * up_unit_;
  const double r = wh.norm();
  double psi = std::atan2(rho0_.cross(wh).dot(up_unit_), rho0_.dot(wh));
  // Unwrap around the middle of the arc so that the whole span is continuous.
  const double mid = sigma_ * 0.5 * horizontal_length_ / abs_radius_;
  psi = mid + std::remainder(psi - mid, kTwoPi);
  double h = sigma_ * psi * abs_radius_;
  if (grade != 0.0) {
    for (int it = 0; it < 6; ++it) {
      const double a = psi - sigma_ * h / abs_radius_;
      const double f = sigma_ * r * std::sin(a) + grade * (z - grade * h);
      const double df = -(r / abs_radius_) * std::cos(a) - grade * grade;
      if (std::fabs(df) < 1e-15) break;
      const double step = f / df;
      h -= step;
      if (std::fabs(step) < 1e-11) break;
    }
  }
  const double s = h * stretch_;
  const Frame f = frame(s);
  const Eigen::Vector3d d = p - f.origin;
  return {s, d.dot(f.l), d.dot(f.v)};
}

Eigen::Vector3d TunnelAxis::point(double s, double x, double y) const noexcept {
  const Frame f = frame(s);
  return f.origin + x * f.l + y * f.v;
}

double TunnelAxis::lipschitz(double reach) const noexcept {
  if (type_ == Type::landxml) return landxml_->lipschitz(reach);
  if (type_ == Type::straight) return 1.0;
  // Section coordinates move at most as fast as the point on a flat curve; the grade tilts the section
  // planes a little, and points on the inside of the bend see the planes converge.
  return std::max(1.0, abs_radius_ / std::max(abs_radius_ - reach, 0.5 * abs_radius_)) * stretch_;
}

// ---------------------------------------------------------------------------------------------------
// TunnelDesign

DesignPoint TunnelDesign::locate(const Eigen::Vector3d& p) const noexcept {
  const auto loc = axis.local(p);
  const ProfileHit hit = profile.design().nearest({loc.x, loc.y});
  DesignPoint d;
  d.s = loc.s;
  d.x = loc.x;
  d.y = loc.y;
  d.deviation = hit.distance;
  d.u = hit.u;
  d.angle_deg = profile_angle_deg(hit.foot);
  d.curvature = hit.curvature;
  d.in_span = loc.s >= 0.0 && loc.s <= axis.length();
  d.on_surface = !(profile.open_bottom() && profile.bottom_y() && hit.foot.y() <= *profile.bottom_y() + 1e-9);
  return d;
}

Eigen::Vector3d TunnelDesign::surface_point(double s, double u, double deviation) const noexcept {
  const auto [foot, normal] = profile.design().at(u);
  const Eigen::Vector2d q = foot + deviation * normal;
  return axis.point(s, q.x(), q.y());
}

namespace {

std::string vec3(const Eigen::Vector3d& v) { return fmt::format("[{:.6f}, {:.6f}, {:.6f}]", v.x(), v.y(), v.z()); }

}  // namespace

std::string TunnelDesign::to_yaml() const {
  std::string y;
  if (!name.empty()) y += fmt::format("name: \"{}\"\n", name);
  y += fmt::format("units: {}\nallowable_error_m: {:.6f}\n", units, allowable_error_m);
  if (chainage_offset_m != 0.0) y += fmt::format("chainage_at_start_m: {:.6f}\n", chainage_offset_m);
  if (!crs.empty()) {
    std::string quoted;  // YAML single-quoted: ' doubled
    for (char c : crs) quoted += c == '\'' ? std::string("''") : std::string(1, c == '\n' ? ' ' : c);
    y += fmt::format("crs: '{}'\n", quoted);
  }
  y += "axis:\n";
  if (const auto* lx = axis.landxml_alignment()) {
    const auto& o = lx->options();
    y += fmt::format("  type: landxml\n  file: \"{}\"\n  alignment: \"{}\"\n  prof_align: \"{}\"\n  origin: {}\n", lx->file(), o.alignment,
                     o.prof_align, vec3(o.origin));
  } else if (axis.type() == TunnelAxis::Type::straight) {
    y += fmt::format("  type: straight\n  start: {}\n  end: {}\n  up: {}\n", vec3(axis.start), vec3(axis.end), vec3(axis.up));
  } else {
    y += fmt::format("  type: curved\n  start: {}\n  heading_deg: {:.6f}\n  radius_m: {:.6f}\n  length_m: {:.6f}\n  grade: {:.6f}\n  up: {}\n",
                     vec3(axis.start), axis.heading_deg, axis.radius_m, axis.length(), axis.grade, vec3(axis.up));
  }
  y += "profile:\n";
  switch (profile.type()) {
    case TunnelProfile::Type::circular: y += fmt::format("  type: circular\n  radius_m: {:.6f}\n", profile.radius_m); break;
    case TunnelProfile::Type::horseshoe:
      y += fmt::format("  type: horseshoe\n  arch_radius_m: {:.6f}\n  wall_height_m: {:.6f}\n", profile.radius_m, profile.wall_height_m);
      break;
    case TunnelProfile::Type::polyline:
      y += "  type: polyline\n  points:\n";
      for (const auto& q : profile.polygon) y += fmt::format("    - [{:.6f}, {:.6f}]\n", q.x(), q.y());
      break;
  }
  if (profile.bottom_y()) {
    y += fmt::format("  bottom_y_m: {:.6f}\n  open_bottom: {}\n", *profile.bottom_y(), profile.open_bottom() ? "true" : "false");
  }
  return y;
}

namespace {

Result<Eigen::Vector3d> vector3(const ConfigNode& parent, std::string_view key) {
  auto c = parent.child(key);
  if (!c) return fail(c.error());
  auto v = c->as_list<double>();
  if (!v) return fail(v.error());
  if (v->size() != 3) return fail(c->error(Errc::parse_error, fmt::format("expected [x, y, z], got {} numbers", v->size())));
  return Eigen::Vector3d((*v)[0], (*v)[1], (*v)[2]);
}

Result<Eigen::Vector2d> vector2(const ConfigNode& node) {
  auto v = node.as_list<double>();
  if (!v) return fail(v.error());
  if (v->size() != 2) return fail(node.error(Errc::parse_error, fmt::format("expected [x, y], got {} numbers", v->size())));
  return Eigen::Vector2d((*v)[0], (*v)[1]);
}

Result<double> positive(const ConfigNode& parent, std::string_view key) {
  auto c = parent.child(key);
  if (!c) return fail(c.error());
  auto v = c->as<double>();
  if (!v) return fail(v.error());
  if (!(*v > 0.0)) return fail(c->error(Errc::invalid_argument, fmt::format("must be positive (got {})", *v)));
  return *v;
}

// Two columns of numbers; '#' starts a comment line (the RMTSA sections end with comments in GB18030).
Result<std::vector<Eigen::Vector2d>> read_profile_file(const std::filesystem::path& file, const ConfigNode& where) {
  auto text = read_file(file);
  if (!text) return fail(where.error(Errc::not_found, fmt::format("cannot read the profile file {}", file.string())));
  std::vector<Eigen::Vector2d> pts;
  std::istringstream in(*text);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const auto first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    for (char& c : line) {
      if (c == ',' || c == ';') c = ' ';
    }
    std::istringstream ls(line);
    double x = 0, y = 0;
    if (!(ls >> x >> y) || !std::isfinite(x) || !std::isfinite(y)) {
      return fail(Errc::parse_error, "{}:{}: expected two numbers (x y), got '{}'", file.string(), number, line.substr(0, 60));
    }
    pts.emplace_back(x, y);
  }
  return pts;
}

}  // namespace

Result<TunnelDesign> parse_tunnel_design(const ConfigNode& node) {
  if (!node.is_map()) return fail(node.error(Errc::parse_error, "a tunnel design must be a map (units, allowable_error_m, axis, profile)"));
  LITHOSCAN_TRY(node.check_keys({"name", "description", "units", "allowable_error_m", "chainage_at_start_m", "axis", "profile", "crs"}));
  TunnelDesign d;
  d.source = node.source();
  auto name = node.get_or<std::string>("name", "");
  if (!name) return fail(name.error());
  d.name = *name;
  auto units = node.get<std::string>("units");
  if (!units) return fail(units.error());
  if (*units != "m") return fail(node.child("units")->error(Errc::invalid_argument, fmt::format("only metres are supported (units: m), got '{}'", *units)));
  auto allowable = positive(node, "allowable_error_m");
  if (!allowable) return fail(allowable.error());
  d.allowable_error_m = *allowable;
  auto offset = node.get_or<double>("chainage_at_start_m", 0.0);
  if (!offset) return fail(offset.error());
  d.chainage_offset_m = *offset;
  const bool offset_given = node.has("chainage_at_start_m");
  auto crs = node.get_or<std::string>("crs", "");
  if (!crs) return fail(crs.error());
  d.crs = *crs;
  if (!d.crs.empty() && std::all_of(d.crs.begin(), d.crs.end(), [](char c) { return c >= '0' && c <= '9'; })) d.crs = "EPSG:" + d.crs;

  auto axis = node.child("axis");
  if (!axis) return fail(axis.error());
  auto type = axis->get<std::string>("type");
  if (!type) return fail(type.error());
  Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  if (axis->has("up")) {
    auto u = vector3(*axis, "up");
    if (!u) return fail(u.error());
    up = *u;
  }
  if (*type == "straight") {
    LITHOSCAN_TRY(axis->check_keys({"type", "start", "end", "up"}));
    auto start = vector3(*axis, "start");
    if (!start) return fail(start.error());
    auto end = vector3(*axis, "end");
    if (!end) return fail(end.error());
    auto a = TunnelAxis::straight(*start, *end, up);
    if (!a) return fail(axis->error(a.error().code, a.error().message));
    d.axis = *a;
  } else if (*type == "curved") {
    LITHOSCAN_TRY(axis->check_keys({"type", "start", "heading_deg", "radius_m", "length_m", "grade", "up"}));
    auto start = vector3(*axis, "start");
    if (!start) return fail(start.error());
    auto heading = axis->get<double>("heading_deg");
    if (!heading) return fail(heading.error());
    auto radius = axis->get<double>("radius_m");
    if (!radius) return fail(radius.error());
    auto length = positive(*axis, "length_m");
    if (!length) return fail(length.error());
    auto grade = axis->get_or<double>("grade", 0.0);
    if (!grade) return fail(grade.error());
    auto a = TunnelAxis::curved(*start, *heading, *radius, *length, *grade, up);
    if (!a) return fail(axis->error(a.error().code, a.error().message));
    d.axis = *a;
  } else if (*type == "landxml") {
    // A LandXML 1.2 alignment (models/landxml.hpp); chainage = its station unless chainage_at_start_m says otherwise.
    LITHOSCAN_TRY(axis->check_keys({"type", "file", "alignment", "prof_align", "origin"}));
    auto file = axis->get<std::string>("file");
    if (!file) return fail(file.error());
    std::filesystem::path path(*file);
    if (path.is_relative()) path = std::filesystem::path(d.source).parent_path() / path;
    std::error_code absolute_ec;  // absolute, so that to_yaml() (a run's design.yaml) still finds it
    if (auto abs = std::filesystem::absolute(path, absolute_ec); !absolute_ec) path = abs.lexically_normal();
    LandXmlAxis::Options lo;
    auto alignment = axis->get_or<std::string>("alignment", "");
    if (!alignment) return fail(alignment.error());
    lo.alignment = *alignment;
    auto prof = axis->get_or<std::string>("prof_align", "");
    if (!prof) return fail(prof.error());
    lo.prof_align = *prof;
    if (axis->has("origin")) {
      auto o = vector3(*axis, "origin");
      if (!o) return fail(o.error());
      lo.origin = *o;
    }
    auto loaded = LandXmlAxis::load(path, lo);
    if (!loaded) return fail(axis->error(loaded.error().code, loaded.error().message));
    if (!offset_given) d.chainage_offset_m = loaded->station_start();
    auto a = TunnelAxis::landxml(std::make_shared<const LandXmlAxis>(std::move(*loaded)));
    if (!a) return fail(axis->error(a.error().code, a.error().message));
    d.axis = *a;
  } else {
    return fail(axis->child("type")->error(Errc::invalid_argument, fmt::format("unknown axis type '{}' (types: straight, curved, landxml)", *type)));
  }

  auto profile = node.child("profile");
  if (!profile) return fail(profile.error());
  auto ptype = profile->get<std::string>("type");
  if (!ptype) return fail(ptype.error());
  std::optional<double> bottom;
  if (auto b = profile->optional_child("bottom_y_m")) {
    auto v = b->as<double>();
    if (!v) return fail(v.error());
    bottom = *v;
  }
  auto open = profile->get_or<bool>("open_bottom", true);
  if (!open) return fail(open.error());
  Result<TunnelProfile> made = fail(Errc::internal, "no profile");
  if (*ptype == "circular") {
    LITHOSCAN_TRY(profile->check_keys({"type", "radius_m", "bottom_y_m", "open_bottom"}));
    auto r = positive(*profile, "radius_m");
    if (!r) return fail(r.error());
    made = TunnelProfile::circular(*r, bottom, *open);
  } else if (*ptype == "horseshoe") {
    LITHOSCAN_TRY(profile->check_keys({"type", "arch_radius_m", "wall_height_m", "bottom_y_m", "open_bottom"}));
    auto r = positive(*profile, "arch_radius_m");
    if (!r) return fail(r.error());
    auto h = profile->get<double>("wall_height_m");
    if (!h) return fail(h.error());
    made = TunnelProfile::horseshoe(*r, *h, bottom, *open);
  } else if (*ptype == "polyline") {
    LITHOSCAN_TRY(profile->check_keys({"type", "points", "file", "origin", "scale", "order", "bottom_y_m", "open_bottom"}));
    std::vector<Eigen::Vector2d> pts;
    if (auto list = profile->optional_child("points")) {
      auto items = list->elements();
      if (!items) return fail(items.error());
      for (const auto& item : *items) {
        auto q = vector2(item);
        if (!q) return fail(q.error());
        pts.push_back(*q);
      }
    } else if (auto file = profile->optional_child("file")) {
      auto name_text = file->as<std::string>();
      if (!name_text) return fail(name_text.error());
      std::filesystem::path path(*name_text);
      if (path.is_relative()) path = std::filesystem::path(d.source).parent_path() / path;
      auto read = read_profile_file(path, *file);
      if (!read) return fail(read.error());
      pts = std::move(*read);
    } else {
      return fail(profile->error(Errc::parse_error, "a polyline profile needs 'points' or 'file'"));
    }
    Eigen::Vector2d origin = Eigen::Vector2d::Zero();
    if (auto o = profile->optional_child("origin")) {
      auto q = vector2(*o);
      if (!q) return fail(q.error());
      origin = *q;
    }
    auto scale = profile->get_or<double>("scale", 1.0);
    if (!scale) return fail(scale.error());
    for (auto& q : pts) q = (q - origin) * *scale;
    auto order = profile->get_or<std::string>("order", "as_given");
    if (!order) return fail(order.error());
    if (*order == "angle") {
      // Digitised outlines (such as the RMTSA sections) list points by x; a tunnel outline is star-shaped
      // about its axis, so sorting by angle about the origin recovers the outline.
      std::stable_sort(pts.begin(), pts.end(),
                       [](const Eigen::Vector2d& a, const Eigen::Vector2d& b) { return std::atan2(a.y(), a.x()) < std::atan2(b.y(), b.x()); });
    } else if (*order != "as_given") {
      return fail(profile->child("order")->error(Errc::invalid_argument, fmt::format("unknown order '{}' (as_given, angle)", *order)));
    }
    made = TunnelProfile::polyline(std::move(pts), bottom, *open);
  } else {
    return fail(profile->child("type")->error(Errc::invalid_argument,
                                              fmt::format("unknown profile type '{}' (types: circular, horseshoe, polyline)", *ptype)));
  }
  if (!made) return fail(profile->error(made.error().code, made.error().message));
  d.profile = std::move(*made);
  return d;
}

Result<TunnelDesign> load_tunnel_design(const std::filesystem::path& file) {
  auto node = load_config_file(file);
  if (!node) return fail(node.error());
  return parse_tunnel_design(*node);
}

}  // namespace lithoscan
