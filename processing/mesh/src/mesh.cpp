// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/mesh.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>
#include <numeric>
#include <optional>
#include <unordered_map>

#include <Eigen/Geometry>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::mesh {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr std::uint32_t kNone = std::numeric_limits<std::uint32_t>::max();

// Runs fn(begin, end, block) over contiguous blocks of [0, n) on the worker threads.
template <class Fn>
void for_blocks(std::size_t n, Fn&& fn) {
  const std::size_t workers = default_worker_count();
  const std::size_t blocks = std::max<std::size_t>(1, std::min(workers * 4, n / 4096 + 1));
  const std::size_t step = (n + blocks - 1) / blocks;
  parallel_for(0, blocks, [&](std::size_t b) {
    const std::size_t lo = b * step, hi = std::min(n, lo + step);
    if (lo < hi) fn(lo, hi, b);
  });
}

std::size_t block_count(std::size_t n) {
  const std::size_t workers = default_worker_count();
  return std::max<std::size_t>(1, std::min(workers * 4, n / 4096 + 1));
}

struct Neighbour {
  std::uint32_t w;
  std::int8_t dir;  // +1: a face walks v -> w, -1: w -> v
};

// The edges around vertex v, each neighbour once with the number of faces on that edge and how they walk it.
struct EdgeAround {
  std::uint32_t w;
  std::uint32_t faces;
  std::int32_t dir_sum;
};
void edges_around(const TriangleMesh& m, const VertexFaces& vf, std::uint32_t v, std::vector<Neighbour>& scratch,
                  std::vector<EdgeAround>& out) {
  scratch.clear();
  out.clear();
  for (auto f : vf.of(v)) {
    const auto& t = m.faces[f];
    const int i = t[0] == v ? 0 : t[1] == v ? 1 : 2;
    scratch.push_back({t[static_cast<std::size_t>((i + 1) % 3)], 1});
    scratch.push_back({t[static_cast<std::size_t>((i + 2) % 3)], -1});
  }
  std::sort(scratch.begin(), scratch.end(), [](const Neighbour& a, const Neighbour& b) { return a.w < b.w; });
  for (std::size_t k = 0; k < scratch.size();) {
    std::size_t j = k;
    std::int32_t dir = 0;
    while (j < scratch.size() && scratch[j].w == scratch[k].w) dir += scratch[j++].dir;
    out.push_back({scratch[k].w, static_cast<std::uint32_t>(j - k), dir});
    k = j;
  }
}

std::array<double, 3> triangle_angles(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  auto angle = [](const Eigen::Vector3d& u, const Eigen::Vector3d& v) { return std::atan2(u.cross(v).norm(), u.dot(v)); };
  return {angle(b - a, c - a), angle(c - b, a - b), angle(a - c, b - c)};
}

double triangle_area(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  return 0.5 * (b - a).cross(c - a).norm();
}


}  // namespace

VertexFaces::VertexFaces(const TriangleMesh& m) {
  offsets.assign(m.vertices.size() + 1, 0);
  for (const auto& f : m.faces) {
    for (auto v : f) ++offsets[v + 1];
  }
  std::partial_sum(offsets.begin(), offsets.end(), offsets.begin());
  faces.resize(offsets.back());
  std::vector<std::uint32_t> fill(offsets.begin(), offsets.end() - 1);
  for (std::uint32_t i = 0; i < m.faces.size(); ++i) {
    for (auto v : m.faces[i]) faces[fill[v]++] = i;
  }
}

EdgeCounts count_edges(const TriangleMesh& m, const VertexFaces& vf) {
  const std::size_t n = m.vertices.size();
  std::vector<EdgeCounts> partial(block_count(n));
  for_blocks(n, [&](std::size_t lo, std::size_t hi, std::size_t b) {
    std::vector<Neighbour> scratch;
    std::vector<EdgeAround> around;
    EdgeCounts c;
    for (std::size_t v = lo; v < hi; ++v) {
      edges_around(m, vf, static_cast<std::uint32_t>(v), scratch, around);
      for (const auto& e : around) {
        if (e.w <= v) continue;
        ++c.edges;
        if (e.faces == 1) ++c.boundary;
        if (e.faces > 2) ++c.non_manifold;
        if (e.faces == 2 && e.dir_sum != 0) ++c.inconsistent;
      }
    }
    partial[b] = c;
  });
  EdgeCounts total;
  for (const auto& c : partial) {
    total.edges += c.edges;
    total.boundary += c.boundary;
    total.non_manifold += c.non_manifold;
    total.inconsistent += c.inconsistent;
  }
  return total;
}

