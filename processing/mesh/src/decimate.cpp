// SPDX-License-Identifier: GPL-3.0-or-later
// Quadric edge collapse under a hard vertex Hausdorff bound, and the measurement of that distance
// (decimate.hpp says what is guaranteed and cites the methods).
#include "lithoscan/processing/mesh/decimate.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <tuple>
#include <vector>

#include <Eigen/Dense>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/mesh.hpp"

namespace lithoscan::processing::mesh {
namespace {

using Clock = std::chrono::steady_clock;
using Vec = Eigen::Vector3d;
constexpr std::uint32_t kNoIndex = std::numeric_limits<std::uint32_t>::max();
constexpr float kInf = std::numeric_limits<float>::infinity();

// A symmetric 4 x 4 quadric: xx xy xz xw yy yz yw zz zw ww.
struct Quadric {
  std::array<double, 10> q{};
  static Quadric plane(const Vec& n, double d) {
    Quadric r;
    r.q = {n.x() * n.x(), n.x() * n.y(), n.x() * n.z(), n.x() * d, n.y() * n.y(), n.y() * n.z(), n.y() * d, n.z() * n.z(), n.z() * d, d * d};
    return r;
  }
  Quadric& operator+=(const Quadric& o) {
    for (std::size_t i = 0; i < 10; ++i) q[i] += o.q[i];
    return *this;
  }
  [[nodiscard]] double error(const Vec& p) const {
    const double x = p.x(), y = p.y(), z = p.z();
    return q[0] * x * x + 2 * q[1] * x * y + 2 * q[2] * x * z + 2 * q[3] * x + q[4] * y * y + 2 * q[5] * y * z + 2 * q[6] * y +
           q[7] * z * z + 2 * q[8] * z + q[9];
  }
  // The minimiser, when the 3 x 3 part is well conditioned.
  [[nodiscard]] bool optimum(Vec& out) const {
    Eigen::Matrix3d a;
    a << q[0], q[1], q[2], q[1], q[4], q[5], q[2], q[5], q[7];
    const double scale = (q[0] + q[4] + q[7]) / 3.0;
    const double det = a.determinant();
    if (!(scale > 0) || std::abs(det) < 1e-3 * scale * scale * scale) return false;
    out = a.inverse() * Vec(-q[3], -q[6], -q[8]);
    return out.allFinite();
  }
};

// A triangle prepared for many distance queries: the same regions as point_triangle_distance2, with the
// edge products computed once, so a query costs two dot products and |p - a|^2.
struct PreparedTriangle {
  Vec a, ab, ac;
  double aa = 0, bb = 0, ab_ac = 0;
  PreparedTriangle() = default;
  PreparedTriangle(const Vec& pa, const Vec& pb, const Vec& pc) : a(pa), ab(pb - pa), ac(pc - pa) {
    aa = ab.squaredNorm();
    bb = ac.squaredNorm();
    ab_ac = ab.dot(ac);
  }
  [[nodiscard]] double distance2(const Vec& p) const {
    const Vec ap = p - a;
    const double pp = ap.squaredNorm();
    const double d1 = ab.dot(ap), d2 = ac.dot(ap);
    if (d1 <= 0 && d2 <= 0) return pp;                                    // vertex a
    const double d3 = d1 - aa, d4 = d2 - ab_ac;                            // ab.bp, ac.bp
    if (d3 >= 0 && d4 <= d3) return std::max(0.0, pp - 2 * d1 + aa);      // vertex b
    const double vc = d1 * d4 - d3 * d2;
    if (vc <= 0 && d1 >= 0 && d3 <= 0) return std::max(0.0, pp - d1 * d1 / aa);  // edge ab
    const double d5 = d1 - ab_ac, d6 = d2 - bb;                            // ab.cp, ac.cp
    if (d6 >= 0 && d5 <= d6) return std::max(0.0, pp - 2 * d2 + bb);      // vertex c
    const double vb = d5 * d2 - d1 * d6;
    if (vb <= 0 && d2 >= 0 && d6 <= 0) return std::max(0.0, pp - d2 * d2 / bb);  // edge ac
    const double va = d3 * d6 - d5 * d4;
    const double e43 = d4 - d3, e56 = d5 - d6;
    if (va <= 0 && e43 >= 0 && e56 >= 0) {                                 // edge bc
      const double w = e43 / (e43 + e56);
      const double bp2 = pp - 2 * d1 + aa;                                 // |p - b|^2
      const double bc2 = aa + bb - 2 * ab_ac;
      // |bp - w bc|^2 with bp.bc = d4 - d3
      return std::max(0.0, bp2 - 2 * w * e43 + w * w * bc2);
    }
    const double sum = va + vb + vc;
    if (!(sum != 0)) return point_triangle_distance2(p, a, a + ab, a + ac);
    const double v = vb / sum, w = vc / sum;
    return std::max(0.0, pp - 2 * v * d1 - 2 * w * d2 + v * v * aa + 2 * v * w * ab_ac + w * w * bb);
  }
};

double compactness(const Vec& a, const Vec& b, const Vec& c) {
  const double l2 = (b - a).squaredNorm() + (c - b).squaredNorm() + (a - c).squaredNorm();
  if (!(l2 > 0)) return 0.0;
  return 2.0 * std::sqrt(3.0) * (b - a).cross(c - a).norm() / l2;  // 4 sqrt(3) area / sum l^2
}

// A uniform grid of triangles for nearest-surface queries.
class TriangleGrid {
 public:
  TriangleGrid(const std::vector<Vec>& v, const std::vector<Face>& f) : v_(v), f_(f) {
    Eigen::AlignedBox3d box;
    double edge_sum = 0.0;
    std::size_t edges = 0;
    for (const auto& t : f) {
      for (int k = 0; k < 3; ++k) {
        box.extend(v[t[k]]);
        edge_sum += (v[t[k]] - v[t[(k + 1) % 3]]).norm();
        ++edges;
      }
    }
    if (f.empty()) box.extend(Vec::Zero());
    lo_ = box.min();
    const Vec ext = box.max() - box.min();
    cell_ = std::max(2.0 * (edges ? edge_sum / static_cast<double>(edges) : 1.0), 1e-9);
    // Keep the cell count to a few per face (and at most 2^26).
    const double max_cells = std::clamp(4.0 * static_cast<double>(f.size()), 1.0, 67108864.0);
    while ((ext.x() / cell_ + 1) * (ext.y() / cell_ + 1) * (ext.z() / cell_ + 1) > max_cells) cell_ *= 1.25;
    for (int k = 0; k < 3; ++k) dims_[k] = static_cast<int>(ext[k] / cell_) + 1;
    const std::size_t cells = static_cast<std::size_t>(dims_[0]) * dims_[1] * dims_[2];
    offsets_.assign(cells + 1, 0);
    auto cell_range = [&](const Face& t, std::array<int, 3>& c0, std::array<int, 3>& c1) {
      Eigen::AlignedBox3d tb;
      for (auto i : t) tb.extend(v[i]);
      c0 = cell_of(tb.min());
      c1 = cell_of(tb.max());
    };
    for (const auto& t : f) {
      std::array<int, 3> c0{}, c1{};
      cell_range(t, c0, c1);
      for (int z = c0[2]; z <= c1[2]; ++z)
        for (int y = c0[1]; y <= c1[1]; ++y)
          for (int x = c0[0]; x <= c1[0]; ++x) ++offsets_[index(x, y, z) + 1];
    }
    for (std::size_t i = 0; i < cells; ++i) offsets_[i + 1] += offsets_[i];
    items_.resize(offsets_[cells]);
    std::vector<std::uint32_t> fill(offsets_.begin(), offsets_.end() - 1);
    for (std::size_t fi = 0; fi < f.size(); ++fi) {
      std::array<int, 3> c0{}, c1{};
      cell_range(f[fi], c0, c1);
      for (int z = c0[2]; z <= c1[2]; ++z)
        for (int y = c0[1]; y <= c1[1]; ++y)
          for (int x = c0[0]; x <= c1[0]; ++x) items_[fill[index(x, y, z)]++] = static_cast<std::uint32_t>(fi);
    }
  }

