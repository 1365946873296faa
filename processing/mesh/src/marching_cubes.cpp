// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/marching_cubes.hpp"

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <exception>

#include <Eigen/Geometry>

namespace lithoscan::processing::mesh {
namespace {

// Corner i of a cube is at (i & 1, (i >> 1) & 1, (i >> 2) & 1).
constexpr std::array<std::array<int, 2>, 12> kEdges{{{0, 1}, {2, 3}, {4, 5}, {6, 7},    // along x
                                                     {0, 2}, {1, 3}, {4, 6}, {5, 7},    // along y
                                                     {0, 4}, {1, 5}, {2, 6}, {3, 7}}};  // along z
// Faces as corner cycles, with their outward normals.
constexpr std::array<std::array<int, 4>, 6> kFaces{{{0, 2, 6, 4}, {1, 3, 7, 5}, {0, 1, 5, 4}, {2, 3, 7, 6}, {0, 1, 3, 2}, {4, 5, 7, 6}}};
constexpr std::array<std::array<int, 3>, 6> kFaceNormals{{{-1, 0, 0}, {1, 0, 0}, {0, -1, 0}, {0, 1, 0}, {0, 0, -1}, {0, 0, 1}}};

// Loops are triangulated without a diagonal between two crossings on a common cube face: the cube across
// that face could draw the same diagonal, and the edge would then have four triangles. `fan` is per loop:
// for quads a mask of the allowed diagonals (bit 0: 0-2, bit 1: 1-3), for larger loops the vertex to fan
// from; kCentroid asks for a fan around a new vertex at the loop's centroid.
constexpr std::uint8_t kCentroid = 255;
struct CubeCase {
  std::uint8_t loops = 0;
  std::array<std::uint8_t, 4> size{};
  std::array<std::uint8_t, 4> fan{};
  std::array<std::uint8_t, 12> edges{};  // the loops one after another
};

struct Table {
  std::vector<CubeCase> cases;                  // [config * 64 + face decisions]
  std::array<std::uint8_t, 256> ambiguous{};    // faces with four crossings, as a bit mask
};

Eigen::Vector3d corner_pos(int c) { return {static_cast<double>(c & 1), static_cast<double>((c >> 1) & 1), static_cast<double>((c >> 2) & 1)}; }

int edge_between(int a, int b) {
  for (int e = 0; e < 12; ++e) {
    if ((kEdges[static_cast<std::size_t>(e)][0] == a && kEdges[static_cast<std::size_t>(e)][1] == b) ||
        (kEdges[static_cast<std::size_t>(e)][0] == b && kEdges[static_cast<std::size_t>(e)][1] == a)) {
      return e;
    }
  }
  return -1;
}

bool share_face(int e1, int e2) {
  for (const auto& f : kFaces) {
    int hits = 0;
    for (int k = 0; k < 4; ++k) {
      const int e = edge_between(f[static_cast<std::size_t>(k)], f[static_cast<std::size_t>((k + 1) % 4)]);
      hits += (e == e1) + (e == e2);
    }
    if (hits == 2) return true;
  }
  return false;
}

// The triangulation rule of one loop (see CubeCase::fan).
std::uint8_t fan_rule(const std::uint8_t* loop, std::size_t m) {
  if (m == 3) return 0;
  if (m == 4) {
    std::uint8_t mask = 0;
    if (!share_face(loop[0], loop[2])) mask |= 1;
    if (!share_face(loop[1], loop[3])) mask |= 2;
    return mask == 0 ? kCentroid : mask;
  }
  for (std::size_t s = 0; s < m; ++s) {
    bool ok = true;
    for (std::size_t k = 2; k + 1 < m && ok; ++k) ok = !share_face(loop[s], loop[(s + k) % m]);
    if (ok) return static_cast<std::uint8_t>(s);
  }
  return kCentroid;
}

Eigen::Vector3d edge_mid(int e) {
  return 0.5 * (corner_pos(kEdges[static_cast<std::size_t>(e)][0]) + corner_pos(kEdges[static_cast<std::size_t>(e)][1]));
}

// Traces the iso-contour on the six faces of one configuration and joins the oriented face segments into
// loops. A segment is oriented so that, seen from outside the cube, the inside region lies to its left;
// the neighbouring cube sees the face from the other side and so walks the shared segment the other way,
// which makes the surface consistently oriented.
CubeCase build_case(int config, int decisions, bool& consistent) {
  auto inside = [config](int c) { return ((config >> c) & 1) != 0; };
  std::array<int, 12> next{};
  next.fill(-1);
  auto add_segment = [&](int f, int ea, int eb, const Eigen::Vector3d& ref) {
    const auto& nf = kFaceNormals[static_cast<std::size_t>(f)];
    const Eigen::Vector3d n(nf[0], nf[1], nf[2]);
    const Eigen::Vector3d p = edge_mid(ea), q = edge_mid(eb);
    if (n.cross(q - p).dot(ref - p) < 0.0) std::swap(ea, eb);
    if (next[static_cast<std::size_t>(ea)] != -1) consistent = false;
    next[static_cast<std::size_t>(ea)] = eb;
  };
  for (int f = 0; f < 6; ++f) {
    const auto& c = kFaces[static_cast<std::size_t>(f)];
    Eigen::Vector3d centre = Eigen::Vector3d::Zero();
    for (int k = 0; k < 4; ++k) centre += 0.25 * corner_pos(c[static_cast<std::size_t>(k)]);
    std::array<int, 4> cross{};  // cross[k]: edge from corner k to corner k+1, or -1
    int count = 0;
    for (int k = 0; k < 4; ++k) {
      const int a = c[static_cast<std::size_t>(k)], b = c[static_cast<std::size_t>((k + 1) % 4)];
      cross[static_cast<std::size_t>(k)] = inside(a) != inside(b) ? edge_between(a, b) : -1;
      count += cross[static_cast<std::size_t>(k)] >= 0;
    }
    if (count == 2) {
      int k0 = -1, k1 = -1;
      for (int k = 0; k < 4; ++k) {
        if (cross[static_cast<std::size_t>(k)] >= 0) (k0 < 0 ? k0 : k1) = k;
      }
      Eigen::Vector3d ref;
      if (k1 - k0 == 1 || (k0 == 0 && k1 == 3)) {
        // Adjacent edges cut off the corner they share.
        const int shared = (k1 - k0 == 1) ? c[static_cast<std::size_t>(k1)] : c[0];
        ref = inside(shared) ? corner_pos(shared) : centre;
      } else {
        // Opposite edges split the face in halves: any inside corner marks the inside half.
        ref = centre;
        for (int k = 0; k < 4; ++k) {
          if (inside(c[static_cast<std::size_t>(k)])) {
            ref = corner_pos(c[static_cast<std::size_t>(k)]);
            break;
          }
        }
      }
      add_segment(f, cross[static_cast<std::size_t>(k0)], cross[static_cast<std::size_t>(k1)], ref);
    } else if (count == 4) {
      // Two diagonal corners inside. Joined: the inside runs across the face centre and the segments cut off
      // the outside corners; separated: they cut off the inside corners.
      const bool joined = ((decisions >> f) & 1) != 0;
      for (int k = 0; k < 4; ++k) {
        const int corner = c[static_cast<std::size_t>(k)];
        if (inside(corner) == joined) continue;  // joined: cut outside corners; separated: cut inside ones
        const int e_in = cross[static_cast<std::size_t>((k + 3) % 4)], e_out = cross[static_cast<std::size_t>(k)];
        add_segment(f, e_in, e_out, inside(corner) ? corner_pos(corner) : centre);
      }
    }
  }
  CubeCase cc;
  std::array<bool, 12> used{};
  std::size_t write = 0;
  for (int start = 0; start < 12; ++start) {
    if (next[static_cast<std::size_t>(start)] < 0 || used[static_cast<std::size_t>(start)]) continue;
    std::uint8_t size = 0;
    int e = start;
    while (!used[static_cast<std::size_t>(e)]) {
      used[static_cast<std::size_t>(e)] = true;
      cc.edges[write++] = static_cast<std::uint8_t>(e);
      ++size;
      e = next[static_cast<std::size_t>(e)];
      if (e < 0) {
        consistent = false;
        break;
      }
    }
    if (e != start) consistent = false;
    if (cc.loops < 4) cc.size[cc.loops++] = size;
  }
  return cc;
}

// The winding of the traced loops relative to the outward normal (inside -> outside); the same for every
// configuration when the segment rule is consistent. Measured on a single-corner case.
bool loops_point_inward() {
  bool ok = true;
  const CubeCase cc = build_case(1, 0, ok);
  Eigen::Vector3d newell = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < cc.size[0]; ++i) {
    const Eigen::Vector3d a = edge_mid(cc.edges[i]), b = edge_mid(cc.edges[(i + 1) % cc.size[0]]);
    newell += a.cross(b);
  }
  return newell.dot(Eigen::Vector3d(1, 1, 1)) < 0.0;  // corner 0 inside: outward is +x+y+z
}

const Table& table() {
  static const Table t = [] {
    Table tab;
    tab.cases.resize(256 * 64);
    const bool reverse = loops_point_inward();
    for (int config = 0; config < 256; ++config) {
      std::uint8_t amb = 0;
      for (int f = 0; f < 6; ++f) {
        const auto& c = kFaces[static_cast<std::size_t>(f)];
        int changes = 0;
        for (int k = 0; k < 4; ++k) {
          changes += ((config >> c[static_cast<std::size_t>(k)]) & 1) != ((config >> c[static_cast<std::size_t>((k + 1) % 4)]) & 1);
        }
        if (changes == 4) amb = static_cast<std::uint8_t>(amb | (1u << f));
      }
      tab.ambiguous[static_cast<std::size_t>(config)] = amb;
      for (int d = 0; d < 64; ++d) {
        if ((d & ~amb) != 0) continue;  // decisions only on ambiguous faces
        bool ok = true;
        CubeCase cc = build_case(config, d, ok);
        assert(ok);
        if (reverse) {
          std::size_t off = 0;
          for (std::size_t l = 0; l < cc.loops; ++l) {
            std::reverse(cc.edges.begin() + static_cast<std::ptrdiff_t>(off), cc.edges.begin() + static_cast<std::ptrdiff_t>(off + cc.size[l]));
            off += cc.size[l];
          }
        }
        std::size_t off = 0;
        for (std::size_t l = 0; l < cc.loops; ++l) {
          cc.fan[l] = fan_rule(cc.edges.data() + off, cc.size[l]);
          off += cc.size[l];
        }
        tab.cases[static_cast<std::size_t>(config) * 64 + static_cast<std::size_t>(d)] = cc;
      }
    }
    return tab;
  }();
  return t;
}

}  // namespace