Topology::Topology(const TriangleMesh& m) : vf(m) {
  const std::size_t n = m.vertices.size();
  on_boundary.assign(n, 0);
  const std::size_t nb = block_count(n);
  std::vector<EdgeCounts> partial(nb);
  std::vector<std::vector<std::array<std::uint32_t, 2>>> edges(nb);
  for_blocks(n, [&](std::size_t lo, std::size_t hi, std::size_t b) {
    std::vector<Neighbour> scratch;
    std::vector<EdgeAround> around;
    EdgeCounts c;
    for (std::size_t v = lo; v < hi; ++v) {
      edges_around(m, vf, static_cast<std::uint32_t>(v), scratch, around);
      for (const auto& e : around) {
        if (e.faces != 2) on_boundary[v] = 1;
        if (e.w <= v) continue;
        ++c.edges;
        if (e.faces == 1) {
          ++c.boundary;
          edges[b].push_back(e.dir_sum > 0 ? std::array<std::uint32_t, 2>{static_cast<std::uint32_t>(v), e.w}
                                           : std::array<std::uint32_t, 2>{e.w, static_cast<std::uint32_t>(v)});
        }
        if (e.faces > 2) ++c.non_manifold;
        if (e.faces == 2 && e.dir_sum != 0) ++c.inconsistent;
      }
    }
    partial[b] = c;
  });
  for (std::size_t b = 0; b < nb; ++b) {
    counts.edges += partial[b].edges;
    counts.boundary += partial[b].boundary;
    counts.non_manifold += partial[b].non_manifold;
    counts.inconsistent += partial[b].inconsistent;
    boundary_edges.insert(boundary_edges.end(), edges[b].begin(), edges[b].end());
  }
}

std::vector<std::vector<std::uint32_t>> boundary_loops(const Topology& t) {
  std::unordered_multimap<std::uint32_t, std::uint32_t> out_edges;
  out_edges.reserve(t.boundary_edges.size());
  for (const auto& e : t.boundary_edges) out_edges.emplace(e[0], e[1]);
  std::vector<std::vector<std::uint32_t>> loops;
  // Start from the edges in their listed order, so the result does not depend on hashing.
  for (const auto& first : t.boundary_edges) {
    auto range = out_edges.equal_range(first[0]);
    auto it = range.first;
    for (; it != range.second && it->second != first[1]; ++it) {
    }
    if (it == range.second) continue;  // already walked
    const std::uint32_t start = first[0];
    std::vector<std::uint32_t> loop{start};
    std::uint32_t cur = it->second;
    out_edges.erase(it);
    while (cur != start) {
      loop.push_back(cur);
      auto nx = out_edges.find(cur);
      if (nx == out_edges.end()) break;  // an open chain (non-manifold boundary): stop here
      cur = nx->second;
      out_edges.erase(nx);
    }
    loops.push_back(std::move(loop));
  }
  return loops;
}

std::vector<std::vector<std::uint32_t>> boundary_loops(const TriangleMesh& m, const VertexFaces&) {
  return boundary_loops(Topology(m));
}