  // The squared distance from p to the nearest triangle (infinity for none).
  [[nodiscard]] double nearest2(const Vec& p) const {
    double best = std::numeric_limits<double>::infinity();
    if (f_.empty()) return best;
    const auto c = cell_of(p);
    const int rmax = std::max({dims_[0], dims_[1], dims_[2]});
    for (int r = 0; r <= rmax; ++r) {
      for (int z = c[2] - r; z <= c[2] + r; ++z) {
        if (z < 0 || z >= dims_[2]) continue;
        for (int y = c[1] - r; y <= c[1] + r; ++y) {
          if (y < 0 || y >= dims_[1]) continue;
          const bool shell_yz = std::abs(z - c[2]) == r || std::abs(y - c[1]) == r;
          for (int x = c[0] - r; x <= c[0] + r; x += (shell_yz || r == 0) ? 1 : 2 * r) {
            if (x < 0 || x >= dims_[0]) continue;
            if (r > 0 && box_distance2(p, x, y, z) >= best) continue;
            const std::size_t i = index(x, y, z);
            for (std::uint32_t k = offsets_[i]; k < offsets_[i + 1]; ++k) {
              const Face& t = f_[items_[k]];
              best = std::min(best, point_triangle_distance2(p, v_[t[0]], v_[t[1]], v_[t[2]]));
            }
          }
        }
      }
      // Everything not yet seen is at least r cells away (p lies in the centre cell, clamped inside).
      const double reach = static_cast<double>(r) * cell_;
      if (best <= reach * reach) break;
    }
    return best;
  }

 private:
  [[nodiscard]] std::array<int, 3> cell_of(const Vec& p) const {
    std::array<int, 3> c{};
    for (int k = 0; k < 3; ++k) c[k] = std::clamp(static_cast<int>(std::floor((p[k] - lo_[k]) / cell_)), 0, dims_[k] - 1);
    return c;
  }
  [[nodiscard]] double box_distance2(const Vec& p, int x, int y, int z) const {
    const std::array<int, 3> c{x, y, z};
    double d2 = 0;
    for (int k = 0; k < 3; ++k) {
      const double lo = lo_[k] + c[static_cast<std::size_t>(k)] * cell_, hi = lo + cell_;
      const double e = p[k] < lo ? lo - p[k] : (p[k] > hi ? p[k] - hi : 0.0);
      d2 += e * e;
    }
    return d2;
  }
  [[nodiscard]] std::size_t index(int x, int y, int z) const {
    return (static_cast<std::size_t>(z) * dims_[1] + y) * dims_[0] + x;
  }
  const std::vector<Vec>& v_;
  const std::vector<Face>& f_;
  Vec lo_ = Vec::Zero();
  double cell_ = 1.0;
  std::array<int, 3> dims_{1, 1, 1};
  std::vector<std::uint32_t> offsets_, items_;
};

// The one-sided part of hausdorff(): the largest and mean distance of the used vertices of `from` to `to`.
std::pair<double, double> one_side(const TriangleMesh& from, const TriangleGrid& to) {
  std::vector<std::uint8_t> used(from.vertices.size(), 0);
  for (const auto& t : from.faces) used[t[0]] = used[t[1]] = used[t[2]] = 1;
  std::vector<double> d2(from.vertices.size(), 0.0);
  parallel_for(0, from.vertices.size(), [&](std::size_t i) {
    if (used[i]) d2[i] = to.nearest2(from.vertices[i]);
  });
  double mx = 0.0, sum = 0.0;
  std::size_t n = 0;
  for (std::size_t i = 0; i < d2.size(); ++i) {
    if (!used[i]) continue;
    const double d = std::sqrt(d2[i]);
    mx = std::max(mx, d);
    sum += d;
    ++n;
  }
  return {mx, n ? sum / static_cast<double>(n) : 0.0};
}

// The decimation's state: flat arrays over the vertices and faces of the input. The passes run either
// over the whole mesh on one thread, or first over blocks of faces (slabs along z) on the workers and
// then over the seams between them on one thread. In the block phase, a vertex within two edges of a
// vertex that lies on faces of two blocks is locked (the "band"); then every collapse a block makes
// reads and writes only its own faces and vertices (see `band_` below), so the blocks need no
// synchronisation. The seam phase unlocks the band and runs the passes over the faces near it.
class Decimator {
 public:
  Decimator(TriangleMesh& m, const DecimateParams& p)
      : p_(p),
        orig_v_(std::move(m.vertices)),
        orig_f_(std::move(m.faces)),
        orig_vf_(orig_v_.size(), orig_f_),
        pos_(orig_v_),
        faces_(orig_f_) {
    tol2_ = p.tolerance * p.tolerance;
    cos_turn_ = std::cos(p.max_normal_turn_deg * 3.14159265358979323846 / 180.0);
  }

