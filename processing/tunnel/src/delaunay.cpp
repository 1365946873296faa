// SPDX-License-Identifier: GPL-3.0-or-later
// Sweep-hull Delaunay triangulation (after Sinclair's S-hull and the half-edge layout popularised by
// Delaunator; written from the algorithm's description). Points are inserted in order of distance from
// the circumcentre of a seed triangle, so each new point lies outside the current convex hull; it is
// connected to every hull edge it sees and the new edges are made locally Delaunay by Lawson flips.
//
// Half-edge e belongs to triangle e / 3 and runs from triangles[e] to triangles[next(e)]; halfedges[e] is
// its twin in the neighbouring triangle or -1 on the hull. Triangles are counter-clockwise.
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "lithoscan/processing/tunnel/surface.hpp"

namespace lithoscan::processing::tunnel {
namespace {

using V2 = Eigen::Vector2d;

// > 0 when a, b, c turn counter-clockwise.
inline double orient(const V2& a, const V2& b, const V2& c) noexcept {
  return (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
}

// True when p lies strictly inside the circumcircle of the counter-clockwise triangle a, b, c.
inline bool in_circle(const V2& a, const V2& b, const V2& c, const V2& p) noexcept {
  const double adx = a.x() - p.x(), ady = a.y() - p.y();
  const double bdx = b.x() - p.x(), bdy = b.y() - p.y();
  const double cdx = c.x() - p.x(), cdy = c.y() - p.y();
  const double ad = adx * adx + ady * ady, bd = bdx * bdx + bdy * bdy, cd = cdx * cdx + cdy * cdy;
  const double det = ad * (bdx * cdy - cdx * bdy) - bd * (adx * cdy - cdx * ady) + cd * (adx * bdy - bdx * ady);
  // A relative tolerance keeps co-circular points (grids) from flipping back and forth.
  const double scale = (ad + bd + cd) * (std::fabs(bdx * cdy) + std::fabs(cdx * bdy) + std::fabs(adx * cdy) + std::fabs(cdx * ady) +
                                         std::fabs(adx * bdy) + std::fabs(bdx * ady));
  return det > 1e-12 * scale;
}

inline double circumradius2(const V2& a, const V2& b, const V2& c) noexcept {
  const double dx = b.x() - a.x(), dy = b.y() - a.y(), ex = c.x() - a.x(), ey = c.y() - a.y();
  const double bl = dx * dx + dy * dy, cl = ex * ex + ey * ey;
  const double d = 0.5 / (dx * ey - dy * ex);
  const double x = (ey * bl - dy * cl) * d, y = (dx * cl - ex * bl) * d;
  return x * x + y * y;
}

inline V2 circumcenter(const V2& a, const V2& b, const V2& c) noexcept {
  const double dx = b.x() - a.x(), dy = b.y() - a.y(), ex = c.x() - a.x(), ey = c.y() - a.y();
  const double bl = dx * dx + dy * dy, cl = ex * ex + ey * ey;
  const double d = 0.5 / (dx * ey - dy * ex);
  return {a.x() + (ey * bl - dy * cl) * d, a.y() + (dx * cl - ex * bl) * d};
}

// Monotone in the angle of (dx, dy), in [0, 1).
inline double pseudo_angle(double dx, double dy) noexcept {
  const double p = dx / (std::fabs(dx) + std::fabs(dy));
  return (dy > 0.0 ? 3.0 - p : 1.0 + p) / 4.0;
}

class Builder {
 public:
  explicit Builder(std::span<const V2> pts) : p_(pts), n_(pts.size()) {}

  Delaunay2D run() {
    Delaunay2D out;
    if (n_ < 3) return out;
    // Work relative to the bounding-box centre for precision.
    V2 lo = p_[0], hi = p_[0];
    for (const auto& q : p_) {
      lo = lo.cwiseMin(q);
      hi = hi.cwiseMax(q);
    }
    const V2 mid = 0.5 * (lo + hi);
    pts_.resize(n_);
    for (std::size_t i = 0; i < n_; ++i) pts_[i] = p_[i] - mid;
    // Seed: the point nearest the centre, its nearest neighbour, and the point making the smallest circle.
    std::size_t i0 = 0, i1 = n_, i2 = n_;
    double best = std::numeric_limits<double>::max();
    for (std::size_t i = 0; i < n_; ++i) {
      const double d = pts_[i].squaredNorm();
      if (d < best) {
        best = d;
        i0 = i;
      }
    }
    best = std::numeric_limits<double>::max();
    for (std::size_t i = 0; i < n_; ++i) {
      const double d = (pts_[i] - pts_[i0]).squaredNorm();
      if (i != i0 && d > 0.0 && d < best) {
        best = d;
        i1 = i;
      }
    }
    if (i1 == n_) return out;
    best = std::numeric_limits<double>::max();
    for (std::size_t i = 0; i < n_; ++i) {
      if (i == i0 || i == i1) continue;
      if (std::fabs(orient(pts_[i0], pts_[i1], pts_[i])) < 1e-18) continue;
      const double r = circumradius2(pts_[i0], pts_[i1], pts_[i]);
      if (r < best) {
        best = r;
        i2 = i;
      }
    }
    if (i2 == n_) return out;  // every point on one line: no triangle
    if (orient(pts_[i0], pts_[i1], pts_[i2]) < 0.0) std::swap(i1, i2);
    center_ = circumcenter(pts_[i0], pts_[i1], pts_[i2]);

    std::vector<double> dist(n_);
    for (std::size_t i = 0; i < n_; ++i) dist[i] = (pts_[i] - center_).squaredNorm();
    std::vector<std::uint32_t> order(n_);
    std::iota(order.begin(), order.end(), 0u);
    std::sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) { return dist[a] < dist[b] || (dist[a] == dist[b] && a < b); });

    hash_size_ = static_cast<std::size_t>(std::ceil(std::sqrt(static_cast<double>(n_))));
    hash_.assign(hash_size_, -1);
    prev_.assign(n_, -1);
    next_.assign(n_, -1);
    hull_tri_.assign(n_, -1);
    tri_.reserve(6 * n_);
    he_.reserve(6 * n_);

    const auto s0 = static_cast<std::int32_t>(i0), s1 = static_cast<std::int32_t>(i1), s2 = static_cast<std::int32_t>(i2);
    next_[i0] = s1, next_[i1] = s2, next_[i2] = s0;
    prev_[i0] = s2, prev_[i1] = s0, prev_[i2] = s1;
    add_triangle(s0, s1, s2, -1, -1, -1);
    hull_tri_[i0] = 0, hull_tri_[i1] = 1, hull_tri_[i2] = 2;
    hash_insert(s0);
    hash_insert(s1);
    hash_insert(s2);
    std::int32_t hull_start = s0;

    V2 last(std::numeric_limits<double>::quiet_NaN(), 0.0);
    std::size_t skipped = 0;
    for (std::uint32_t k = 0; k < n_; ++k) {
      const std::uint32_t iu = order[k];
      const auto i = static_cast<std::int32_t>(iu);
      const V2& q = pts_[iu];
      if (k > 0 && (q - last).squaredNorm() <= 1e-20) {
        ++skipped;
        continue;
      }
      last = q;
      if (iu == i0 || iu == i1 || iu == i2) continue;
      // A visible hull edge, starting from the hull vertex nearest in angle.
      std::int32_t start = -1;
      const std::size_t key = hash_key(q);
      for (std::size_t j = 0; j < hash_size_; ++j) {
        start = hash_[(key + j) % hash_size_];
        if (start != -1 && start != next_[static_cast<std::size_t>(start)]) break;
      }
      start = prev_[static_cast<std::size_t>(start)];
      std::int32_t e = start;
      while (orient(pts_[static_cast<std::size_t>(e)], pts_[static_cast<std::size_t>(next_[static_cast<std::size_t>(e)])], q) >= 0.0) {
        e = next_[static_cast<std::size_t>(e)];
        if (e == start) {
          e = -1;
          break;
        }
      }
      if (e == -1) {  // on or inside the hull (numerically): a near-duplicate
        ++skipped;
        continue;
      }
      const auto eu = static_cast<std::size_t>(e);
      std::int32_t n = next_[eu];
      std::int32_t t = add_triangle(e, i, n, -1, -1, hull_tri_[eu]);
      hull_tri_[eu] = t;
      hull_tri_[iu] = t + 1;
      legalize(t + 2);
      // Forward along the hull.
      while (true) {
        const std::int32_t q2 = next_[static_cast<std::size_t>(n)];
        if (orient(pts_[static_cast<std::size_t>(n)], pts_[static_cast<std::size_t>(q2)], q) >= 0.0) break;
        t = add_triangle(n, i, q2, hull_tri_[iu], -1, hull_tri_[static_cast<std::size_t>(n)]);
        hull_tri_[iu] = t + 1;
        legalize(t + 2);
        next_[static_cast<std::size_t>(n)] = n;  // removed from the hull
        n = q2;
      }
      // Backward, when the search did not have to walk.
      if (e == start) {
        while (true) {
          const std::int32_t q2 = prev_[static_cast<std::size_t>(e)];
          if (orient(pts_[static_cast<std::size_t>(q2)], pts_[static_cast<std::size_t>(e)], q) >= 0.0) break;
          t = add_triangle(q2, i, e, -1, hull_tri_[static_cast<std::size_t>(e)], hull_tri_[static_cast<std::size_t>(q2)]);
          hull_tri_[static_cast<std::size_t>(q2)] = t;
          legalize(t + 2);
          next_[static_cast<std::size_t>(e)] = e;
          e = q2;
        }
      }
      prev_[iu] = e;
      next_[static_cast<std::size_t>(e)] = i;
      prev_[static_cast<std::size_t>(n)] = i;
      next_[iu] = n;
      hash_insert(i);
      hash_insert(e);
      hull_start = e;
    }
    out.skipped = skipped;
    out.triangles = std::move(tri_);
    out.halfedges = std::move(he_);
    std::int32_t v = hull_start;
    do {
      out.hull.push_back(static_cast<std::uint32_t>(v));
      v = next_[static_cast<std::size_t>(v)];
    } while (v != hull_start && out.hull.size() <= n_);
    return out;
  }