Quality measure_quality(const TriangleMesh& m, const Topology* topology) {
  Quality q;
  q.vertices = m.vertices.size();
  q.faces = m.faces.size();
  if (m.faces.empty()) return q;
  struct Acc {
    double min_angle = 180.0, sum_min = 0.0, max_ar = 0.0, sum_ar = 0.0, area = 0.0, edge_len = 0.0;
    std::uint64_t below10 = 0, below20 = 0, degenerate = 0, counted = 0;
    std::array<std::uint64_t, 64> ar_hist{};
  };
  std::vector<Acc> partial(block_count(m.faces.size()));
  for_blocks(m.faces.size(), [&](std::size_t lo, std::size_t hi, std::size_t b) {
    Acc a;
    for (std::size_t i = lo; i < hi; ++i) {
      const auto& f = m.faces[i];
      const auto& p0 = m.vertices[f[0]];
      const auto& p1 = m.vertices[f[1]];
      const auto& p2 = m.vertices[f[2]];
      const double l0 = (p1 - p0).norm(), l1 = (p2 - p1).norm(), l2 = (p0 - p2).norm();
      const double area = triangle_area(p0, p1, p2);
      a.edge_len += l0 + l1 + l2;
      a.area += area;
      if (!(area > 1e-12 * (l0 * l0 + l1 * l1 + l2 * l2)) || f[0] == f[1] || f[1] == f[2] || f[0] == f[2]) {
        ++a.degenerate;
        a.min_angle = 0.0;
        continue;
      }
      // The smallest angle is opposite the shortest edge (law of cosines).
      const double la = std::min({l0, l1, l2}), lc = std::max({l0, l1, l2}), lb = l0 + l1 + l2 - la - lc;
      const double mn = std::acos(std::clamp((lb * lb + lc * lc - la * la) / (2.0 * lb * lc), -1.0, 1.0)) * 180.0 / kPi;
      const double inradius = 2.0 * area / (l0 + l1 + l2);
      const double ar = std::max({l0, l1, l2}) / (2.0 * std::sqrt(3.0) * inradius);
      a.min_angle = std::min(a.min_angle, mn);
      a.sum_min += mn;
      a.max_ar = std::max(a.max_ar, ar);
      a.sum_ar += ar;
      a.below10 += mn < 10.0;
      a.below20 += mn < 20.0;
      ++a.counted;
      // log2 bins of (ar - 1) + 1, eight per octave
      const int bin = std::clamp(static_cast<int>(std::log2(ar) * 8.0), 0, 63);
      ++a.ar_hist[static_cast<std::size_t>(bin)];
    }
    partial[b] = a;
  });
  Acc t;
  for (const auto& a : partial) {
    t.min_angle = std::min(t.min_angle, a.min_angle);
    t.sum_min += a.sum_min;
    t.max_ar = std::max(t.max_ar, a.max_ar);
    t.sum_ar += a.sum_ar;
    t.area += a.area;
    t.edge_len += a.edge_len;
    t.below10 += a.below10;
    t.below20 += a.below20;
    t.degenerate += a.degenerate;
    t.counted += a.counted;
    for (std::size_t k = 0; k < 64; ++k) t.ar_hist[k] += a.ar_hist[k];
  }
  const double nf = static_cast<double>(m.faces.size());
  q.min_angle_deg = t.min_angle;
  q.mean_min_angle_deg = t.counted ? t.sum_min / static_cast<double>(t.counted) : 0.0;
  q.share_min_angle_below_10 = static_cast<double>(t.below10 + t.degenerate) / nf;
  q.share_min_angle_below_20 = static_cast<double>(t.below20 + t.degenerate) / nf;
  q.max_aspect_ratio = t.degenerate ? std::numeric_limits<double>::infinity() : t.max_ar;
  q.mean_aspect_ratio = t.counted ? t.sum_ar / static_cast<double>(t.counted) : 0.0;
  std::uint64_t acc = 0;
  const auto target = static_cast<std::uint64_t>(0.99 * static_cast<double>(t.counted));
  for (std::size_t k = 0; k < 64; ++k) {
    acc += t.ar_hist[k];
    if (acc >= target) {
      q.p99_aspect_ratio = std::exp2(static_cast<double>(k + 1) / 8.0);
      break;
    }
  }
  q.degenerate_faces = t.degenerate;
  q.area = t.area;
  q.mean_edge_length = t.edge_len / (3.0 * nf);
  std::optional<Topology> own;
  if (!topology) topology = &own.emplace(m);
  q.edges = topology->counts;
  q.boundary_loops = q.edges.boundary ? boundary_loops(*topology).size() : 0;
  return q;
}

nlohmann::json Quality::to_json() const {
  auto finite = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  return {{"vertices", vertices},
          {"faces", faces},
          {"min_angle_deg", min_angle_deg},
          {"mean_min_angle_deg", mean_min_angle_deg},
          {"share_min_angle_below_10deg", share_min_angle_below_10},
          {"share_min_angle_below_20deg", share_min_angle_below_20},
          {"max_aspect_ratio", finite(max_aspect_ratio)},
          {"mean_aspect_ratio", mean_aspect_ratio},
          {"p99_aspect_ratio", p99_aspect_ratio},
          {"degenerate_faces", degenerate_faces},
          {"edges", edges.edges},
          {"boundary_edges", edges.boundary},
          {"non_manifold_edges", edges.non_manifold},
          {"inconsistently_oriented_edges", edges.inconsistent},
          {"boundary_loops", boundary_loops},
          {"area", area},
          {"mean_edge_length", mean_edge_length}};
}

std::size_t remove_degenerate_faces(TriangleMesh& m, double min_area) {
  const std::size_t before = m.faces.size();
  std::erase_if(m.faces, [&](const std::array<std::uint32_t, 3>& f) {
    if (f[0] == f[1] || f[1] == f[2] || f[0] == f[2]) return true;
    return !(triangle_area(m.vertices[f[0]], m.vertices[f[1]], m.vertices[f[2]]) > min_area);
  });
  return before - m.faces.size();
}

std::vector<std::uint32_t> remove_unreferenced_vertices(TriangleMesh& m) {
  std::vector<std::uint32_t> map(m.vertices.size(), kNone);
  for (const auto& f : m.faces) {
    for (auto v : f) map[v] = 0;
  }
  std::uint32_t next = 0;
  for (std::size_t v = 0; v < map.size(); ++v) {
    if (map[v] == 0) map[v] = next++;
  }
  auto compact = [&](auto& values) {
    if (values.size() != map.size()) return;
    for (std::size_t v = 0; v < map.size(); ++v) {
      if (map[v] != kNone) values[map[v]] = values[v];
    }
    values.resize(next);
  };
  compact(m.vertices);
  compact(m.normals);
  compact(m.colors);
  for (auto& [name, values] : m.scalars) compact(values);
  for (auto& f : m.faces) {
    for (auto& v : f) v = map[v];
  }
  return map;
}