StreamingMarchingCubes::StreamingMarchingCubes(std::uint32_t width, std::uint32_t height, VoxelSize voxel, float iso)
    : w_(width), h_(height), voxel_(voxel), iso_(iso) {
  (void)table();
  mesh_.unit = "um";
  const std::size_t n = std::size_t{w_} * h_;
  prev_.resize(n);
  cur_.resize(n);
  prev_in_.resize(n);
  cur_in_.resize(n);
  words_ = (std::size_t{w_} + 63) / 64;
  prev_bits_.assign(words_ * h_, 0);
  cur_bits_.assign(words_ * h_, 0);
  const std::size_t nx = w_ > 0 ? std::size_t{w_ - 1} * h_ : 0;
  const std::size_t ny = h_ > 0 ? std::size_t{w_} * (h_ - 1) : 0;
  prev_x_.reset(nx);
  cur_x_.reset(nx);
  prev_y_.reset(ny);
  cur_y_.reset(ny);
  z_.reset(n);
}

std::int32_t StreamingMarchingCubes::vertex_on(std::size_t slot, EdgeMap& map, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                               float va, float vb) {
  std::int32_t& id = map.id[slot];
  if (id >= 0) return id;
  map.set.push_back(static_cast<std::uint32_t>(slot));
  const double iso = static_cast<double>(iso_), a_val = static_cast<double>(va), b_val = static_cast<double>(vb);
  double t = (iso - a_val) / (b_val - a_val);
  if (!std::isfinite(t)) t = 0.5;
  t = std::clamp(t, 1e-3, 1.0 - 1e-3);
  id = static_cast<std::int32_t>(mesh_.vertices.size());
  mesh_.vertices.push_back(a + t * (b - a));
  return id;
}