 private:
  std::size_t hash_key(const V2& q) const noexcept {
    const double a = pseudo_angle(q.x() - center_.x(), q.y() - center_.y());
    return static_cast<std::size_t>(std::floor(a * static_cast<double>(hash_size_))) % hash_size_;
  }
  void hash_insert(std::int32_t v) { hash_[hash_key(pts_[static_cast<std::size_t>(v)])] = v; }

  void link(std::int32_t a, std::int32_t b) {
    he_[static_cast<std::size_t>(a)] = b;
    if (b >= 0) he_[static_cast<std::size_t>(b)] = a;
  }

  // Triangle (i0, i1, i2) with the twins of its half-edges i0->i1, i1->i2, i2->i0; returns its first half-edge.
  std::int32_t add_triangle(std::int32_t i0, std::int32_t i1, std::int32_t i2, std::int32_t a, std::int32_t b, std::int32_t c) {
    const auto t = static_cast<std::int32_t>(tri_.size());
    tri_.push_back(static_cast<std::uint32_t>(i0));
    tri_.push_back(static_cast<std::uint32_t>(i1));
    tri_.push_back(static_cast<std::uint32_t>(i2));
    he_.push_back(-1);
    he_.push_back(-1);
    he_.push_back(-1);
    link(t, a);
    link(t + 1, b);
    link(t + 2, c);
    return t;
  }