std::size_t remove_small_components(TriangleMesh& m, std::size_t min_faces) {
  if (min_faces <= 1 || m.faces.empty()) return 0;
  std::vector<std::uint32_t> parent(m.vertices.size());
  std::iota(parent.begin(), parent.end(), 0u);
  auto find = [&](std::uint32_t x) {
    while (parent[x] != x) {
      parent[x] = parent[parent[x]];
      x = parent[x];
    }
    return x;
  };
  for (const auto& f : m.faces) {
    const auto a = find(f[0]), b = find(f[1]), c = find(f[2]);
    parent[b] = a;
    parent[find(c)] = a;
  }
  std::vector<std::uint32_t> faces_of_root(m.vertices.size(), 0);
  for (const auto& f : m.faces) ++faces_of_root[find(f[0])];
  const std::size_t before = m.faces.size();
  std::erase_if(m.faces, [&](const std::array<std::uint32_t, 3>& f) { return faces_of_root[find(f[0])] < min_faces; });
  const std::size_t dropped = before - m.faces.size();
  if (dropped) remove_unreferenced_vertices(m);
  return dropped;
}

void compute_vertex_normals(TriangleMesh& m) {
  std::vector<Eigen::Vector3d> acc(m.vertices.size(), Eigen::Vector3d::Zero());
  for (const auto& f : m.faces) {
    const Eigen::Vector3d n = (m.vertices[f[1]] - m.vertices[f[0]]).cross(m.vertices[f[2]] - m.vertices[f[0]]);
    acc[f[0]] += n;
    acc[f[1]] += n;
    acc[f[2]] += n;
  }
  m.normals.resize(m.vertices.size());
  parallel_for(0, m.vertices.size(), [&](std::size_t v) {
    const double len = acc[v].norm();
    m.normals[v] = len > 0 ? Eigen::Vector3f((acc[v] / len).cast<float>()) : Eigen::Vector3f::Zero();
  });
}

// ---------------------------------------------------------------------------------------------------------
// Loop subdivision of a region.

namespace {

std::uint64_t edge_key(std::uint32_t a, std::uint32_t b) {
  return a < b ? (std::uint64_t{a} << 32) | b : (std::uint64_t{b} << 32) | a;
}

double loop_beta(std::size_t n) {
  const double c = 3.0 / 8.0 + 0.25 * std::cos(2.0 * kPi / static_cast<double>(n));
  return (5.0 / 8.0 - c * c) / static_cast<double>(n);
}

}  // namespace