void StreamingMarchingCubes::add_slice(std::span<const float> values) {
  assert(values.size() >= std::size_t{w_} * h_);
  std::vector<float> copy(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(std::size_t{w_} * h_));
  add_slice(std::move(copy));
}

void StreamingMarchingCubes::add_slice(std::vector<float>&& values) {
  const std::size_t n = std::size_t{w_} * h_;
  assert(values.size() >= n);
  auto& dst = slices_ == 0 ? prev_ : cur_;
  auto& in = slices_ == 0 ? prev_in_ : cur_in_;
  dst = std::move(values);
  auto& bits = slices_ == 0 ? prev_bits_ : cur_bits_;
  std::uint64_t inside = 0;
  // NaN compares false: outside.
  for (std::size_t i = 0; i < n; ++i) in[i] = dst[i] > iso_ ? 1 : 0;
  for (std::size_t y = 0; y < h_; ++y) {
    const std::uint8_t* src = in.data() + y * w_;
    std::uint64_t* row = bits.data() + y * words_;
    for (std::size_t k = 0; k < words_; ++k) {
      const std::size_t x0 = k * 64, x1 = std::min<std::size_t>(w_, x0 + 64);
      std::uint64_t word = 0;
      for (std::size_t x = x0; x < x1; ++x) word |= std::uint64_t{src[x]} << (x - x0);
      row[k] = word;
      inside += static_cast<std::uint64_t>(__builtin_popcountll(word));
    }
  }
  inside_voxels_ += inside;
  ++slices_;
  if (slices_ == 1) return;
  polygonise_slab();
  std::swap(prev_, cur_);
  std::swap(prev_in_, cur_in_);
  std::swap(prev_bits_, cur_bits_);
  std::swap(prev_x_, cur_x_);
  std::swap(prev_y_, cur_y_);
  cur_x_.clear();
  cur_y_.clear();
  z_.clear();
}