  DecimateReport run() {
    DecimateReport rep;
    const auto t0 = Clock::now();
    const std::size_t nv = pos_.size(), nf = faces_.size();
    rep.faces_before = nf;
    rep.tolerance = p_.tolerance;
    dead_.assign(nf, 0);
    // Adjacency (per vertex a run of one of the `arena_`s, stale entries of dead faces skipped), locks,
    // quadrics.
    vstart_.resize(nv);
    vcount_.resize(nv);
    varena_.assign(nv, kInitialArena);  // the runs of orig_vf_ until a vertex gets a new fan
    arena_.assign(1, {});
    for (std::size_t v = 0; v < nv; ++v) {
      vstart_[v] = orig_vf_.offsets[v];
      vcount_[v] = orig_vf_.offsets[v + 1] - orig_vf_.offsets[v];
    }
    initial_refs_ = orig_vf_.faces.size();
    lock_vertices(rep);
    std::uint64_t used_vertices = 0;
    quadric_.assign(nv, Quadric{});
    for (std::size_t f = 0; f < nf; ++f) {
      const auto& t = faces_[f];
      const Vec n = (pos_[t[1]] - pos_[t[0]]).cross(pos_[t[2]] - pos_[t[0]]);
      const double len = n.norm();
      if (!(len > 0)) continue;
      const Vec u = n / len;
      const Quadric q = Quadric::plane(u, -u.dot(pos_[t[0]]));
      for (auto v : t) quadric_[v] += q;
    }
    // Every original vertex is assigned to one face around it, at distance 0.
    head_.assign(nf, kNoIndex);
    next_.assign(nv, kNoIndex);
    for (std::size_t v = 0; v < nv; ++v) {
      if (vcount_[v] == 0) continue;
      ++used_vertices;
      const std::uint32_t f = orig_vf_.faces[vstart_[v]];
      next_[v] = head_[f];
      head_[f] = static_cast<std::uint32_t>(v);
    }
    rep.vertices_before = used_vertices;
    stamp_.assign(nv, 1);
    touched_.assign(nv, 0);
    rejected_.assign(3 * nf, 0);
    refusals_.assign(p_.max_refusals > 0 ? 3 * nf : 0, 0);
    cost_.resize(3 * nf);

    rep.setup_seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    const std::size_t blocks = block_count();
    std::uint32_t pass_base = 0;
    Lane serial;
    if (blocks > 1) {
      // Blocks: slabs along z of equal face counts (by the faces' lowest vertex).
      std::vector<float> key(nf);
      for (std::size_t f = 0; f < nf; ++f) {
        const auto& t = faces_[f];
        key[f] = static_cast<float>(std::min({pos_[t[0]].z(), pos_[t[1]].z(), pos_[t[2]].z()}));
      }
      std::vector<float> sorted = key;
      std::vector<float> cuts(blocks - 1);
      for (std::size_t k = 1; k < blocks; ++k) {
        auto nth = sorted.begin() + static_cast<std::ptrdiff_t>(k * nf / blocks);
        std::nth_element(sorted.begin(), nth, sorted.end());
        cuts[k - 1] = *nth;
      }
      std::sort(cuts.begin(), cuts.end());
      std::vector<std::uint8_t> block_of(nf);
      std::vector<std::vector<std::uint32_t>> block_faces(blocks);
      for (std::size_t f = 0; f < nf; ++f) {
        const auto b = static_cast<std::size_t>(std::upper_bound(cuts.begin(), cuts.end(), key[f]) - cuts.begin());
        block_of[f] = static_cast<std::uint8_t>(b);
        block_faces[b].push_back(static_cast<std::uint32_t>(f));
      }
      mark_band(block_of);
      const std::vector<std::uint8_t> base_locked = locked_;
      for (std::size_t v = 0; v < nv; ++v) {
        if (band_[v] <= 2) locked_[v] = 1;
      }
      parallel_for(0, nf, [&](std::size_t f) { face_costs(static_cast<std::uint32_t>(f)); });
      std::vector<Lane> lanes(blocks);
      arena_.resize(blocks + 1);
      parallel_for(0, blocks, [&](std::size_t b) {
        lanes[b].arena = static_cast<std::uint8_t>(b + 1);
        arena_[b + 1].reserve(block_faces[b].size());
        passes(lanes[b], block_faces[b], 1);
      });
      // The seams: the band unlocked, its faces' costs and refusals renewed.
      locked_ = base_locked;
      std::vector<std::uint32_t> seam;
      for (std::size_t f = 0; f < nf; ++f) {
        if (dead_[f]) continue;
        const auto& t = faces_[f];
        if (band_[t[0]] <= 3 || band_[t[1]] <= 3 || band_[t[2]] <= 3) {
          seam.push_back(static_cast<std::uint32_t>(f));
          face_costs(static_cast<std::uint32_t>(f));
          rejected_[3 * f] = rejected_[3 * f + 1] = rejected_[3 * f + 2] = 0;
          if (!refusals_.empty()) refusals_[3 * f] = refusals_[3 * f + 1] = refusals_[3 * f + 2] = 0;
        }
      }
      for (auto& l : lanes) {
        merge(serial, l);
        pass_base = std::max(pass_base, l.passes);
      }
      rep.block_passes = serial.log;
      serial.log.clear();
      compact_refs();
      rep.seam_faces = seam.size();
      rep.block_seconds = std::chrono::duration<double>(Clock::now() - t0).count();
      passes(serial, seam, pass_base + 1);
    } else {
      parallel_for(0, nf, [&](std::size_t f) { face_costs(static_cast<std::uint32_t>(f)); });
      std::vector<std::uint32_t> all(nf);
      for (std::size_t f = 0; f < nf; ++f) all[f] = static_cast<std::uint32_t>(f);
      passes(serial, all, 1);
    }
    rep.blocks = blocks;
    std::tie(rep.passes, rep.collapses, rep.refused_link, rep.refused_fold, rep.refused_bound) =
        std::tuple{std::uint64_t{serial.passes}, serial.collapses, serial.refused_link, serial.refused_fold, serial.refused_bound};
    rep.pass_log = serial.log;

    // The result: live faces, used vertices.
    std::vector<Face> out;
    for (std::size_t f = 0; f < nf; ++f) {
      if (!dead_[f]) out.push_back(faces_[f]);
    }
    result_faces_ = std::move(out);
    rep.faces_after = result_faces_.size();
    rep.bound_max = std::sqrt(serial.bound_max2);
    rep.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return rep;
  }