SubdivideReport loop_subdivide(TriangleMesh& m, std::vector<std::uint8_t>& selected, int iterations) {
  SubdivideReport rep;
  rep.faces_before = m.faces.size();
  selected.resize(m.faces.size(), 0);
  const std::size_t vertices_start = m.vertices.size();
  for (int it = 0; it < iterations; ++it) {
    if (std::none_of(selected.begin(), selected.end(), [](std::uint8_t s) { return s != 0; })) break;
    const VertexFaces vf(m);
    // Faces on an edge (at most a few; intersect the two vertices' lists).
    auto faces_on = [&](std::uint32_t a, std::uint32_t b, std::array<std::uint32_t, 4>& out) {
      std::size_t k = 0;
      for (auto f : vf.of(a)) {
        const auto& t = m.faces[f];
        if ((t[0] == b || t[1] == b || t[2] == b) && k < out.size()) out[k++] = f;
      }
      return k;
    };
    auto opposite = [&](std::uint32_t f, std::uint32_t a, std::uint32_t b) {
      const auto& t = m.faces[f];
      for (auto v : t) {
        if (v != a && v != b) return v;
      }
      return a;
    };
    // New edge points on every edge of a selected face.
    std::unordered_map<std::uint64_t, std::uint32_t> split;
    const std::vector<Eigen::Vector3d> old = m.vertices;
    const bool has_colors = m.colors.size() == old.size();
    const bool has_normals = m.normals.size() == old.size();
    auto add_vertex = [&](std::uint32_t a, std::uint32_t b, const Eigen::Vector3d& p) {
      const auto id = static_cast<std::uint32_t>(m.vertices.size());
      m.vertices.push_back(p);
      if (has_colors) {
        Rgb c{};
        for (std::size_t k = 0; k < 3; ++k) c[k] = static_cast<std::uint8_t>((m.colors[a][k] + m.colors[b][k] + 1) / 2);
        m.colors.push_back(c);
      }
      if (has_normals) m.normals.push_back((m.normals[a] + m.normals[b]).normalized());
      for (auto& [name, values] : m.scalars) {
        if (values.size() + 1 == m.vertices.size()) values.push_back(0.5f * (values[a] + values[b]));
      }
      return id;
    };
    for (std::uint32_t f = 0; f < m.faces.size(); ++f) {
      if (!selected[f]) continue;
      const auto t = m.faces[f];
      for (int k = 0; k < 3; ++k) {
        const auto a = t[static_cast<std::size_t>(k)], b = t[static_cast<std::size_t>((k + 1) % 3)];
        const auto key = edge_key(a, b);
        if (split.count(key)) continue;
        std::array<std::uint32_t, 4> on{};
        const std::size_t count = faces_on(a, b, on);
        Eigen::Vector3d p = 0.5 * (old[a] + old[b]);
        if (count == 2 && selected[on[0]] && selected[on[1]]) {
          const auto c = opposite(on[0], a, b), d = opposite(on[1], a, b);
          p = 3.0 / 8.0 * (old[a] + old[b]) + 1.0 / 8.0 * (old[c] + old[d]);
        }
        split.emplace(key, add_vertex(a, b, p));
      }
    }
    // Even vertices: eq. (7) for vertices whose whole umbrella is selected and closed.
    std::vector<Neighbour> scratch;
    std::vector<EdgeAround> around;
    for (std::uint32_t v = 0; v < old.size(); ++v) {
      const auto fs = vf.of(v);
      if (fs.empty() || !std::all_of(fs.begin(), fs.end(), [&](std::uint32_t f) { return selected[f] != 0; })) continue;
      edges_around(m, vf, v, scratch, around);
      if (!std::all_of(around.begin(), around.end(), [](const EdgeAround& e) { return e.faces == 2; })) continue;
      const std::size_t n = around.size();
      const double beta = loop_beta(n);
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      for (const auto& e : around) sum += old[e.w];
      m.vertices[v] = (1.0 - static_cast<double>(n) * beta) * old[v] + beta * sum;
    }
    // Rebuild faces: red (1:4) where all three edges split, green (1:2, 1:3) where one or two are.
    std::vector<std::array<std::uint32_t, 3>> faces;
    std::vector<std::uint8_t> sel;
    faces.reserve(m.faces.size() + 3 * split.size());
    for (std::uint32_t f = 0; f < m.faces.size(); ++f) {
      const auto t = m.faces[f];
      std::array<std::uint32_t, 3> mid{kNone, kNone, kNone};  // mid[k] on edge t[k] -> t[k+1]
      int count = 0;
      for (int k = 0; k < 3; ++k) {
        auto it2 = split.find(edge_key(t[static_cast<std::size_t>(k)], t[static_cast<std::size_t>((k + 1) % 3)]));
        if (it2 != split.end()) {
          mid[static_cast<std::size_t>(k)] = it2->second;
          ++count;
        }
      }
      const std::uint8_t s = selected[f];
      auto emit = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c) {
        faces.push_back({a, b, c});
        sel.push_back(s);
      };
      if (count == 0) {
        emit(t[0], t[1], t[2]);
      } else if (count == 3) {
        emit(t[0], mid[0], mid[2]);
        emit(mid[0], t[1], mid[1]);
        emit(mid[2], mid[1], t[2]);
        emit(mid[0], mid[1], mid[2]);
      } else if (count == 1) {
        int k = mid[0] != kNone ? 0 : mid[1] != kNone ? 1 : 2;
        const auto a = t[static_cast<std::size_t>(k)], b = t[static_cast<std::size_t>((k + 1) % 3)], c = t[static_cast<std::size_t>((k + 2) % 3)];
        const auto md = mid[static_cast<std::size_t>(k)];
        emit(a, md, c);
        emit(md, b, c);
      } else {
        // The unsplit edge is k: t[k] -> t[k+1]; the split ones follow it.
        int k = mid[0] == kNone ? 0 : mid[1] == kNone ? 1 : 2;
        const auto a = t[static_cast<std::size_t>(k)], b = t[static_cast<std::size_t>((k + 1) % 3)], c = t[static_cast<std::size_t>((k + 2) % 3)];
        const auto m1 = mid[static_cast<std::size_t>((k + 1) % 3)];  // on b -> c
        const auto m2 = mid[static_cast<std::size_t>((k + 2) % 3)];  // on c -> a
        emit(m1, c, m2);
        // Quad a, b, m1, m2: the shorter diagonal.
        if ((m.vertices[a] - m.vertices[m1]).squaredNorm() <= (m.vertices[b] - m.vertices[m2]).squaredNorm()) {
          emit(a, b, m1);
          emit(a, m1, m2);
        } else {
          emit(a, b, m2);
          emit(b, m1, m2);
        }
      }
    }
    m.faces = std::move(faces);
    selected = std::move(sel);
  }
  rep.faces_after = m.faces.size();
  rep.vertices_added = m.vertices.size() - vertices_start;
  return rep;
}

// ---------------------------------------------------------------------------------------------------------
// Energy minimisation (eq. 8).