void StreamingMarchingCubes::polygonise_slab() {
  if (w_ < 2 || h_ < 2) return;
  const Table& tab = table();
  const double z0 = static_cast<double>(slices_ - 2) * voxel_.z_um, z1 = static_cast<double>(slices_ - 1) * voxel_.z_um;
  const std::size_t w = w_;
  std::vector<std::uint32_t> columns;
  columns.reserve(w_);
  for (std::uint32_t cy = 0; cy + 1 < h_; ++cy) {
    const std::size_t r0 = std::size_t{cy} * w, r1 = r0 + w;
    // The cubes of this row that are neither all inside nor all outside, 64 at a time.
    columns.clear();
    const std::uint64_t* p0 = prev_bits_.data() + std::size_t{cy} * words_;
    const std::uint64_t* p1 = p0 + words_;
    const std::uint64_t* c0 = cur_bits_.data() + std::size_t{cy} * words_;
    const std::uint64_t* c1 = c0 + words_;
    for (std::size_t k = 0; k < words_; ++k) {
      const std::uint64_t o = p0[k] | p1[k] | c0[k] | c1[k], a = p0[k] & p1[k] & c0[k] & c1[k];
      const std::uint64_t o_next = k + 1 < words_ ? (p0[k + 1] | p1[k + 1] | c0[k + 1] | c1[k + 1]) : 0;
      const std::uint64_t a_next = k + 1 < words_ ? (p0[k + 1] & p1[k + 1] & c0[k + 1] & c1[k + 1]) : 0;
      const std::uint64_t any = o | (o >> 1) | (o_next << 63);
      const std::uint64_t all = a & ((a >> 1) | (a_next << 63));
      std::uint64_t mixed = any & ~all;
      while (mixed) {
        const auto bit = static_cast<std::uint32_t>(__builtin_ctzll(mixed));
        mixed &= mixed - 1;
        const std::uint32_t cx = static_cast<std::uint32_t>(k * 64) + bit;
        if (cx + 1 < w_) columns.push_back(cx);
      }
    }
    for (const std::uint32_t cx : columns) {
      const std::size_t i00 = r0 + cx, i10 = i00 + 1, i01 = r1 + cx, i11 = i01 + 1;
      const int config = prev_in_[i00] | (prev_in_[i10] << 1) | (prev_in_[i01] << 2) | (prev_in_[i11] << 3) |
                         (cur_in_[i00] << 4) | (cur_in_[i10] << 5) | (cur_in_[i01] << 6) | (cur_in_[i11] << 7);
      if (config == 0 || config == 255) continue;
      // Corner order: bit 0 = x, bit 1 = y, bit 2 = z (slab's upper slice).
      const std::array<float, 8> v{prev_[i00], prev_[i10], prev_[i01], prev_[i11], cur_[i00], cur_[i10], cur_[i01], cur_[i11]};
      int decisions = 0;
      const std::uint8_t amb = tab.ambiguous[static_cast<std::size_t>(config)];
      if (amb != 0) {
        for (int f = 0; f < 6; ++f) {
          if (!((amb >> f) & 1)) continue;
          const auto& c = kFaces[static_cast<std::size_t>(f)];
          const auto iso = static_cast<double>(iso_);
          const double a = static_cast<double>(v[static_cast<std::size_t>(c[0])]) - iso;
          const double b = static_cast<double>(v[static_cast<std::size_t>(c[1])]) - iso;
          const double cc = static_cast<double>(v[static_cast<std::size_t>(c[2])]) - iso;
          const double d = static_cast<double>(v[static_cast<std::size_t>(c[3])]) - iso;
          // Asymptotic decider: the bilinear interpolant at its saddle point.
          const double denom = a + cc - b - d;
          const double saddle = denom != 0.0 ? (a * cc - b * d) / denom : 0.0;
          if (saddle > 0.0) decisions |= 1 << f;
        }
      }
      const CubeCase& cs = tab.cases[static_cast<std::size_t>(config) * 64 + static_cast<std::size_t>(decisions)];
      std::array<std::int32_t, 12> ids{};
      for (std::size_t k = 0, total = static_cast<std::size_t>(cs.size[0]) + cs.size[1] + cs.size[2] + cs.size[3]; k < total; ++k) {
        const int e = cs.edges[k];
        const int ca = kEdges[static_cast<std::size_t>(e)][0], cb = kEdges[static_cast<std::size_t>(e)][1];
        auto pos = [&](int c) {
          return Eigen::Vector3d((cx + (c & 1)) * voxel_.x_um, (cy + ((c >> 1) & 1)) * voxel_.y_um, (c >> 2) & 1 ? z1 : z0);
        };
        const float va = v[static_cast<std::size_t>(ca)], vb = v[static_cast<std::size_t>(cb)];
        std::int32_t id;
        if (e < 4) {
          const std::size_t slot = (std::size_t{cy} + ((ca >> 1) & 1)) * (w - 1) + cx;
          id = vertex_on(slot, (ca >> 2) & 1 ? cur_x_ : prev_x_, pos(ca), pos(cb), va, vb);
        } else if (e < 8) {
          const std::size_t slot = std::size_t{cy} * w + cx + (ca & 1);
          id = vertex_on(slot, (ca >> 2) & 1 ? cur_y_ : prev_y_, pos(ca), pos(cb), va, vb);
        } else {
          const std::size_t slot = (std::size_t{cy} + ((ca >> 1) & 1)) * w + cx + (ca & 1);
          id = vertex_on(slot, z_, pos(ca), pos(cb), va, vb);
        }
        ids[k] = id;
      }
      std::size_t off = 0;
      for (std::size_t l = 0; l < cs.loops; ++l) {
        const std::size_t m = cs.size[l];
        const std::int32_t* p = ids.data() + off;
        off += m;
        auto tri = [&](std::int32_t a, std::int32_t b, std::int32_t c) {
          mesh_.faces.push_back({static_cast<std::uint32_t>(a), static_cast<std::uint32_t>(b), static_cast<std::uint32_t>(c)});
        };
        const std::uint8_t rule = cs.fan[l];
        if (m == 3) {
          tri(p[0], p[1], p[2]);
        } else if (rule == kCentroid) {
          Eigen::Vector3d c = Eigen::Vector3d::Zero();
          for (std::size_t k = 0; k < m; ++k) c += mesh_.vertices[static_cast<std::size_t>(p[k])];
          const auto centre = static_cast<std::int32_t>(mesh_.vertices.size());
          mesh_.vertices.push_back(c / static_cast<double>(m));
          for (std::size_t k = 0; k < m; ++k) tri(p[k], p[(k + 1) % m], centre);
        } else if (m == 4) {
          // The shorter allowed diagonal gives the better pair of triangles.
          const auto& V = mesh_.vertices;
          const double d02 = (V[static_cast<std::size_t>(p[0])] - V[static_cast<std::size_t>(p[2])]).squaredNorm();
          const double d13 = (V[static_cast<std::size_t>(p[1])] - V[static_cast<std::size_t>(p[3])]).squaredNorm();
          const bool use02 = rule == 1 || (rule == 3 && d02 <= d13);
          if (use02) {
            tri(p[0], p[1], p[2]);
            tri(p[0], p[2], p[3]);
          } else {
            tri(p[1], p[2], p[3]);
            tri(p[1], p[3], p[0]);
          }
        } else {
          for (std::size_t k = 1; k + 1 < m; ++k) tri(p[rule], p[(rule + k) % m], p[(rule + k + 1) % m]);
        }
      }
    }
  }
}

void StreamingMarchingCubes::reserve(std::size_t vertices, std::size_t faces) {
  try {
    mesh_.vertices.reserve(vertices);
    mesh_.faces.reserve(faces);
  } catch (const std::exception&) {
    // More than the system will give at once (bad_alloc, length_error): the arrays grow as they did.
  }
}

TriangleMesh marching_cubes(std::span<const float> volume, std::uint32_t width, std::uint32_t height, std::uint32_t depth,
                            VoxelSize voxel, float iso) {
  StreamingMarchingCubes mc(width, height, voxel, iso);
  const std::size_t n = std::size_t{width} * height;
  for (std::uint32_t z = 0; z < depth; ++z) mc.add_slice(volume.subspan(z * n, n));
  return mc.take_mesh();
}

}  // namespace lithoscan::processing::mesh