  void write(TriangleMesh& m, DecimateReport& rep, TriangleMesh* original) {
    // The state of the passes first, so that the result and the original do not add to their peak.
    for (auto* v : {&vstart_, &vcount_, &head_, &next_, &stamp_, &touched_, &rejected_}) std::vector<std::uint32_t>().swap(*v);
    std::vector<float>().swap(cost_);
    std::vector<std::uint8_t>().swap(refusals_);
    std::vector<Quadric>().swap(quadric_);
    arena_.clear();
    if (original) {
      original->vertices = std::move(orig_v_);
      original->faces = std::move(orig_f_);
      original->normals.clear();
      original->colors.clear();
      original->scalars.clear();
      original->unit = m.unit;
    }
    m.vertices = std::move(pos_);
    m.faces = std::move(result_faces_);
    m.normals.clear();
    m.colors.clear();
    m.scalars.clear();
    remove_unreferenced_vertices(m);
    rep.vertices_after = m.vertices.size();
  }

 private:
  struct Assigned {
    std::uint32_t ov, face;
    double d2;
  };
  // What one thread needs: the scratch of one collapse, its counts, and the arena its new fans go to.
  struct Lane {
    std::vector<std::uint32_t> fa, fb, ring_a, ring_b, new_ids;
    std::vector<PreparedTriangle> new_faces;
    std::vector<Assigned> best;
    std::uint64_t collapses = 0, refused_link = 0, refused_fold = 0, refused_bound = 0;
    std::uint32_t passes = 0;
    double bound_max2 = 0.0;
    std::uint8_t arena = 0;
    std::vector<DecimateReport::Pass> log;  // per pass of this lane
  };
  static void merge(Lane& into, const Lane& from) {
    into.collapses += from.collapses;
    into.refused_link += from.refused_link;
    into.refused_fold += from.refused_fold;
    into.refused_bound += from.refused_bound;
    into.bound_max2 = std::max(into.bound_max2, from.bound_max2);
    if (into.log.size() < from.log.size()) into.log.resize(from.log.size());
    for (std::size_t i = 0; i < from.log.size(); ++i) {
      auto& a = into.log[i];
      const auto& b = from.log[i];
      a.threshold = b.threshold;
      a.attempts += b.attempts;
      a.collapses += b.collapses;
      a.seconds = std::max(a.seconds, b.seconds);  // side by side: the slowest block
    }
  }

  // 1 (serial) with a face target or one worker; else params.blocks, or twice the workers (auto), never
  // blocks of fewer than ~50,000 faces (mostly band then) and at most 64.
  [[nodiscard]] std::size_t block_count() const {
    if (p_.target_faces > 0) return 1;
    if (p_.blocks > 0) return std::min<std::size_t>(static_cast<std::size_t>(p_.blocks), 64);
    const std::size_t workers = default_worker_count();
    if (workers < 2) return 1;
    return std::min<std::size_t>({2 * workers, 64, std::max<std::size_t>(1, faces_.size() / 50000)});
  }

  // band_[v]: the number of edges from v to the nearest vertex on faces of two blocks (capped at 4).
  // Why two edges lock enough: a collapse needs an unlocked end u (band >= 3), so its other end k has
  // band >= 2 and every neighbour of either has band >= 1, i.e. lies on faces of one block only; the
  // collapse reads and writes the faces around u and k and around their neighbours, all of that block.
  // A collapse gives k the neighbours of u (band >= 2) and the neighbours of u the vertex k (band >= 2),
  // so "the neighbours of an unlocked vertex have band >= 2" stays true, collapse after collapse.
  void mark_band(const std::vector<std::uint8_t>& block_of) {
    const std::size_t nv = pos_.size();
    band_.assign(nv, 4);
    std::vector<std::uint32_t> frontier;
    for (std::size_t v = 0; v < nv; ++v) {
      const auto* r = refs_of(static_cast<std::uint32_t>(v));
      for (std::uint32_t i = 1; i < vcount_[v]; ++i) {
        if (block_of[r[i]] != block_of[r[0]]) {
          band_[v] = 0;
          frontier.push_back(static_cast<std::uint32_t>(v));
          break;
        }
      }
    }
    for (std::uint8_t d = 1; d <= 3; ++d) {
      std::vector<std::uint32_t> nxt;
      for (auto v : frontier) {
        const auto* r = refs_of(v);
        for (std::uint32_t i = 0; i < vcount_[v]; ++i) {
          for (auto w : faces_[r[i]]) {
            if (band_[w] > d) {
              band_[w] = d;
              nxt.push_back(w);
            }
          }
        }
      }
      frontier = std::move(nxt);
    }
  }