namespace {

struct FaceTerms {
  double area = 0, edge = 0, angle = 0;
  bool flipped = false;
};

struct EnergyScale {
  double mean_area = 1.0, mean_edge = 1.0;
};

// Cosine of the corner at p between the edges to q and r.
double corner_cos(const Eigen::Vector3d& p, const Eigen::Vector3d& q, const Eigen::Vector3d& r) {
  const Eigen::Vector3d u = q - p, w = r - p;
  const double d = u.norm() * w.norm();
  return d > 0 ? u.dot(w) / d : 1.0;
}

FaceTerms face_terms(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2,
                     const Eigen::Vector3d& n0, const EnergyScale& s) {
  FaceTerms t;
  const Eigen::Vector3d n = (p1 - p0).cross(p2 - p0);
  t.flipped = n.dot(n0) <= 0.0;
  const double a = 0.5 * n.norm();
  t.area = std::pow(a / s.mean_area - 1.0, 2);
  const double l0 = (p1 - p0).norm(), l1 = (p2 - p1).norm(), l2 = (p0 - p2).norm();
  t.edge = 0.5 * (std::pow(l0 / s.mean_edge - 1.0, 2) + std::pow(l1 / s.mean_edge - 1.0, 2) + std::pow(l2 / s.mean_edge - 1.0, 2));
  for (double th : triangle_angles(p0, p1, p2)) t.angle += std::pow(th - kPi / 3.0, 2);
  return t;
}

Eigen::Vector3d perp_toward(const Eigen::Vector3d& e, const Eigen::Vector3d& q) {
  const double ee = e.squaredNorm();
  if (ee <= 0.0) return Eigen::Vector3d::Zero();
  const Eigen::Vector3d r = q - (q.dot(e) / ee) * e;
  const double rn = r.norm();
  return rn > 0.0 ? Eigen::Vector3d(r / rn) : Eigen::Vector3d::Zero();
}

// Gradient of alpha area + beta edge + gamma angle of face (v, a, b) with respect to v.
Eigen::Vector3d face_gradient(const Eigen::Vector3d& v, const Eigen::Vector3d& a, const Eigen::Vector3d& b, const OptimizeParams& p,
                              const EnergyScale& s) {
  Eigen::Vector3d g = Eigen::Vector3d::Zero();
  const Eigen::Vector3d n = (a - v).cross(b - v);
  const double nn = n.norm();
  if (nn <= 0.0) return g;
  const Eigen::Vector3d nh = n / nn;
  const double area = 0.5 * nn;
  g += p.alpha * 2.0 * (area / s.mean_area - 1.0) / s.mean_area * (0.5 * nh.cross(b - a));
  const double la = (v - a).norm(), lb = (v - b).norm();
  if (la > 0) g += p.beta * (la / s.mean_edge - 1.0) / s.mean_edge * (v - a) / la;
  if (lb > 0) g += p.beta * (lb / s.mean_edge - 1.0) / s.mean_edge * (v - b) / lb;
  const auto ang = triangle_angles(v, a, b);  // at v, a, b
  Eigen::Vector3d d_a = Eigen::Vector3d::Zero(), d_b = Eigen::Vector3d::Zero();
  if (la > 0) d_a = -perp_toward(v - a, b - a) / la;  // d theta_a / d v
  if (lb > 0) d_b = -perp_toward(v - b, a - b) / lb;  // d theta_b / d v
  const Eigen::Vector3d d_v = -(d_a + d_b);            // the angles sum to pi
  g += p.gamma * 2.0 * ((ang[0] - kPi / 3.0) * d_v + (ang[1] - kPi / 3.0) * d_a + (ang[2] - kPi / 3.0) * d_b);
  return g;
}

}  // namespace

nlohmann::json OptimizeParams::to_json() const {
  return {{"alpha", alpha}, {"beta", beta}, {"gamma", gamma}, {"delta", delta}, {"tangential_eps", tangential_eps},
          {"max_iterations", max_iterations}, {"tolerance", tolerance}, {"scope", scope_bad_only ? "bad" : "all"},
          {"bad_angle_deg", bad_angle_deg}};
}

nlohmann::json OptimizeReport::to_json() const {
  return {{"iterations", iterations},
          {"energy_before", energy_before},
          {"energy_after", energy_after},
          {"terms_before", {{"area", terms_before[0]}, {"edge", terms_before[1]}, {"angle", terms_before[2]}, {"shape", terms_before[3]}}},
          {"terms_after", {{"area", terms_after[0]}, {"edge", terms_after[1]}, {"angle", terms_after[2]}, {"shape", terms_after[3]}}},
          {"moving_vertices", moving_vertices},
          {"max_displacement", max_displacement}};
}