  // Restores the empty-circle property across half-edge a (opposite the point just inserted) and,
  // after each flip, across the two edges now opposite that point.
  void legalize(std::int32_t a) {
    stack_.clear();
    std::size_t guard = 0;
    while (true) {
      const std::int32_t b = he_[static_cast<std::size_t>(a)];
      if (b >= 0 && ++guard < 1000000) {
        const std::int32_t a0 = a - a % 3, b0 = b - b % 3;
        const std::int32_t an = a0 + (a + 1) % 3, ap = a0 + (a + 2) % 3;
        const std::int32_t bn = b0 + (b + 1) % 3, bp = b0 + (b + 2) % 3;
        const auto P = tri_[static_cast<std::size_t>(a)], Q = tri_[static_cast<std::size_t>(an)];
        const auto L = tri_[static_cast<std::size_t>(ap)], R = tri_[static_cast<std::size_t>(bp)];
        if (in_circle(pts_[P], pts_[Q], pts_[L], pts_[R])) {
          tri_[static_cast<std::size_t>(a)] = R;
          tri_[static_cast<std::size_t>(b)] = L;
          const std::int32_t hbp = he_[static_cast<std::size_t>(bp)];
          const std::int32_t hap = he_[static_cast<std::size_t>(ap)];
          link(a, hbp);
          link(b, hap);
          link(ap, bp);
          if (hbp == -1 && hull_tri_[R] == bp) hull_tri_[R] = a;
          if (hap == -1 && hull_tri_[L] == ap) hull_tri_[L] = b;
          stack_.push_back(bn);
          continue;  // and a, which is now R -> Q
        }
      }
      if (stack_.empty()) break;
      a = stack_.back();
      stack_.pop_back();
    }
  }

  std::span<const V2> p_;
  std::size_t n_;
  std::vector<V2> pts_;
  V2 center_ = V2::Zero();
  std::size_t hash_size_ = 1;
  std::vector<std::int32_t> hash_, prev_, next_, hull_tri_;
  std::vector<std::uint32_t> tri_;
  std::vector<std::int32_t> he_;
  std::vector<std::int32_t> stack_;
};

}  // namespace

Delaunay2D delaunay(std::span<const Eigen::Vector2d> points) { return Builder(points).run(); }

}  // namespace lithoscan::processing::tunnel