  [[nodiscard]] const std::uint32_t* refs_of(std::uint32_t v) const {
    return (varena_[v] == kInitialArena ? orig_vf_.faces.data() : arena_[varena_[v]].data()) + vstart_[v];
  }

  // The passes over `faces` under a rising threshold (in squared mesh units against the bound), then at
  // no threshold until a pass removes almost nothing. Pass numbers start at `first_pass`.
  void passes(Lane& lane, const std::vector<std::uint32_t>& faces, std::uint32_t first_pass) {
    const double base = tol2_;
    const std::array<double, 9> steps{1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.05, 0.2, 1.0, 4.0};
    std::size_t live = 0;
    for (auto f : faces) live += dead_[f] ? 0 : 1;
    for (int it = 0; it < p_.max_passes; ++it) {
      const bool open = static_cast<std::size_t>(it) >= steps.size();
      const double thr = open ? std::numeric_limits<double>::infinity() : base * steps[static_cast<std::size_t>(it)];
      const std::uint32_t pass = first_pass + static_cast<std::uint32_t>(it);
      std::size_t done = 0, attempts = 0;
      const auto tp = Clock::now();
      for (const std::uint32_t f : faces) {
        if (dead_[f]) continue;
        if (p_.target_faces > 0 && live <= p_.target_faces) break;
        for (int k = 0; k < 3; ++k) {
          if (dead_[f]) break;
          if (!(static_cast<double>(cost_[3 * f + k]) <= thr)) continue;
          const std::uint32_t a = faces_[f][k], b = faces_[f][(k + 1) % 3];
          // An interior edge is in two faces, the other way round: tried from the face where a < b only
          // (the same test from the other face, in the same state, would be refused again). An edge of
          // one face only is on a boundary, whose vertices never collapse.
          if (a > b) continue;
          if (touched_[a] == pass || touched_[b] == pass) continue;
          if (rejected_[3 * f + k] == stamp_[a] + stamp_[b]) continue;
          if (!refusals_.empty() && refusals_[3 * f + k] >= p_.max_refusals) continue;
          ++attempts;
          if (collapse(lane, a, b, pass)) {
            live -= 2;
            ++done;
          } else if (!dead_[f]) {
            rejected_[3 * f + k] = stamp_[a] + stamp_[b];
            if (!refusals_.empty() && refusals_[3 * f + k] < 255) ++refusals_[3 * f + k];
          }
        }
      }
      lane.passes = pass;
      lane.collapses += done;
      lane.log.push_back({open ? -1.0 : thr, attempts, done, std::chrono::duration<double>(Clock::now() - tp).count()});
      if (p_.target_faces > 0 && live <= p_.target_faces) break;
      // Without a threshold, the passes go on while they remove faces, and while more than one try in a
      // hundred succeeds (the rest would cost as much for a few faces; see the pass log).
      if (open && (static_cast<double>(done) < 1e-3 * static_cast<double>(live) ||
                   static_cast<double>(done) < p_.min_success * static_cast<double>(attempts))) {
        break;
      }
      if (lane.arena == 0 && arena_[0].size() > initial_refs_) compact_refs();
    }
  }

  // Vertices on a boundary or non-manifold edge, and those with more than one fan of faces.
  void lock_vertices(DecimateReport& rep) {
    const Topology topo(pos_.size(), faces_);
    locked_.assign(pos_.size(), 0);
    std::vector<std::uint32_t> ring;
    for (std::size_t v = 0; v < pos_.size(); ++v) {
      if (topo.on_boundary[v]) {
        locked_[v] = 1;
        continue;
      }
      // Walk the fan from the first face: every face must be reached (else a bow-tie).
      const auto fs = topo.vf.of(v);
      if (fs.size() < 3) {
        if (!fs.empty()) locked_[v] = 1;
        continue;
      }
      std::size_t reached = 1;
      std::uint32_t cur = fs[0];
      // The vertex after v in the current face: the next face has the edge (v, w) the other way.
      auto after = [&](std::uint32_t f) {
        const auto& t = faces_[f];
        for (int k = 0; k < 3; ++k) {
          if (t[k] == v) return t[(k + 1) % 3];
        }
        return kNoIndex;
      };
      auto before = [&](std::uint32_t f) {
        const auto& t = faces_[f];
        for (int k = 0; k < 3; ++k) {
          if (t[k] == v) return t[(k + 2) % 3];
        }
        return kNoIndex;
      };
      while (reached <= fs.size()) {
        const std::uint32_t w = after(cur);
        std::uint32_t nxt = kNoIndex;
        for (auto g : fs) {
          if (g != cur && before(g) == w) {
            nxt = g;
            break;
          }
        }
        if (nxt == kNoIndex || nxt == fs[0]) break;
        cur = nxt;
        ++reached;
      }
      if (reached != fs.size()) locked_[v] = 1;
    }
    for (auto l : locked_) rep.locked_vertices += l;
  }


  // Where (a, b) would go and at what cost: the survivor's position when one end is locked.
  float edge_cost(std::uint32_t a, std::uint32_t b, Vec* where = nullptr) const {
    if (locked_[a] && locked_[b]) return kInf;
    Quadric q = quadric_[a];
    q += quadric_[b];
    Vec p;
    if (locked_[a] || locked_[b]) {
      p = locked_[a] ? pos_[a] : pos_[b];
    } else {
      const Vec mid = 0.5 * (pos_[a] + pos_[b]);
      Vec opt;
      if (q.optimum(opt) && (opt - mid).squaredNorm() <= (pos_[a] - pos_[b]).squaredNorm()) {
        p = opt;
      } else {
        const double ea = q.error(pos_[a]), eb = q.error(pos_[b]), em = q.error(mid);
        p = ea <= eb && ea <= em ? pos_[a] : (eb <= em ? pos_[b] : mid);
      }
    }
    if (where) *where = p;
    return static_cast<float>(std::max(0.0, q.error(p)));
  }