OptimizeReport optimize_energy(TriangleMesh& m, const OptimizeParams& p, std::span<const std::uint8_t> fixed, const Topology* topology) {
  OptimizeReport rep;
  if (m.faces.empty()) return rep;
  std::optional<Topology> own;
  if (!topology) topology = &own.emplace(m);
  const VertexFaces& vf = topology->vf;
  const std::size_t nv = m.vertices.size();
  // Scale: mean area and edge length over the whole mesh.
  EnergyScale s;
  {
    double area = 0, len = 0;
    for (const auto& f : m.faces) {
      area += triangle_area(m.vertices[f[0]], m.vertices[f[1]], m.vertices[f[2]]);
      len += (m.vertices[f[1]] - m.vertices[f[0]]).norm() + (m.vertices[f[2]] - m.vertices[f[1]]).norm() +
             (m.vertices[f[0]] - m.vertices[f[2]]).norm();
    }
    s.mean_area = std::max(area / static_cast<double>(m.faces.size()), 1e-30);
    s.mean_edge = std::max(len / (3.0 * static_cast<double>(m.faces.size())), 1e-15);
  }
  // Which vertices move: not on a boundary or non-manifold edge, not fixed, and (scope bad) near a bad triangle.
  std::vector<std::uint8_t> moving(nv, 0);
  if (p.scope_bad_only) {
    const double bad = p.bad_angle_deg * kPi / 180.0;
    std::vector<std::uint8_t> bad_face(m.faces.size(), 0);
    const double cos_bad = std::cos(bad);
    parallel_for(0, m.faces.size(), [&](std::size_t f) {
      const auto& t = m.faces[f];
      const auto& a = m.vertices[t[0]];
      const auto& b = m.vertices[t[1]];
      const auto& c = m.vertices[t[2]];
      bad_face[f] = std::max({corner_cos(a, b, c), corner_cos(b, c, a), corner_cos(c, a, b)}) > cos_bad;
    });
    // The vertices of bad triangles and their neighbours (a sliver is often mended by moving the vertices
    // around it).
    for (std::size_t f = 0; f < m.faces.size(); ++f) {
      if (!bad_face[f]) continue;
      for (auto v : m.faces[f]) {
        for (auto g : vf.of(v)) {
          for (auto w : m.faces[g]) moving[w] = 1;
        }
      }
    }
  } else {
    std::fill(moving.begin(), moving.end(), 1);
  }
  parallel_for(0, nv, [&](std::size_t v) {
    if (!moving[v]) return;
    if ((!fixed.empty() && v < fixed.size() && fixed[v]) || topology->on_boundary[v] || vf.of(v).empty()) moving[v] = 0;
  });
  std::vector<std::uint32_t> movers;
  for (std::uint32_t v = 0; v < nv; ++v) {
    if (moving[v]) movers.push_back(v);
  }
  rep.moving_vertices = movers.size();
  if (movers.empty()) return rep;
  // Faces whose energy can change.
  std::vector<std::uint8_t> face_active(m.faces.size(), 0);
  for (auto v : movers) {
    for (auto f : vf.of(v)) face_active[f] = 1;
  }
  std::vector<std::uint32_t> active;
  for (std::uint32_t f = 0; f < m.faces.size(); ++f) {
    if (face_active[f]) active.push_back(f);
  }
  // Reference normals: area-weighted vertex normals (smooth, so a sliver's own unreliable normal does not
  // matter) and, per face, the mean of its vertices' ones, against which a face counts as flipped.
  const std::vector<Eigen::Vector3d> x0 = m.vertices;
  std::vector<Eigen::Vector3d> n0(nv, Eigen::Vector3d::Zero());
  for (auto f : active) {
    const auto& t = m.faces[f];
    for (auto v : t) {
      if (n0[v].squaredNorm() > 0.0) continue;
      Eigen::Vector3d n = Eigen::Vector3d::Zero();
      for (auto g : vf.of(v)) {
        const auto& u = m.faces[g];
        n += (m.vertices[u[1]] - m.vertices[u[0]]).cross(m.vertices[u[2]] - m.vertices[u[0]]);
      }
      n0[v] = n.normalized();
    }
  }
  std::vector<Eigen::Vector3d> face_n0(m.faces.size(), Eigen::Vector3d::Zero());
  for (auto f : active) {
    const auto& t = m.faces[f];
    face_n0[f] = n0[t[0]] + n0[t[1]] + n0[t[2]];
  }
  const double l2 = s.mean_edge * s.mean_edge;

  // Energy of a configuration (weighted total and the four unweighted means). A face turned against its
  // reference normal adds kFlipPenalty to the angle term, so the descent unfolds such faces and never folds
  // new ones.
  constexpr double kFlipPenalty = 10.0;
  auto energy = [&](const std::vector<Eigen::Vector3d>& x, std::array<double, 4>* terms) {
    const std::size_t nb = block_count(active.size());
    std::vector<std::array<double, 4>> part(nb, {0, 0, 0, 0});
    for_blocks(active.size(), [&](std::size_t lo, std::size_t hi, std::size_t b) {
      std::array<double, 4> acc{0, 0, 0, 0};
      for (std::size_t i = lo; i < hi; ++i) {
        const auto f = active[i];
        const auto& t = m.faces[f];
        const FaceTerms ft = face_terms(x[t[0]], x[t[1]], x[t[2]], face_n0[f], s);
        acc[0] += ft.area;
        acc[1] += ft.edge;
        acc[2] += ft.angle + (ft.flipped ? kFlipPenalty : 0.0);
      }
      part[b] = acc;
    });
    const std::size_t nbv = block_count(movers.size());
    std::vector<double> shape(nbv, 0.0);
    for_blocks(movers.size(), [&](std::size_t lo, std::size_t hi, std::size_t b) {
      double acc = 0;
      for (std::size_t i = lo; i < hi; ++i) {
        const auto v = movers[i];
        const Eigen::Vector3d d = x[v] - x0[v];
        acc += (std::pow(d.dot(n0[v]), 2) + p.tangential_eps * d.squaredNorm()) / l2;
      }
      shape[b] = acc;
    });
    std::array<double, 4> sum{0, 0, 0, 0};
    for (const auto& a : part) {
      for (std::size_t k = 0; k < 3; ++k) sum[k] += a[k];
    }
    for (double v : shape) sum[3] += v;
    if (terms) {
      const double nf = static_cast<double>(active.size());
      *terms = {sum[0] / nf, sum[1] / (1.5 * nf), sum[2] / (3.0 * nf), sum[3] / static_cast<double>(movers.size())};
    }
    return p.alpha * sum[0] + p.beta * sum[1] + p.gamma * sum[2] + p.delta * sum[3];
  };

  std::vector<Eigen::Vector3d> x = m.vertices, trial = m.vertices;
  std::vector<Eigen::Vector3d> step(movers.size());
  // A vertex moves at most a quarter of its mean edge length per iteration.
  std::vector<double> cap(movers.size());
  parallel_for(0, movers.size(), [&](std::size_t i) {
    const auto v = movers[i];
    double len = 0;
    std::size_t n = 0;
    for (auto f : vf.of(v)) {
      for (auto w : m.faces[f]) {
        if (w != v) {
          len += (m.vertices[w] - m.vertices[v]).norm();
          ++n;
        }
      }
    }
    cap[i] = 0.25 * (n ? len / static_cast<double>(n) : s.mean_edge);
  });
  double e = energy(x, &rep.terms_before);
  rep.energy_before = e;
  double eta = 0.2;
  for (int it = 0; it < p.max_iterations; ++it) {
    // Preconditioned gradient: divide by the number of faces around the vertex; in units of mean edge^2.
    parallel_for(0, movers.size(), [&](std::size_t i) {
      const auto v = movers[i];
      Eigen::Vector3d g = Eigen::Vector3d::Zero();
      const auto fs = vf.of(v);
      for (auto f : fs) {
        const auto& t = m.faces[f];
        const int k = t[0] == v ? 0 : t[1] == v ? 1 : 2;
        g += face_gradient(x[v], x[t[static_cast<std::size_t>((k + 1) % 3)]], x[t[static_cast<std::size_t>((k + 2) % 3)]], p, s);
      }
      const Eigen::Vector3d d = x[v] - x0[v];
      g += p.delta * 2.0 * (d.dot(n0[v]) * n0[v] + p.tangential_eps * d) / l2;
      // Moves stay in the original tangent plane: the normal part of the shape term is a hard constraint
      // (its gradient still pulls back whatever curvature adds).
      Eigen::Vector3d st = -l2 * g / static_cast<double>(std::max<std::size_t>(fs.size(), 1));
      const Eigen::Vector3d back = -(x[v] - x0[v]).dot(n0[v]) * n0[v];
      step[i] = st - st.dot(n0[v]) * n0[v] + back;
    });
    bool accepted = false;
    double e_new = e;
    for (int tries = 0; tries < 8 && !accepted; ++tries) {
      parallel_for(0, movers.size(), [&](std::size_t i) {
        const auto v = movers[i];
        Eigen::Vector3d d = eta * step[i];
        const double dn = d.norm();
        if (dn > cap[i]) d *= cap[i] / dn;
        trial[v] = x[v] + d;
        if (!p.bounds.isEmpty()) trial[v] = trial[v].cwiseMax(p.bounds.min()).cwiseMin(p.bounds.max());
      });
      e_new = energy(trial, nullptr);
      if (e_new < e) {
        accepted = true;
      } else {
        eta *= 0.3;
        for (auto v : movers) trial[v] = x[v];
      }
    }
    if (!accepted) break;
    std::swap(x, trial);
    for (auto v : movers) trial[v] = x[v];
    rep.iterations = it + 1;
    const double decrease = (e - e_new) / std::max(e, 1e-300);
    e = e_new;
    eta = std::min(1.0, eta * 1.5);
    if (decrease < p.tolerance) break;
  }
  rep.energy_after = energy(x, &rep.terms_after);
  for (auto v : movers) rep.max_displacement = std::max(rep.max_displacement, (x[v] - x0[v]).norm());
  m.vertices = std::move(x);
  return rep;
}

}  // namespace lithoscan::mesh