  void face_costs(std::uint32_t f) {
    const auto& t = faces_[f];
    for (int k = 0; k < 3; ++k) cost_[3 * f + k] = edge_cost(t[k], t[(k + 1) % 3]);
  }

  void compact_refs() {
    std::vector<std::uint32_t> fresh;
    fresh.reserve(initial_refs_);
    for (std::size_t v = 0; v < pos_.size(); ++v) {
      const std::uint32_t s = static_cast<std::uint32_t>(fresh.size());
      const auto* r = refs_of(static_cast<std::uint32_t>(v));
      for (std::uint32_t i = 0; i < vcount_[v]; ++i) {
        if (!dead_[r[i]]) fresh.push_back(r[i]);
      }
      vstart_[v] = s;
      vcount_[v] = static_cast<std::uint32_t>(fresh.size()) - s;
    }
    arena_.assign(1, std::move(fresh));
    std::fill(varena_.begin(), varena_.end(), std::uint8_t{0});
  }

  // The live faces of v.
  void fan(std::uint32_t v, std::vector<std::uint32_t>& out) const {
    out.clear();
    const auto* r = refs_of(v);
    for (std::uint32_t i = 0; i < vcount_[v]; ++i) {
      if (!dead_[r[i]]) out.push_back(r[i]);
    }
  }
  [[nodiscard]] std::uint32_t live_valence(std::uint32_t v) const {
    const auto* r = refs_of(v);
    std::uint32_t n = 0;
    for (std::uint32_t i = 0; i < vcount_[v]; ++i) n += dead_[r[i]] ? 0 : 1;
    return n;
  }

  bool collapse(Lane& L, std::uint32_t a, std::uint32_t b, std::uint32_t pass) {
    if (locked_[a] && locked_[b]) return false;
    fan(a, L.fa);
    fan(b, L.fb);
    // The two faces of the edge, and their opposite vertices.
    std::array<std::uint32_t, 2> shared{kNoIndex, kNoIndex}, opposite{kNoIndex, kNoIndex};
    int ns = 0;
    for (auto f : L.fa) {
      const auto& t = faces_[f];
      if (t[0] == b || t[1] == b || t[2] == b) {
        if (ns == 2) return ++L.refused_link, false;
        shared[ns] = f;
        opposite[ns] = t[0] != a && t[0] != b ? t[0] : (t[1] != a && t[1] != b ? t[1] : t[2]);
        ++ns;
      }
    }
    if (ns != 2 || opposite[0] == opposite[1]) return ++L.refused_link, false;
    // Link condition: the common neighbours of a and b are the two opposite vertices only.
    L.ring_a.clear();
    L.ring_b.clear();
    for (auto f : L.fa) {
      for (auto w : faces_[f]) {
        if (w != a && w != b) L.ring_a.push_back(w);
      }
    }
    for (auto f : L.fb) {
      for (auto w : faces_[f]) {
        if (w != a && w != b) L.ring_b.push_back(w);
      }
    }
    std::sort(L.ring_a.begin(), L.ring_a.end());
    L.ring_a.erase(std::unique(L.ring_a.begin(), L.ring_a.end()), L.ring_a.end());
    std::sort(L.ring_b.begin(), L.ring_b.end());
    L.ring_b.erase(std::unique(L.ring_b.begin(), L.ring_b.end()), L.ring_b.end());
    std::size_t common = 0;
    for (std::size_t i = 0, j = 0; i < L.ring_a.size() && j < L.ring_b.size();) {
      if (L.ring_a[i] < L.ring_b[j]) {
        ++i;
      } else if (L.ring_b[j] < L.ring_a[i]) {
        ++j;
      } else {
        if (L.ring_a[i] != opposite[0] && L.ring_a[i] != opposite[1]) return ++L.refused_link, false;
        ++common;
        ++i;
        ++j;
      }
    }
    if (common != 2) return ++L.refused_link, false;
    // Valences: the new vertex keeps at least 3 neighbours, the opposite vertices too after losing one.
    if (L.ring_a.size() + L.ring_b.size() - 2 < 3) return ++L.refused_link, false;
    for (auto o : opposite) {
      if (live_valence(o) <= 3) return ++L.refused_link, false;
    }
    // The survivor and its place: a locked end stays; otherwise the quadric's optimum, then the cheaper end.
    std::uint32_t keep = a, gone = b;
    if (locked_[b]) std::swap(keep, gone);
    Vec p;
    edge_cost(a, b, &p);
    std::array<Vec, 2> tries{p, p};
    int ntries = 1;
    if (!locked_[a] && !locked_[b] && p != pos_[a] && p != pos_[b]) {
      Quadric q = quadric_[a];
      q += quadric_[b];
      tries[1] = q.error(pos_[a]) <= q.error(pos_[b]) ? pos_[a] : pos_[b];
      ntries = 2;
    }
    int why = 0;
    for (int t = 0; t < ntries; ++t) {
      why = acceptable(L, a, b, shared, tries[static_cast<std::size_t>(t)]);
      if (why == 0) {
        apply(L, keep, gone, shared, tries[static_cast<std::size_t>(t)], pass);
        return true;
      }
    }
    if (why == 1) {
      ++L.refused_fold;
    } else {
      ++L.refused_bound;
    }
    return false;
  }

  // 0: the collapse of (a, b) to p passes; 1: a face folds or becomes a needle; 2: the bound.
  int acceptable(Lane& L, std::uint32_t a, std::uint32_t b, const std::array<std::uint32_t, 2>& shared, const Vec& p) {
    // Folds and needles, on the faces that stay.
    L.new_faces.clear();
    L.new_ids.clear();
    for (int side = 0; side < 2; ++side) {
      const auto& fs = side == 0 ? L.fa : L.fb;
      const std::uint32_t moved = side == 0 ? a : b;
      for (auto f : fs) {
        if (f == shared[0] || f == shared[1]) continue;
        const auto& t = faces_[f];
        std::array<Vec, 3> before{pos_[t[0]], pos_[t[1]], pos_[t[2]]}, after = before;
        for (int k = 0; k < 3; ++k) {
          if (t[k] == moved) after[static_cast<std::size_t>(k)] = p;
        }
        const Vec n0 = (before[1] - before[0]).cross(before[2] - before[0]);
        const Vec n1 = (after[1] - after[0]).cross(after[2] - after[0]);
        const double l0 = n0.norm(), l1 = n1.norm();
        if (!(l1 > 0)) return 1;
        if (l0 > 0 && n0.dot(n1) < cos_turn_ * l0 * l1) return 1;
        const double c1 = compactness(after[0], after[1], after[2]);
        if (c1 < p_.min_compactness && c1 < compactness(before[0], before[1], before[2])) return 1;
        L.new_faces.emplace_back(after[0], after[1], after[2]);
        L.new_ids.push_back(f);
      }
    }
    // The new vertex against the original surface (not needed where it is an end: vertices never move
    // otherwise, and each was within the bound where it is).
    const bool moved = p != pos_[a] && p != pos_[b];
    // The original vertices assigned around a and b against the new faces: first the two ends' own
    // (where most of the error is), then each, starting from the face it was on and stopping early when
    // it is (almost) on it.
    const double close2 = 0.01 * tol2_;
    for (auto ov : {a, b}) {
      bool ok = false;
      for (const auto& nf : L.new_faces) {
        if (nf.distance2(orig_v_[ov]) <= tol2_) {
          ok = true;
          break;
        }
      }
      if (!ok) return 2;
    }
    // The cheap half of near_original() first; its fallback after the assigned vertices pass.
    const bool placed = !moved || near_original_quick(p, a, b);
    L.best.clear();
    for (int side = 0; side < 2; ++side) {
      for (auto f : side == 0 ? L.fa : L.fb) {
        if (side == 1 && (f == shared[0] || f == shared[1])) continue;  // already in a's fan
        std::size_t first = L.new_faces.size();
        for (std::size_t i = 0; i < L.new_ids.size(); ++i) {
          if (L.new_ids[i] == f) first = i;
        }
        for (std::uint32_t ov = head_[f]; ov != kNoIndex; ov = next_[ov]) {
          const Vec& q = orig_v_[ov];
          double bd = std::numeric_limits<double>::infinity();
          std::uint32_t bf = kNoIndex;
          if (first < L.new_faces.size()) {
            bd = L.new_faces[first].distance2(q);
            bf = L.new_ids[first];
          }
          if (!(bd <= close2)) {
            for (std::size_t i = 0; i < L.new_faces.size(); ++i) {
              if (i == first) continue;
              const double d = L.new_faces[i].distance2(q);
              if (d < bd) {
                bd = d;
                bf = L.new_ids[i];
                if (d <= close2) break;
              }
            }
          }
          if (!(bd <= tol2_)) {
            // Not near the new fan: the faces just outside it (around its rim vertices), which this
            // collapse leaves as they are, may hold it instead.
            if (!outside_ring(L, q, a, b, bd, bf)) return 2;
          }
          L.best.push_back({ov, bf, bd});
        }
      }
    }
    if (!placed && !near_original(L, p, a, b)) return 2;
    return 0;
  }

  // The nearest face within the bound around the rim of the collapse (the neighbours of a and b) that
  // is not a face of a or b; false if there is none.
  bool outside_ring(const Lane& L, const Vec& q, std::uint32_t a, std::uint32_t b, double& bd, std::uint32_t& bf) const {
    bool found = false;
    for (int side = 0; side < 2; ++side) {
      for (auto w : side == 0 ? L.ring_a : L.ring_b) {
        const auto* r = refs_of(w);
        for (std::uint32_t i = 0; i < vcount_[w]; ++i) {
          const std::uint32_t f = r[i];
          if (dead_[f]) continue;
          const auto& t = faces_[f];
          if (t[0] == a || t[1] == a || t[2] == a || t[0] == b || t[1] == b || t[2] == b) continue;
          const double d = point_triangle_distance2(q, pos_[t[0]], pos_[t[1]], pos_[t[2]]);
          if (d <= tol2_ && d < bd) {
            bd = d;
            bf = f;
            found = true;
          }
        }
      }
    }
    return found;
  }
  // Whether p is within the bound of the original faces around the original vertex ov.
  [[nodiscard]] bool within_faces_of(const Vec& p, std::uint32_t ov) const {
    for (auto f : orig_vf_.of(ov)) {
      const auto& t = orig_f_[f];
      if (point_triangle_distance2(p, orig_v_[t[0]], orig_v_[t[1]], orig_v_[t[2]]) <= tol2_) return true;
    }
    return false;
  }
  [[nodiscard]] bool near_original_quick(const Vec& p, std::uint32_t a, std::uint32_t b) const {
    return within_faces_of(p, a) || within_faces_of(p, b);
  }
  // Whether p is within the bound of the original faces around the original vertices assigned around a
  // and b (a conservative test: a subset of the original surface).
  bool near_original(const Lane& L, const Vec& p, std::uint32_t a, std::uint32_t b) const {
    for (int side = 0; side < 2; ++side) {
      for (auto f : side == 0 ? L.fa : L.fb) {
        for (std::uint32_t ov = head_[f]; ov != kNoIndex; ov = next_[ov]) {
          if (ov != a && ov != b && within_faces_of(p, ov)) return true;
        }
      }
    }
    return false;
  }

  void apply(Lane& L, std::uint32_t keep, std::uint32_t gone, const std::array<std::uint32_t, 2>& shared, const Vec& p, std::uint32_t pass) {
    pos_[keep] = p;
    quadric_[keep] += quadric_[gone];
    dead_[shared[0]] = dead_[shared[1]] = 1;
    // The faces around the two, and the original vertices reassigned to the nearest of them.
    auto& refs = arena_[L.arena];
    const std::uint32_t start = static_cast<std::uint32_t>(refs.size());
    for (int side = 0; side < 2; ++side) {
      for (auto f : side == 0 ? L.fa : L.fb) {
        head_[f] = kNoIndex;
        if (dead_[f]) continue;
        auto& t = faces_[f];
        for (auto& w : t) {
          if (w == gone) w = keep;
        }
        refs.push_back(f);
      }
    }
    for (const auto& e : L.best) {
      next_[e.ov] = head_[e.face];
      head_[e.face] = e.ov;
      L.bound_max2 = std::max(L.bound_max2, e.d2);
    }
    varena_[keep] = L.arena;
    vstart_[keep] = start;
    vcount_[keep] = static_cast<std::uint32_t>(refs.size()) - start;
    vcount_[gone] = 0;
    touched_[keep] = pass;
    // What changed: the rings of the survivor and its neighbours; the costs of its faces.
    for (std::uint32_t i = start; i < refs.size(); ++i) {
      for (auto w : faces_[refs[i]]) ++stamp_[w];
    }
    for (std::uint32_t i = start; i < refs.size(); ++i) face_costs(refs[i]);
  }

  const DecimateParams& p_;
  std::vector<Vec> orig_v_;  // the input (moved out by write() when asked for)
  std::vector<Face> orig_f_;
  const VertexFaces orig_vf_;
  std::vector<Vec> pos_;
  std::vector<Face> faces_;
  std::vector<Face> result_faces_;
  std::vector<std::uint8_t> dead_, locked_, band_;
  // Per vertex its run of faces: arena_[varena_[v]][vstart_[v] .. + vcount_[v]] (arena 0: the serial
  // passes' new fans, arena k + 1: those of block k), or orig_vf_'s run (kInitialArena) until it changes.
  static constexpr std::uint8_t kInitialArena = 255;
  std::vector<std::vector<std::uint32_t>> arena_;
  std::vector<std::uint8_t> varena_;
  std::vector<std::uint32_t> vstart_, vcount_;
  std::size_t initial_refs_ = 0;
  std::vector<Quadric> quadric_;
  std::vector<std::uint32_t> head_, next_;
  std::vector<std::uint32_t> stamp_, touched_, rejected_;
  std::vector<std::uint8_t> refusals_;  // per edge slot, with max_refusals: how often it was refused
  std::vector<float> cost_;
  double tol2_ = 0.0, cos_turn_ = 0.5;
};

}  // namespace

double point_triangle_distance2(const Vec& p, const Vec& a, const Vec& b, const Vec& c) noexcept {
  // Ericson, Real-Time Collision Detection, 5.1.5: the Voronoi regions of the vertices, edges and face.
  const Vec ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return ap.squaredNorm();
  const Vec bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return bp.squaredNorm();
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    return (ap - v * ab).squaredNorm();
  }
  const Vec cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return cp.squaredNorm();
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    return (ap - w * ac).squaredNorm();
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return (bp - w * (c - b)).squaredNorm();
  }
  const double sum = va + vb + vc;
  if (!(sum != 0)) return std::min({ap.squaredNorm(), bp.squaredNorm(), cp.squaredNorm()});  // degenerate
  const double denom = 1.0 / sum;
  const double v = vb * denom, w = vc * denom;
  return (ap - ab * v - ac * w).squaredNorm();
}

DecimateReport decimate(TriangleMesh& m, const DecimateParams& params, TriangleMesh* full) {
  const auto t0 = Clock::now();
  remove_degenerate_faces(m, -1.0);  // repeated vertices only
  Decimator d(m, params);
  const double copy_s = std::chrono::duration<double>(Clock::now() - t0).count();
  auto rep = d.run();
  d.write(m, rep, full);
  rep.setup_seconds += copy_s;
  rep.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return rep;
}

HausdorffReport hausdorff(const TriangleMesh& a, const TriangleMesh& b) {
  const auto t0 = Clock::now();
  HausdorffReport r;
  const TriangleGrid ga(a.vertices, a.faces), gb(b.vertices, b.faces);
  std::tie(r.a_to_b, r.mean_a_to_b) = one_side(a, gb);
  std::tie(r.b_to_a, r.mean_b_to_a) = one_side(b, ga);
  r.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return r;
}

namespace {
nlohmann::json decimate_passes_json(const std::vector<DecimateReport::Pass>& log) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& p : log) {
    a.push_back({{"threshold", p.threshold < 0 ? nlohmann::json(nullptr) : nlohmann::json(p.threshold)}, {"attempts", p.attempts},
                 {"collapses", p.collapses}, {"seconds", p.seconds}});
  }
  return a;
}
}  // namespace

nlohmann::json DecimateReport::to_json() const {
  return {{"method", "quadric edge collapse (Garland and Heckbert 1997) under a hard vertex Hausdorff bound"},
          {"tolerance", tolerance},
          {"faces_before", faces_before},
          {"faces_after", faces_after},
          {"vertices_before", vertices_before},
          {"vertices_after", vertices_after},
          {"face_ratio", faces_before ? static_cast<double>(faces_after) / static_cast<double>(faces_before) : 0.0},
          {"collapses", collapses},
          {"passes", passes},
          {"setup_seconds", setup_seconds},
          {"blocks", blocks},
          {"seam_faces", seam_faces},
          {"block_seconds", block_seconds},
          {"locked_vertices", locked_vertices},
          {"refused", {{"link", refused_link}, {"fold", refused_fold}, {"bound", refused_bound}}},
          {"bound_max", bound_max},
          {"pass_log", decimate_passes_json(pass_log)},
          {"block_pass_log", decimate_passes_json(block_passes)},
          {"seconds", seconds}};
}

nlohmann::json HausdorffReport::to_json() const {
  return {{"symmetric_max", symmetric()}, {"full_to_decimated_max", a_to_b}, {"decimated_to_full_max", b_to_a},
          {"full_to_decimated_mean", mean_a_to_b}, {"decimated_to_full_mean", mean_b_to_a},
          {"definition", "every vertex of each mesh against the other's surface (point to triangle)"}, {"seconds", seconds}};
}

}  // namespace lithoscan::processing::mesh
