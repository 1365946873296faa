// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/mesh.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>
#include <numeric>
#include <optional>
#include <unordered_map>

#include <Eigen/Geometry>

#include "lithoscan/core/parallel.hpp"

namespace lithoscan::processing::mesh {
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

// The edges around vertex v, each neighbour once with the number of faces on that edge and how they walk it.
struct EdgeAround {
  std::uint32_t w;
  std::uint32_t faces;
  std::int32_t dir_sum;
};
// `faces`: every face of v. A vertex has a handful of neighbours: they are merged by a linear search and
// then put in order of w by insertion (the order makes sums over them, as in eq. 7, reproducible).
void edges_around(std::span<const Face> mesh_faces, std::span<const std::uint32_t> faces, std::uint32_t v, std::vector<EdgeAround>& out) {
  out.clear();
  auto add = [&](std::uint32_t w, std::int32_t dir) {
    for (auto& e : out) {
      if (e.w == w) {
        ++e.faces;
        e.dir_sum += dir;
        return;
      }
    }
    out.push_back({w, 1, dir});
  };
  for (auto f : faces) {
    const auto& t = mesh_faces[f];
    const int i = t[0] == v ? 0 : t[1] == v ? 1 : 2;
    add(t[static_cast<std::size_t>((i + 1) % 3)], 1);
    add(t[static_cast<std::size_t>((i + 2) % 3)], -1);
  }
  for (std::size_t k = 1; k < out.size(); ++k) {
    const EdgeAround e = out[k];
    std::size_t j = k;
    for (; j > 0 && out[j - 1].w > e.w; --j) out[j] = out[j - 1];
    out[j] = e;
  }
}
void edges_around(std::span<const Face> mesh_faces, const VertexFaces& vf, std::uint32_t v, std::vector<EdgeAround>& out) {
  edges_around(mesh_faces, vf.of(v), v, out);
}
void edges_around(const TriangleMesh& m, std::span<const std::uint32_t> faces, std::uint32_t v, std::vector<EdgeAround>& out) {
  edges_around(std::span<const Face>(m.faces), faces, v, out);
}
void edges_around(const TriangleMesh& m, const VertexFaces& vf, std::uint32_t v, std::vector<EdgeAround>& out) {
  edges_around(std::span<const Face>(m.faces), vf.of(v), v, out);
}

// Counts the edges from v to its neighbours w > v into c (so each edge once over all vertices) and calls
// on_boundary(w, dir_sum) for those of one face. Returns whether any edge of v has other than two faces.
// (Inlined: as a call it made the Topology pass 5 % slower in bench_confocal's BM_Topology.)
template <class OnBoundary>
__attribute__((always_inline)) inline bool tally_edges(std::span<const Face> faces, const VertexFaces& vf, std::uint32_t v,
                                                       std::vector<EdgeAround>& around, EdgeCounts& c, OnBoundary&& on_boundary) {
  edges_around(faces, vf, v, around);
  bool open = false;
  for (const auto& e : around) {
    if (e.faces != 2) open = true;
    if (e.w <= v) continue;
    ++c.edges;
    if (e.faces == 1) {
      ++c.boundary;
      on_boundary(e.w, e.dir_sum);
    }
    if (e.faces > 2) ++c.non_manifold;
    if (e.faces == 2 && e.dir_sum != 0) ++c.inconsistent;
  }
  return open;
}

void add(EdgeCounts& total, const EdgeCounts& c) {
  total.edges += c.edges;
  total.boundary += c.boundary;
  total.non_manifold += c.non_manifold;
  total.inconsistent += c.inconsistent;
}

// The fans of faces around a vertex v: its faces (local indices into `fs`, v's faces) joined through
// their edges (v, w) where join(w, n) says so, n being how many of v's faces hold w. Reused from vertex
// to vertex (the scratch arrays stay allocated).
struct Fans {
  std::vector<std::pair<std::uint32_t, std::uint32_t>> ends;  // (other vertex, local face)
  std::vector<std::uint32_t> parent;

  std::uint32_t find(std::uint32_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  template <class Join>
  void build(std::span<const Face> faces, std::span<const std::uint32_t> fs, std::uint32_t v, Join&& join) {
    ends.clear();
    for (std::uint32_t k = 0; k < fs.size(); ++k) {
      for (auto w : faces[fs[k]]) {
        if (w != v) ends.emplace_back(w, k);
      }
    }
    std::sort(ends.begin(), ends.end());
    parent.resize(fs.size());
    std::iota(parent.begin(), parent.end(), 0u);
    for (std::size_t j = 0; j < ends.size();) {
      std::size_t e = j + 1;
      while (e < ends.size() && ends[e].first == ends[j].first) ++e;
      if (join(ends[j].first, e - j)) {
        for (std::size_t k = j + 1; k < e; ++k) parent[find(ends[k].second)] = find(ends[j].second);
      }
      j = e;
    }
  }
};

}  // namespace

double triangle_area(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) noexcept {
  return 0.5 * (b - a).cross(c - a).norm();
}

double circumradius(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c) noexcept {
  const double la = (b - c).norm(), lb = (c - a).norm(), lc = (a - b).norm();
  const double area2 = (b - a).cross(c - a).norm();  // twice the area
  if (area2 <= 0.0) return std::numeric_limits<double>::infinity();
  return la * lb * lc / (2.0 * area2);
}

VertexFaces::VertexFaces(const TriangleMesh& m) : VertexFaces(m.vertices.size(), m.faces) {}

VertexFaces::VertexFaces(std::size_t vertex_count, std::span<const Face> mesh_faces) {
  // The faces are split into a few contiguous parts, each counted and filled on its own thread; part p's
  // faces of a vertex go after those of parts before it, so each list is in face order as a serial pass
  // would leave it.
  const std::size_t nv = vertex_count, nf = mesh_faces.size();
  const std::size_t parts = nf < 200000 ? 1 : std::max<std::size_t>(1, default_worker_count());
  const std::size_t step = (nf + parts - 1) / parts;
  std::vector<std::vector<std::uint32_t>> cursor(parts, std::vector<std::uint32_t>(nv, 0));
  parallel_for(0, parts, [&](std::size_t p) {
    for (std::size_t i = p * step; i < std::min(nf, (p + 1) * step); ++i) {
      for (auto v : mesh_faces[i]) ++cursor[p][v];
    }
  });
  offsets.assign(nv + 1, 0);
  std::uint32_t pos = 0;
  for (std::size_t v = 0; v < nv; ++v) {
    offsets[v] = pos;
    for (auto& c : cursor) {
      const auto n = c[v];
      c[v] = pos;
      pos += n;
    }
  }
  offsets[nv] = pos;
  faces.resize(pos);
  parallel_for(0, parts, [&](std::size_t p) {
    for (std::size_t i = p * step; i < std::min(nf, (p + 1) * step); ++i) {
      for (auto v : mesh_faces[i]) faces[cursor[p][v]++] = static_cast<std::uint32_t>(i);
    }
  });
}

EdgeCounts count_edges(const TriangleMesh& m, const VertexFaces& vf) { return count_edges(m.faces, vf); }

EdgeCounts count_edges(std::span<const Face> faces, const VertexFaces& vf) {
  const std::size_t n = vf.offsets.empty() ? 0 : vf.offsets.size() - 1;
  std::vector<EdgeCounts> partial(block_count(n));
  for_blocks(n, [&](std::size_t lo, std::size_t hi, std::size_t b) {
    std::vector<EdgeAround> around;
    EdgeCounts c;  // on the stack: partial[b] and partial[b + 1] share a cache line
    for (std::size_t v = lo; v < hi; ++v) tally_edges(faces, vf, static_cast<std::uint32_t>(v), around, c, [](std::uint32_t, std::int32_t) {});
    partial[b] = c;
  });
  EdgeCounts total;
  for (const auto& c : partial) add(total, c);
  return total;
}

Topology::Topology(const TriangleMesh& m) : Topology(m.vertices.size(), m.faces) {}

Topology::Topology(std::size_t vertex_count, std::span<const Face> faces) : vf(vertex_count, faces) {
  const std::size_t n = vertex_count;
  on_boundary.assign(n, 0);
  const std::size_t nb = block_count(n);
  std::vector<EdgeCounts> partial(nb);
  std::vector<std::vector<std::array<std::uint32_t, 2>>> edges(nb);
  for_blocks(n, [&](std::size_t lo, std::size_t hi, std::size_t b) {
    std::vector<EdgeAround> around;
    EdgeCounts c;  // on the stack: partial[b] and partial[b + 1] share a cache line
    std::vector<std::array<std::uint32_t, 2>> open_edges;
    for (std::size_t i = lo; i < hi; ++i) {
      const auto v = static_cast<std::uint32_t>(i);
      const bool open = tally_edges(faces, vf, v, around, c, [&](std::uint32_t w, std::int32_t dir_sum) {
        open_edges.push_back(dir_sum > 0 ? std::array<std::uint32_t, 2>{v, w} : std::array<std::uint32_t, 2>{w, v});
      });
      if (open) on_boundary[v] = 1;
    }
    partial[b] = c;
    edges[b] = std::move(open_edges);
  });
  for (std::size_t b = 0; b < nb; ++b) {
    add(counts, partial[b]);
    boundary_edges.insert(boundary_edges.end(), edges[b].begin(), edges[b].end());
  }
}

void Topology::release_incidence() {
  std::vector<std::uint32_t>().swap(vf.offsets);
  decltype(vf.faces)().swap(vf.faces);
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

nlohmann::json ManifoldReport::to_json() const {
  return {{"faces", faces},
          {"vertices_used", vertices_used},
          {"boundary_edges", boundary_edges},
          {"interior_edges", interior_edges},
          {"non_manifold_edges", non_manifold_edges},
          {"inconsistently_oriented_edges", inconsistent_edges},
          {"non_manifold_vertices", non_manifold_vertices},
          {"duplicate_faces", duplicate_faces},
          {"degenerate_faces", degenerate_faces},
          {"manifold", manifold()}};
}

ManifoldReport check_manifold(const TriangleMesh& m, const Topology* topology) {
  return check_manifold(m.vertices.size(), m.faces, topology);
}

ManifoldReport check_manifold(std::size_t vertex_count, std::span<const Face> all_faces, const Topology* topology) {
  ManifoldReport r;
  r.faces = all_faces.size();
  auto repeated = [](const Face& t) { return t[0] == t[1] || t[1] == t[2] || t[0] == t[2]; };
  r.degenerate_faces = static_cast<std::uint64_t>(std::count_if(all_faces.begin(), all_faces.end(), repeated));
  // Faces with a repeated vertex are no part of any edge or fan: the figures are those of the others.
  std::vector<Face> kept;
  std::span<const Face> faces = all_faces;
  if (r.degenerate_faces > 0) {
    kept.reserve(all_faces.size() - r.degenerate_faces);
    for (const auto& t : all_faces) {
      if (!repeated(t)) kept.push_back(t);
    }
    faces = kept;
    topology = nullptr;
  }
  std::optional<Topology> own;
  if (!topology) topology = &own.emplace(vertex_count, faces);
  const EdgeCounts& c = topology->counts;
  r.boundary_edges = c.boundary;
  r.non_manifold_edges = c.non_manifold;
  r.interior_edges = c.edges - c.boundary - c.non_manifold;
  r.inconsistent_edges = c.inconsistent;
  std::vector<Face> sorted(faces.begin(), faces.end());
  for (auto& t : sorted) std::sort(t.begin(), t.end());
  std::sort(sorted.begin(), sorted.end());
  for (std::size_t i = 1; i < sorted.size(); ++i) r.duplicate_faces += sorted[i] == sorted[i - 1] ? 1 : 0;
  // Fans around each vertex: its faces, joined through the edges (v, w) that have exactly two faces (the
  // faces around a manifold vertex form one path or cycle).
  const VertexFaces& vf = topology->vf;
  struct Acc {
    std::uint64_t used = 0, pinched = 0;
  };
  std::vector<Acc> partial(block_count(vertex_count));
  for_blocks(vertex_count, [&](std::size_t lo, std::size_t hi, std::size_t b) {
    Acc a;
    Fans fan;
    for (std::size_t i = lo; i < hi; ++i) {
      const auto v = static_cast<std::uint32_t>(i);
      const auto fs = vf.of(v);
      if (fs.empty()) continue;
      ++a.used;
      if (fs.size() < 2) continue;
      fan.build(faces, fs, v, [](std::uint32_t, std::size_t n) { return n == 2; });
      std::size_t fans = 0;
      for (std::uint32_t k = 0; k < fs.size(); ++k) fans += fan.find(k) == k ? 1 : 0;
      if (fans > 1) ++a.pinched;
    }
    partial[b] = a;
  });
  for (const auto& a : partial) {
    r.vertices_used += a.used;
    r.non_manifold_vertices += a.pinched;
  }
  return r;
}

FaceComponents face_components(std::span<const Face> faces, const VertexFaces& vf) {
  FaceComponents out;
  out.of_face.assign(faces.size(), kNone);
  std::vector<std::uint32_t> stack;
  for (std::size_t seed = 0; seed < faces.size(); ++seed) {
    if (out.of_face[seed] != kNone) continue;
    const auto c = static_cast<std::uint32_t>(out.count++);
    out.of_face[seed] = c;
    stack.assign(1, static_cast<std::uint32_t>(seed));
    while (!stack.empty()) {
      const auto f = stack.back();
      stack.pop_back();
      const auto& t = faces[f];
      for (std::size_t k = 0; k < 3; ++k) {
        const auto a = t[k], b = t[(k + 1) % 3];
        for (const auto g : vf.of(a)) {  // the faces on edge (a, b), in face order
          const auto& u = faces[g];
          if (out.of_face[g] == kNone && (u[0] == b || u[1] == b || u[2] == b)) {
            out.of_face[g] = c;
            stack.push_back(g);
          }
        }
      }
    }
  }
  return out;
}

std::vector<std::uint32_t> split_fans(std::size_t vertex_count, std::vector<Face>& faces, std::span<const std::uint32_t> candidates,
                                      std::span<const std::uint64_t> seams) {
  std::vector<std::uint64_t> cut(seams.begin(), seams.end());
  std::sort(cut.begin(), cut.end());
  cut.erase(std::unique(cut.begin(), cut.end()), cut.end());
  std::vector<std::uint32_t> todo(candidates.begin(), candidates.end());
  for (auto e : cut) {
    todo.push_back(static_cast<std::uint32_t>(e >> 32));
    todo.push_back(static_cast<std::uint32_t>(e & 0xffffffffu));
  }
  std::sort(todo.begin(), todo.end());
  todo.erase(std::unique(todo.begin(), todo.end()), todo.end());
  const VertexFaces vf(vertex_count, faces);
  std::vector<std::uint32_t> copies, copy_of;
  Fans fan;
  for (const auto v : todo) {
    if (v >= vertex_count) continue;
    const auto fs = vf.of(v);
    if (fs.size() < 2) continue;
    // (A face's other corners may be copies of split vertices by now; two faces on one edge (v, w) are in
    // one fan of w, so they hold the same copy.)
    fan.build(faces, fs, v, [&](std::uint32_t w, std::size_t) { return !std::binary_search(cut.begin(), cut.end(), edge_key(v, w)); });
    // The fan of the first face keeps v; the others, in the order of their first face, get copies.
    copy_of.assign(fs.size(), kNone);
    bool first = true;
    for (std::uint32_t k = 0; k < fs.size(); ++k) {
      const auto r = fan.find(k);
      if (copy_of[r] == kNone) {
        copy_of[r] = first ? v : static_cast<std::uint32_t>(vertex_count + copies.size());
        if (!first) copies.push_back(v);
        first = false;
      }
      for (auto& x : faces[fs[k]]) {
        if (x == v) x = copy_of[r];
      }
    }
  }
  return copies;
}

Quality measure_quality(const TriangleMesh& m, const Topology* topology, QualityOptions options) {
  Quality q;
  q.vertices = m.vertices.size();
  q.faces = m.faces.size();
  if (m.faces.empty()) return q;
  std::vector<float> ratio, min_angle;  // per face, with options.distribution
  if (options.distribution) {
    ratio.resize(m.faces.size());
    min_angle.resize(m.faces.size());
  }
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
      if (options.distribution) {
        const double per = l1 + l2 + l0;
        ratio[i] = static_cast<float>(l0 > 0 && l1 > 0 && l2 > 0 && per > 0 ? 16.0 * area * area / (l1 * l2 * l0 * per) : 0.0);
      }
      if (!(area > 1e-12 * (l0 * l0 + l1 * l1 + l2 * l2)) || f[0] == f[1] || f[1] == f[2] || f[0] == f[2]) {
        ++a.degenerate;
        a.min_angle = 0.0;
        if (options.distribution) min_angle[i] = 0.0f;
        continue;
      }
      // The smallest angle is opposite the shortest edge (law of cosines).
      const double la = std::min({l0, l1, l2}), lc = std::max({l0, l1, l2});
      const double lb = std::max(std::min(l0, l1), std::min(std::max(l0, l1), l2));  // the middle one
      const double mn = std::acos(std::clamp((lb * lb + lc * lc - la * la) / (2.0 * lb * lc), -1.0, 1.0)) * 180.0 / kPi;
      if (options.distribution) min_angle[i] = static_cast<float>(mn);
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
  if (options.distribution) {
    q.distribution = true;
    double sum = 0.0;  // in face order
    for (float r : ratio) sum += static_cast<double>(r);
    q.radius_ratio_mean = sum / static_cast<double>(ratio.size());
    std::nth_element(ratio.begin(), ratio.begin() + static_cast<std::ptrdiff_t>(ratio.size() / 20), ratio.end());
    q.radius_ratio_p05 = static_cast<double>(ratio[ratio.size() / 20]);
    std::nth_element(min_angle.begin(), min_angle.begin() + static_cast<std::ptrdiff_t>(min_angle.size() / 2), min_angle.end());
    q.median_min_angle_deg = static_cast<double>(min_angle[min_angle.size() / 2]);
  }
  return q;
}

nlohmann::json Quality::to_json() const {
  auto finite = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  nlohmann::json j = {{"vertices", vertices},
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
  if (distribution) {
    j["radius_ratio_mean"] = radius_ratio_mean;
    j["radius_ratio_p05"] = radius_ratio_p05;
    j["median_min_angle_deg"] = median_min_angle_deg;
  }
  return j;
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

std::uint32_t Components::find(std::uint32_t x) {
  while (parent_[x] != x) {
    parent_[x] = parent_[parent_[x]];
    x = parent_[x];
  }
  return x;
}

void Components::add_faces(const TriangleMesh& m, std::size_t face_begin, std::size_t face_end) {
  if (parent_.size() < m.vertices.size()) {
    const auto old = parent_.size();
    parent_.resize(m.vertices.size());
    std::iota(parent_.begin() + static_cast<std::ptrdiff_t>(old), parent_.end(), static_cast<std::uint32_t>(old));
  }
  face_end = std::min(face_end, m.faces.size());
  for (std::size_t i = face_begin; i < face_end; ++i) {
    const auto& f = m.faces[i];
    const auto a = find(f[0]), b = find(f[1]);
    parent_[b] = a;
    parent_[find(f[2])] = a;
  }
}

std::size_t Components::remove_small(TriangleMesh& m, std::size_t min_faces) {
  if (min_faces <= 1 || m.faces.empty()) return 0;
  if (parent_.size() < m.vertices.size()) add_faces(m, m.faces.size(), m.faces.size());  // vertices of no face
  // Flattened once, a face's component is the root of any of its vertices.
  for (std::uint32_t v = 0; v < parent_.size(); ++v) parent_[v] = find(v);
  std::vector<std::uint32_t> faces_of_root(parent_.size(), 0);
  for (const auto& f : m.faces) ++faces_of_root[parent_[f[0]]];
  const std::size_t before = m.faces.size();
  std::erase_if(m.faces, [&](const std::array<std::uint32_t, 3>& f) { return faces_of_root[parent_[f[0]]] < min_faces; });
  const std::size_t dropped = before - m.faces.size();
  parent_.clear();  // the vertex numbering changes below
  if (dropped) remove_unreferenced_vertices(m);
  return dropped;
}

std::size_t remove_small_components(TriangleMesh& m, std::size_t min_faces) {
  if (min_faces <= 1 || m.faces.empty()) return 0;
  Components c;
  c.add_faces(m, 0, m.faces.size());
  return c.remove_small(m, min_faces);
}

std::vector<Eigen::Vector3d> vertex_normal_sums(std::span<const Eigen::Vector3d> vertices, std::span<const Face> faces,
                                                NormalWeights weights) {
  std::vector<Eigen::Vector3d> acc(vertices.size(), Eigen::Vector3d::Zero());
  for (const auto& f : faces) {
    const Eigen::Vector3d& a = vertices[f[0]];
    const Eigen::Vector3d& b = vertices[f[1]];
    const Eigen::Vector3d& c = vertices[f[2]];
    Eigen::Vector3d n = (b - a).cross(c - a);
    if (weights == NormalWeights::area) {
      acc[f[0]] += n;
      acc[f[1]] += n;
      acc[f[2]] += n;
      continue;
    }
    if (n.norm() < 1e-300) continue;
    n.normalize();
    const std::array<const Eigen::Vector3d*, 3> p{&a, &b, &c};
    for (std::size_t k = 0; k < 3; ++k) {
      const Eigen::Vector3d u = *p[(k + 1) % 3] - *p[k];
      const Eigen::Vector3d w = *p[(k + 2) % 3] - *p[k];
      acc[f[k]] += std::atan2(u.cross(w).norm(), u.dot(w)) * n;
    }
  }
  return acc;
}

void compute_vertex_normals(TriangleMesh& m, const VertexFaces* vf) {
  auto face_normal = [&](const std::array<std::uint32_t, 3>& f) -> Eigen::Vector3d {
    return (m.vertices[f[1]] - m.vertices[f[0]]).cross(m.vertices[f[2]] - m.vertices[f[0]]);
  };
  auto unit = [](const Eigen::Vector3d& a) {
    const double len = a.norm();
    return len > 0 ? Eigen::Vector3f((a / len).cast<float>()) : Eigen::Vector3f::Zero();
  };
  if (vf) {
    // Each face's normal is found once per corner (three cross products instead of one), which costs less
    // than the 24 bytes per vertex of fresh scratch memory and the serial scatter (paper's stack: BENCHMARKS.md).
    m.normals.resize(m.vertices.size());
    parallel_for(0, m.vertices.size(), [&](std::size_t v) {
      Eigen::Vector3d acc = Eigen::Vector3d::Zero();
      for (const auto f : vf->of(v)) acc += face_normal(m.faces[f]);
      m.normals[v] = unit(acc);
    });
    return;
  }
  const auto acc = vertex_normal_sums(m.vertices, m.faces, NormalWeights::area);
  m.normals.resize(m.vertices.size());
  parallel_for(0, m.vertices.size(), [&](std::size_t v) { m.normals[v] = unit(acc[v]); });
}

void compute_vertex_normals_in_place(TriangleMesh& m) {
  m.normals.assign(m.vertices.size(), Eigen::Vector3f::Zero());
  for (const auto& f : m.faces) {
    const Eigen::Vector3f n = (m.vertices[f[1]] - m.vertices[f[0]]).cross(m.vertices[f[2]] - m.vertices[f[0]]).cast<float>();
    m.normals[f[0]] += n;
    m.normals[f[1]] += n;
    m.normals[f[2]] += n;
  }
  parallel_for(0, m.normals.size(), [&](std::size_t v) {
    const float len = m.normals[v].norm();
    m.normals[v] = len > 0 ? Eigen::Vector3f(m.normals[v] / len) : Eigen::Vector3f::Zero();
  });
}

// ---------------------------------------------------------------------------------------------------------
// Loop subdivision of a region.

namespace {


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
    std::vector<EdgeAround> around;
    for (std::uint32_t v = 0; v < old.size(); ++v) {
      const auto fs = vf.of(v);
      if (fs.empty() || !std::all_of(fs.begin(), fs.end(), [&](std::uint32_t f) { return selected[f] != 0; })) continue;
      edges_around(m, vf, v, around);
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

// atan(a) for a in [0, 1] to 2e-8 rad, into r: the polynomial of Abramowitz and Stegun 4.4.49. For double
// and, in the AVX2 kernel below, for eight lanes of float (GCC's vector type; E is the element type, in
// which the coefficients are taken: its 2e-8 rad are below float's rounding). By reference and always
// inlined: the vector form must be compiled inside its AVX2 caller and never passed by value (which GCC
// warns changes the ABI without AVX).
template <class E, class T>
__attribute__((always_inline)) inline void atan_unit(const T& a, T& r) {
  const T z = a * a;
  r = static_cast<E>(-0.0040540580) * z + static_cast<E>(0.0218612288);
  r = r * z - static_cast<E>(0.0559098861);
  r = r * z + static_cast<E>(0.0964200441);
  r = r * z - static_cast<E>(0.1390853351);
  r = r * z + static_cast<E>(0.1994653599);
  r = r * z - static_cast<E>(0.3332985605);
  r = r * z + static_cast<E>(0.9999993329);
  r *= a;
}

// atan2(y, x) for y >= 0 (a corner angle from |u x v| and u . v), in [0, pi]. The optimiser evaluates
// three angles per face per step; glibc's exact atan2 was a third of its time.
double corner_atan2(double y, double x) {
  const double ax = std::fabs(x);
  const double mx = std::max(ax, y), mn = std::min(ax, y);
  if (mx <= 0.0) return 0.0;
  double r = 0.0;
  atan_unit<double>(mn / mx, r);
  if (y > ax) r = 0.5 * kPi - r;
  if (x < 0.0) r = kPi - r;
  return r;
}

struct EnergyScale {
  double mean_area = 1.0, mean_edge = 1.0;
};

// One pass over a face for the terms of eq. 8 and, when asked, their gradients. The parts every corner
// shares are found once: the edges e_k = q[k+1] - q[k] and their lengths, the normal n = e_0 x (q2 - q0)
// (|n| = twice the area, which is also |u x w| for the two edges at any corner, so each angle is
// atan2(|n|, u . w) with no further cross product). For corner v with the next corners a, b (the face's
// order, so (a - v) x (b - v) = n): d theta_a / d v = -((v - a) x n^) / |v - a|^2 and d theta_b / d v =
// -(n^ x (v - b)) / |v - b|^2 (the in-plane perpendiculars of the edges at v, pointing into the face),
// d theta_v / d v = -(both), as the angles sum to pi.
// Inlined into the optimiser's loops (a call into it cost a fifth more); detail::face_energy is the same.
inline detail::FaceEnergy face_energy_inline(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2,
                                             double mean_area, double mean_edge, double alpha, double beta, double gamma,
                                             std::array<Eigen::Vector3d, 3>* grad) {
  // Divisions and square roots are the cost here: each is done once (the compiler may not turn x / c into
  // x * (1 / c) by itself).
  detail::FaceEnergy out;
  const double inv_area = 1.0 / mean_area, inv_edge = 1.0 / mean_edge;
  const std::array<Eigen::Vector3d, 3> e{p1 - p0, p2 - p1, p0 - p2};
  const std::array<double, 3> len{e[0].norm(), e[1].norm(), e[2].norm()};
  out.normal = e[0].cross(-e[2]);
  const double nn = out.normal.norm();
  const double area = 0.5 * nn;
  const double da = area * inv_area - 1.0;
  out.area = da * da;
  std::array<double, 3> de{};  // l / mean - 1 per edge
  for (std::size_t k = 0; k < 3; ++k) {
    de[k] = len[k] * inv_edge - 1.0;
    out.edge += 0.5 * de[k] * de[k];
  }
  // Corner k lies between the edge to k + 1 (e_k) and the edge to k - 1 (-e_{k-1}).
  std::array<double, 3> dth{};  // theta - pi / 3 per corner
  for (std::size_t k = 0; k < 3; ++k) {
    dth[k] = corner_atan2(nn, -e[k].dot(e[(k + 2) % 3])) - kPi / 3.0;
    out.angle += dth[k] * dth[k];
  }
  if (!grad) return out;
  auto& g = *grad;
  g = {Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()};
  if (nn <= 0.0) return out;
  const Eigen::Vector3d nh = out.normal * (1.0 / nn);
  const double ca = alpha * da * inv_area;
  std::array<double, 3> inv_len{};
  for (std::size_t k = 0; k < 3; ++k) inv_len[k] = len[k] > 0 ? 1.0 / len[k] : 0.0;
  for (std::size_t k = 0; k < 3; ++k) {
    const std::size_t ka = (k + 1) % 3, kb = (k + 2) % 3;
    Eigen::Vector3d& gk = g[k];
    gk = ca * nh.cross(e[ka]);  // b - a
    // |a - v| = len[k], |v - b| = len[kb]; a zero length has inv_len 0 and adds nothing.
    const Eigen::Vector3d va = -e[k], vb = e[kb];  // v - a, v - b
    gk += (beta * de[k] * inv_edge * inv_len[k]) * va + (beta * de[kb] * inv_edge * inv_len[kb]) * vb;
    const Eigen::Vector3d d_a = -(inv_len[k] * inv_len[k]) * va.cross(nh);
    const Eigen::Vector3d d_b = -(inv_len[kb] * inv_len[kb]) * nh.cross(vb);
    gk += gamma * 2.0 * ((dth[ka] - dth[k]) * d_a + (dth[kb] - dth[k]) * d_b);
  }
  return out;
}

}  // namespace

// Eight faces at once, in single precision, with AVX2 where the processor has it (one lane per face):
// the optimiser's kernel. The corners stay in double; each edge is their difference in double, rounded to
// float once, so a face far from the origin loses nothing (a coordinate of 750 um in float keeps only
// 6e-5 um, a ten-thousandth of an edge). From there the same operations as face_energy_inline, in
// float: the terms, the normal and the gradients agree with it to about 1e-6 of their scale (the tests
// compare them); the gradients were stored in float already. Eight lanes of float in place of four of
// double halve the divisions and square roots per face, which were most of the kernel's time: on the
// surface-rich phantom the optimisation took 10-11 s in place of 12 (issue 23, docs/benchmarks-log.md).
// at[lane][k]: corner k's x, y, z (the kernel reads them straight into its vectors: a copy into an array
// of lanes, read back as vectors, stalled on store forwarding, which took 14-41 % of an earlier kernel's
// samples). out rows: area, edge, angle terms, the normal (3), then the gradient of corner k, coordinate
// d, at 6 + 3 * k + d.
struct Faces8 {
  const double* at[8][3];
  alignas(32) float out[15][8];
};

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define LITHOSCAN_FACES8_AVX2 1
// (GCC warns that 32-byte vector arguments pass differently without AVX; these helpers are inlined into
// the AVX2 kernel only.)
using v8f = float __attribute__((vector_size(32)));
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
#define LITHOSCAN_AVX2 __attribute__((target("avx2"), always_inline)) inline
LITHOSCAN_AVX2 v8f vsqrt8(v8f v) { return __builtin_ia32_sqrtps256(v); }
LITHOSCAN_AVX2 v8f vmax8(v8f a, v8f b) { return a > b ? a : b; }
LITHOSCAN_AVX2 v8f vmin8(v8f a, v8f b) { return a < b ? a : b; }
LITHOSCAN_AVX2 void vcross8(const v8f* u, const v8f* w, v8f* out) {
  out[0] = u[1] * w[2] - u[2] * w[1];
  out[1] = u[2] * w[0] - u[0] * w[2];
  out[2] = u[0] * w[1] - u[1] * w[0];
}
#undef LITHOSCAN_AVX2

__attribute__((target("avx2"))) void face_energy8_avx2(Faces8& f, double mean_area, double mean_edge, double alpha, double beta,
                                                       double gamma, bool want_grad) {
  constexpr float kPif = static_cast<float>(kPi);
  const v8f zero = {0, 0, 0, 0, 0, 0, 0, 0}, one = zero + 1.0f;
#define STORE(r, v) (*reinterpret_cast<v8f*>(f.out[r]) = (v))
  const v8f inv_area = one * static_cast<float>(1.0 / mean_area), inv_edge = one * static_cast<float>(1.0 / mean_edge);
  const float falpha = static_cast<float>(alpha), fbeta = static_cast<float>(beta), fgamma = static_cast<float>(gamma);
  v8f e[3][3];
  for (int k = 0; k < 3; ++k) {
    const int k1 = (k + 1) % 3;
    for (int d = 0; d < 3; ++d) {
#define EDGE(l) static_cast<float>(f.at[l][k1][d] - f.at[l][k][d])
      e[k][d] = v8f{EDGE(0), EDGE(1), EDGE(2), EDGE(3), EDGE(4), EDGE(5), EDGE(6), EDGE(7)};
#undef EDGE
    }
  }
  v8f len[3];
  for (int k = 0; k < 3; ++k) len[k] = vsqrt8(e[k][0] * e[k][0] + e[k][1] * e[k][1] + e[k][2] * e[k][2]);
  // n = e0 x (-e2)
  const v8f nx = -(e[0][1] * e[2][2] - e[0][2] * e[2][1]);
  const v8f ny = -(e[0][2] * e[2][0] - e[0][0] * e[2][2]);
  const v8f nz = -(e[0][0] * e[2][1] - e[0][1] * e[2][0]);
  const v8f nn = vsqrt8(nx * nx + ny * ny + nz * nz);
  const v8f area = 0.5f * nn;
  const v8f da = area * inv_area - 1.0f;
  v8f de[3], edge = zero;
  for (int k = 0; k < 3; ++k) {
    de[k] = len[k] * inv_edge - 1.0f;
    edge += 0.5f * de[k] * de[k];
  }
  v8f dth[3], angle = zero;
  for (int k = 0; k < 3; ++k) {
    const int kb = (k + 2) % 3;
    const v8f x = -(e[k][0] * e[kb][0] + e[k][1] * e[kb][1] + e[k][2] * e[kb][2]);
    const v8f ax = x < 0 ? -x : x;
    const v8f mx = vmax8(ax, nn), mn = vmin8(ax, nn);
    const v8f a = mx > 0 ? mn / (mx > 0 ? mx : one) : zero;
    v8f r;
    atan_unit<float>(a, r);
    r = nn > ax ? 0.5f * kPif - r : r;
    r = x < 0 ? kPif - r : r;
    r = mx > 0 ? r : zero;
    dth[k] = r - kPif / 3.0f;
    angle += dth[k] * dth[k];
  }
  STORE(0, da * da);
  STORE(1, edge);
  STORE(2, angle);
  STORE(3, nx);
  STORE(4, ny);
  STORE(5, nz);
  if (!want_grad) return;
  const auto valid = nn > 0;
  const v8f inv_nn = one / (valid ? nn : one);
  const v8f h[3] = {nx * inv_nn, ny * inv_nn, nz * inv_nn};
  const v8f ca = falpha * da * inv_area;
  v8f inv_len[3];
  for (int k = 0; k < 3; ++k) inv_len[k] = len[k] > 0 ? one / (len[k] > 0 ? len[k] : one) : zero;
  for (int k = 0; k < 3; ++k) {
    const int ka = (k + 1) % 3, kb = (k + 2) % 3;
    v8f g[3], c[3], va[3], vb[3], xa[3], xb[3];
    vcross8(h, e[ka], c);
    for (int d = 0; d < 3; ++d) {
      va[d] = -e[k][d];
      vb[d] = e[kb][d];
    }
    vcross8(va, h, xa);
    vcross8(h, vb, xb);
    const v8f wa = fbeta * de[k] * inv_edge * inv_len[k], wb = fbeta * de[kb] * inv_edge * inv_len[kb];
    const v8f sa = -(inv_len[k] * inv_len[k]), sb = -(inv_len[kb] * inv_len[kb]);
    const v8f ta = fgamma * 2.0f * (dth[ka] - dth[k]), tb = fgamma * 2.0f * (dth[kb] - dth[k]);
    for (int d = 0; d < 3; ++d) {
      g[d] = ca * c[d];
      g[d] += wa * va[d] + wb * vb[d];
      g[d] += ta * (sa * xa[d]) + tb * (sb * xb[d]);
      STORE(6 + 3 * k + d, valid ? g[d] : zero);
    }
  }
#undef STORE
}
#pragma GCC diagnostic pop
#endif

bool faces8_available() {
#ifdef LITHOSCAN_FACES8_AVX2
  static const bool yes = __builtin_cpu_supports("avx2");
  return yes;
#else
  return false;
#endif
}

// Eight faces through the AVX2 kernel, or one by one through face_energy_inline without it (rounded to
// float like the kernel's).
void face_energy8(Faces8& f, double mean_area, double mean_edge, double alpha, double beta, double gamma, bool want_grad) {
#ifdef LITHOSCAN_FACES8_AVX2
  if (faces8_available()) {
    face_energy8_avx2(f, mean_area, mean_edge, alpha, beta, gamma, want_grad);
    return;
  }
#endif
  for (int l = 0; l < 8; ++l) {
    using Corner = Eigen::Map<const Eigen::Vector3d>;
    const Eigen::Vector3d p0 = Corner(f.at[l][0]), p1 = Corner(f.at[l][1]), p2 = Corner(f.at[l][2]);
    std::array<Eigen::Vector3d, 3> g;
    const auto fe = face_energy_inline(p0, p1, p2, mean_area, mean_edge, alpha, beta, gamma, want_grad ? &g : nullptr);
    f.out[0][l] = static_cast<float>(fe.area);
    f.out[1][l] = static_cast<float>(fe.edge);
    f.out[2][l] = static_cast<float>(fe.angle);
    for (int d = 0; d < 3; ++d) f.out[3 + d][l] = static_cast<float>(fe.normal[d]);
    if (want_grad) {
      for (int k = 0; k < 3; ++k)
        for (int d = 0; d < 3; ++d) f.out[6 + 3 * k + d][l] = static_cast<float>(g[static_cast<std::size_t>(k)][d]);
    }
  }
}

namespace detail {
FaceEnergy face_energy(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2, double mean_area,
                       double mean_edge, double alpha, double beta, double gamma, std::array<Eigen::Vector3d, 3>* grad) {
  return face_energy_inline(p0, p1, p2, mean_area, mean_edge, alpha, beta, gamma, grad);
}
bool faces8_vectorised() { return faces8_available(); }
std::array<FaceEnergy, 8> face_energy8(const std::array<std::array<Eigen::Vector3d, 3>, 8>& faces, double mean_area, double mean_edge,
                                       double alpha, double beta, double gamma, std::array<std::array<Eigen::Vector3d, 3>, 8>* grad) {
  Faces8 f;
  for (std::size_t l = 0; l < 8; ++l)
    for (std::size_t k = 0; k < 3; ++k) f.at[l][k] = faces[l][k].data();
  mesh::face_energy8(f, mean_area, mean_edge, alpha, beta, gamma, grad != nullptr);
  std::array<FaceEnergy, 8> out;
  auto at = [&](std::size_t r, std::size_t l) { return static_cast<double>(f.out[r][l]); };
  for (std::size_t l = 0; l < 8; ++l) {
    out[l].area = at(0, l);
    out[l].edge = at(1, l);
    out[l].angle = at(2, l);
    out[l].normal = Eigen::Vector3d(at(3, l), at(4, l), at(5, l));
    if (grad) {
      for (std::size_t k = 0; k < 3; ++k) (*grad)[l][k] = Eigen::Vector3d(at(6 + 3 * k, l), at(7 + 3 * k, l), at(8 + 3 * k, l));
    }
  }
  return out;
}
}  // namespace detail

std::string_view optimize_scope_name(OptimizeScope s) noexcept {
  return s == OptimizeScope::bad ? "bad" : s == OptimizeScope::bad_ring ? "bad-ring" : "all";
}

nlohmann::json OptimizeParams::to_json() const {
  return {{"alpha", alpha}, {"beta", beta}, {"gamma", gamma}, {"delta", delta}, {"tangential_eps", tangential_eps},
          {"max_iterations", max_iterations}, {"tolerance", tolerance}, {"scope", optimize_scope_name(scope)},
          {"bad_angle_deg", bad_angle_deg}};
}

nlohmann::json OptimizeReport::to_json() const {
  return {{"iterations", iterations},
          {"energy_before", energy_before},
          {"energy_after", energy_after},
          {"terms_before", {{"area", terms_before[0]}, {"edge", terms_before[1]}, {"angle", terms_before[2]}, {"shape", terms_before[3]}}},
          {"terms_after", {{"area", terms_after[0]}, {"edge", terms_after[1]}, {"angle", terms_after[2]}, {"shape", terms_after[3]}}},
          {"moving_vertices", moving_vertices},
          {"max_displacement", max_displacement},
          {"face_passes", face_passes},
          {"rejected_steps", rejected_steps},
          {"faces_evaluated", faces_evaluated}};
}

namespace {

// The part of a mesh that one descent changes: the vertices that move (global ids), the faces whose energy
// can change (global ids), per mover its faces as (local face index * 3 + corner), and per active face the
// local mover index of each corner (kNone: the vertex stays). Built by optimize_energy for a whole mesh and
// by StreamingOptimizer for a slab whose vertices have all their faces.
struct Region {
  std::vector<std::uint32_t> movers;
  std::vector<std::uint32_t> active;
  std::vector<std::uint32_t> offsets;       // movers.size() + 1
  std::vector<std::uint32_t> corners;       // local face * 3 + corner
  std::vector<std::array<std::uint32_t, 3>> local;  // per active face
};

// An array that resize() leaves uninitialised (UninitialisedAllocator, mesh.hpp): for arrays that each
// pass overwrites. Value-initialised std::arrays are zeroed first: for gp3's whole-mesh optimisation on
// the 20x stack (1.16 M faces, 170 MB of gradients) the stage took 0.79-0.86 s with the zeroing and
// 0.70-0.74 s without (BENCHMARKS.md).
template <class T>
using Overwritten = std::vector<T, UninitialisedAllocator<T>>;

// The working arrays of one descent. A streamed optimisation keeps them from block to block: allocating
// them anew for each block cost a tenth to a fifth of its time, mostly in page faults of fresh memory, on
// 753 x 753 x 100 (BENCHMARKS.md).
struct DescendBuffers {
  std::vector<Eigen::Vector3d> x0, n0, face_n0, x, trial, step;
  std::vector<std::uint32_t> still, slot;
  Overwritten<std::array<std::uint32_t, 3>> node;
  // Per active face, the gradient for its three corners, stored in float: summed per mover in double,
  // the rounding of each term (6e-8 of it) is far below what moves a vertex, and the two arrays were the
  // largest working memory of a streamed run (144 bytes a face in double: 0.30 GB for the 2.1 M active
  // faces of the densest block of the surface-rich phantom, issue 23, docs/benchmarks-log.md).
  Overwritten<std::array<Eigen::Vector3f, 3>> grad_x, grad_trial;
  std::vector<double> cap;
};

// parallel_for, or a plain loop for small regions (a slab of a streamed mesh).
template <class Fn>
void region_for(std::size_t n, Fn&& fn) {
  if (n < 4096) {
    for (std::size_t i = 0; i < n; ++i) fn(i);
  } else {
    parallel_for(0, n, fn);
  }
}

// Fills region.active, offsets, corners and local from region.movers; `faces_of(v)` lists the faces of a
// mover (complete, all within [face_lo, face_hi)), `mover_index` maps a global vertex to its local mover
// index or kNone.
template <class Index, class FacesOf>
void link_region(const TriangleMesh& m, Region& r, const Index& mover_index, FacesOf&& faces_of, std::size_t face_lo,
                 std::size_t face_hi, std::vector<std::uint32_t>& face_local) {
  face_local.assign(face_hi - face_lo, kNone);
  r.offsets.assign(r.movers.size() + 1, 0);
  r.corners.clear();
  r.active.clear();
  for (std::uint32_t i = 0; i < r.movers.size(); ++i) {
    const auto v = r.movers[i];
    for (auto f : faces_of(v)) {
      auto& local = face_local[f - face_lo];
      if (local == kNone) {
        local = static_cast<std::uint32_t>(r.active.size());
        r.active.push_back(f);
      }
      const auto& t = m.faces[f];
      const std::uint32_t k = t[0] == v ? 0 : t[1] == v ? 1 : 2;
      r.corners.push_back(local * 3 + k);
    }
    r.offsets[i + 1] = static_cast<std::uint32_t>(r.corners.size());
  }
  r.local.resize(r.active.size());
  region_for(r.active.size(), [&](std::size_t j) {
    const auto& t = m.faces[r.active[j]];
    for (std::size_t k = 0; k < 3; ++k) r.local[j][k] = mover_index[t[k]];
  });
}

// Preconditioned gradient descent of eq. 8 over a region (see optimize_energy in mesh.hpp); moves the
// movers of `m` in place.
OptimizeReport descend(TriangleMesh& m, const Region& r, const OptimizeParams& p, const EnergyScale& s, DescendBuffers& buf) {
  OptimizeReport rep;
  rep.moving_vertices = r.movers.size();
  if (r.movers.empty()) return rep;
  const std::size_t nm = r.movers.size(), na = r.active.size();
  // Reference normals: area-weighted over a mover's faces (smooth, so a sliver's own unreliable normal does
  // not matter) and, per face, the sum over its moving corners, against which a face counts as flipped.
  // In the same pass, the cap: a vertex moves at most a quarter of its mean edge length per iteration.
  auto& x0 = buf.x0;
  auto& n0 = buf.n0;
  auto& cap = buf.cap;
  x0.resize(nm);
  n0.resize(nm);
  cap.resize(nm);
  region_for(nm, [&](std::size_t i) {
    const Eigen::Vector3d& v = m.vertices[r.movers[i]];
    x0[i] = v;
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    double len = 0;
    for (std::uint32_t c = r.offsets[i]; c < r.offsets[i + 1]; ++c) {
      const auto& u = m.faces[r.active[r.corners[c] / 3]];
      const std::size_t k = r.corners[c] % 3;
      n += (m.vertices[u[1]] - m.vertices[u[0]]).cross(m.vertices[u[2]] - m.vertices[u[0]]);
      len += (m.vertices[u[(k + 1) % 3]] - v).norm() + (m.vertices[u[(k + 2) % 3]] - v).norm();
    }
    n0[i] = n.normalized();
    const std::size_t edges = 2 * std::size_t{r.offsets[i + 1] - r.offsets[i]};
    cap[i] = 0.25 * (edges ? len / static_cast<double>(edges) : s.mean_edge);
  });
  auto& face_n0 = buf.face_n0;
  face_n0.resize(na);
  region_for(na, [&](std::size_t j) {
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    for (auto l : r.local[j]) {
      if (l != kNone) n += n0[l];
    }
    face_n0[j] = n;
  });
  const double l2 = s.mean_edge * s.mean_edge;
  // The positions the descent reads are nodes of one compact array: the movers first, then the other
  // vertices of the active faces (which stay); each corner of an active face is a node index, so reading
  // a corner is one load.
  // The still vertices are numbered in the order the faces first name them, through a map over their
  // range of ids (a sorted list and a binary search per corner took longer).
  auto& still = buf.still;
  auto& node = buf.node;
  still.clear();
  node.resize(na);
  std::uint32_t vmin = std::numeric_limits<std::uint32_t>::max(), vmax = 0;
  for (std::size_t j = 0; j < na; ++j) {
    for (std::size_t k = 0; k < 3; ++k) {
      if (r.local[j][k] != kNone) continue;
      vmin = std::min(vmin, m.faces[r.active[j]][k]);
      vmax = std::max(vmax, m.faces[r.active[j]][k]);
    }
  }
  auto& slot = buf.slot;
  if (vmin <= vmax) slot.assign(std::size_t{vmax - vmin} + 1, kNone);
  for (std::size_t j = 0; j < na; ++j) {
    for (std::size_t k = 0; k < 3; ++k) {
      const auto l = r.local[j][k];
      if (l != kNone) {
        node[j][k] = l;
        continue;
      }
      const auto v = m.faces[r.active[j]][k];
      auto& sl = slot[v - vmin];
      if (sl == kNone) {
        sl = static_cast<std::uint32_t>(still.size());
        still.push_back(v);
      }
      node[j][k] = static_cast<std::uint32_t>(nm + sl);
    }
  }
  // Position of corner k of active face j in the configuration `at` (nodes).
  auto corner = [&](const std::vector<Eigen::Vector3d>& at, std::size_t j, std::size_t k) -> const Eigen::Vector3d& {
    return at[node[j][k]];
  };
  // Energy of a configuration (weighted total and the four unweighted means) and, with `grad`, each active
  // face's gradient for its three corners, in the same pass. A face turned against its reference normal
  // adds kFlipPenalty to the angle term, so the descent unfolds such faces and never folds new ones.
  constexpr double kFlipPenalty = 10.0;
  using FaceGrad = std::array<Eigen::Vector3f, 3>;
  auto evaluate = [&](const std::vector<Eigen::Vector3d>& at, Overwritten<FaceGrad>* grad, std::array<double, 4>* terms) {
    ++rep.face_passes;
    rep.faces_evaluated += na;
    std::array<double, 4> sum{0, 0, 0, 0};
    auto faces_part = [&](std::size_t lo, std::size_t hi) {
      std::array<double, 3> acc{0, 0, 0};
      std::size_t j = lo;
      if (faces8_available()) {
        Faces8 f8;
        for (; j + 8 <= hi; j += 8) {
          for (std::size_t l = 0; l < 8; ++l)
            for (std::size_t k = 0; k < 3; ++k) f8.at[l][k] = corner(at, j + l, k).data();
          face_energy8(f8, s.mean_area, s.mean_edge, p.alpha, p.beta, p.gamma, grad != nullptr);
          for (std::size_t l = 0; l < 8; ++l) {
            acc[0] += static_cast<double>(f8.out[0][l]);
            acc[1] += static_cast<double>(f8.out[1][l]);
            const Eigen::Vector3d n = Eigen::Vector3f(f8.out[3][l], f8.out[4][l], f8.out[5][l]).cast<double>();
            acc[2] += static_cast<double>(f8.out[2][l]) + (n.dot(face_n0[j + l]) <= 0.0 ? kFlipPenalty : 0.0);
            if (grad) {
              auto& g = (*grad)[j + l];
              for (std::size_t k = 0; k < 3; ++k) g[k] = Eigen::Vector3f(f8.out[6 + 3 * k][l], f8.out[7 + 3 * k][l], f8.out[8 + 3 * k][l]);
            }
          }
        }
      }
      for (; j < hi; ++j) {
        std::array<Eigen::Vector3d, 3> g;
        const auto fe = face_energy_inline(corner(at, j, 0), corner(at, j, 1), corner(at, j, 2), s.mean_area, s.mean_edge,
                                            p.alpha, p.beta, p.gamma, grad ? &g : nullptr);
        if (grad) {
          for (std::size_t k = 0; k < 3; ++k) (*grad)[j][k] = g[k].cast<float>();
        }
        acc[0] += fe.area;
        acc[1] += fe.edge;
        acc[2] += fe.angle + (fe.normal.dot(face_n0[j]) <= 0.0 ? kFlipPenalty : 0.0);
      }
      return acc;
    };
    auto shape_part = [&](std::size_t lo, std::size_t hi) {
      double acc = 0;
      for (std::size_t i = lo; i < hi; ++i) {
        const Eigen::Vector3d d = at[i] - x0[i];
        acc += (std::pow(d.dot(n0[i]), 2) + p.tangential_eps * d.squaredNorm()) / l2;
      }
      return acc;
    };
    if (na + nm < 8192) {
      const auto f = faces_part(0, na);
      sum = {f[0], f[1], f[2], shape_part(0, nm)};
    } else {
      std::vector<std::array<double, 3>> part(block_count(na), {0, 0, 0});
      for_blocks(na, [&](std::size_t lo, std::size_t hi, std::size_t b) { part[b] = faces_part(lo, hi); });
      std::vector<double> shape(block_count(nm), 0.0);
      for_blocks(nm, [&](std::size_t lo, std::size_t hi, std::size_t b) { shape[b] = shape_part(lo, hi); });
      for (const auto& a : part) {
        for (std::size_t k = 0; k < 3; ++k) sum[k] += a[k];
      }
      for (double v : shape) sum[3] += v;
    }
    if (terms) {
      const double nf = static_cast<double>(na);
      *terms = {sum[0] / nf, sum[1] / (1.5 * nf), sum[2] / (3.0 * nf), sum[3] / static_cast<double>(nm)};
    }
    return p.alpha * sum[0] + p.beta * sum[1] + p.gamma * sum[2] + p.delta * sum[3];
  };

  auto& x = buf.x;
  auto& step = buf.step;
  x.resize(nm + still.size());
  step.resize(nm);
  std::copy(x0.begin(), x0.end(), x.begin());
  for (std::size_t i = 0; i < still.size(); ++i) x[nm + i] = m.vertices[still[i]];
  auto& trial = buf.trial;
  trial = x;
  // The gradients at x, and at the trial point (which become those at x when the trial is accepted: one
  // pass over the faces per trial, not one for the gradient and one for the energy).
  auto& grad_x = buf.grad_x;
  auto& grad_trial = buf.grad_trial;
  grad_x.resize(na);
  grad_trial.resize(na);
  double e = evaluate(x, &grad_x, &rep.terms_before);
  rep.energy_before = e;
  rep.terms_after = rep.terms_before;
  // The step size: from 0.2 (of the preconditioned gradient), growing by half after each accepted step and
  // cut to 0.3x when a trial does not lower E. Below 0.2 the cap shrinks with it: the step is in units of
  // the mean edge, so a vertex of a speck (a closed piece around one voxel, its edges a few thousandths of
  // the mean) has a step of a million times its cap; with a fixed cap it moved its whole cap at every step
  // size tried, folded its faces, and the folds' penalty outweighed the rest of the region's gain (54 of the
  // surface-rich phantom's 101 streamed blocks had every step rejected: issue 23, docs/benchmarks-log.md).
  constexpr double kFirstEta = 0.2;
  double eta = kFirstEta;
  for (int it = 0; it < p.max_iterations; ++it) {
    // Preconditioned gradient: per mover the sum over its faces, divided by the number of faces around the
    // vertex; in units of mean edge^2.
    // A corner (local face * 3 + k) indexes the gradients as one flat array of corners: a face's three
    // gradients are three packed vectors, so corner c is element c (no division by 3 and remainder per
    // corner; the same additions in the same order, so the same sums). On the surface-rich phantom this
    // gather was the second largest share of the CPU time (issue 23, docs/benchmarks-log.md).
    static_assert(sizeof(FaceGrad) == 3 * sizeof(Eigen::Vector3f));
    const Eigen::Vector3f* const grad_corner = grad_x.empty() ? nullptr : grad_x.data()->data();
    region_for(nm, [&](std::size_t i) {
      Eigen::Vector3d g = Eigen::Vector3d::Zero();
      for (std::uint32_t c = r.offsets[i]; c < r.offsets[i + 1]; ++c) g += grad_corner[r.corners[c]].cast<double>();
      const Eigen::Vector3d d = x[i] - x0[i];
      g += p.delta * 2.0 * (d.dot(n0[i]) * n0[i] + p.tangential_eps * d) / l2;
      // Moves stay in the original tangent plane: the normal part of the shape term is a hard constraint
      // (its gradient still pulls back whatever curvature adds).
      const auto faces = std::max<std::uint32_t>(r.offsets[i + 1] - r.offsets[i], 1);
      const Eigen::Vector3d st = -l2 * g / static_cast<double>(faces);
      const Eigen::Vector3d back = -(x[i] - x0[i]).dot(n0[i]) * n0[i];
      step[i] = st - st.dot(n0[i]) * n0[i] + back;
    });
    bool accepted = false;
    double e_new = e;
    std::array<double, 4> terms_new{};
    for (int tries = 0; tries < 8 && !accepted; ++tries) {
      const double cap_scale = std::min(1.0, eta / kFirstEta);
      region_for(nm, [&](std::size_t i) {
        Eigen::Vector3d d = eta * step[i];
        const double dn = d.norm(), c = cap_scale * cap[i];
        if (dn > c) d *= c / dn;
        trial[i] = x[i] + d;
        if (!p.bounds.isEmpty()) trial[i] = trial[i].cwiseMax(p.bounds.min()).cwiseMin(p.bounds.max());
      });
      e_new = evaluate(trial, &grad_trial, &terms_new);
      if (e_new < e) {
        accepted = true;
      } else {
        eta *= 0.3;
        ++rep.rejected_steps;
      }
    }
    if (!accepted) break;
    std::swap(x, trial);
    std::swap(grad_x, grad_trial);
    rep.iterations = it + 1;
    rep.terms_after = terms_new;
    const double decrease = (e - e_new) / std::max(e, 1e-300);
    e = e_new;
    eta = std::min(1.0, eta * 1.5);
    if (decrease < p.tolerance) break;
  }
  rep.energy_after = e;
  for (std::size_t i = 0; i < nm; ++i) {
    rep.max_displacement = std::max(rep.max_displacement, (x[i] - x0[i]).norm());
    m.vertices[r.movers[i]] = x[i];
  }
  return rep;
}

// Whether a triangle's smallest angle is below the bound (cos_bad = cos(bound)). The smallest angle is
// opposite the shortest edge a, with cos = (b^2 + c^2 - a^2) / (2 b c) (law of cosines): one square root
// and no division (the streamed optimiser asks this of every face twice). An edge of length zero is bad.
bool is_bad(const TriangleMesh& m, const std::array<std::uint32_t, 3>& t, double cos_bad) {
  const auto& p0 = m.vertices[t[0]];
  const auto& p1 = m.vertices[t[1]];
  const auto& p2 = m.vertices[t[2]];
  const double s0 = (p1 - p0).squaredNorm(), s1 = (p2 - p1).squaredNorm(), s2 = (p0 - p2).squaredNorm();
  const double a2 = std::min({s0, s1, s2}), c2 = std::max({s0, s1, s2}), b2 = s0 + s1 + s2 - a2 - c2;
  if (!(a2 > 0.0)) return true;
  return b2 + c2 - a2 > 2.0 * cos_bad * std::sqrt(b2 * c2);
}

// Whether every edge from v has exactly two faces, from the faces `fs` of v: each neighbour is then named
// exactly twice over them (as a face's next or previous corner after v). The same answer as edges_around
// without building and ordering its list (sorting the names instead of counting them took longer); a
// vertex with more than 16 faces goes through edges_around. Each name is counted against four at a time
// (GCC's vector type; the unused places hold kNone, which names no vertex): one vertex in a closed fan of
// six faces takes 36 comparisons of four in place of 144 of one (the test took 3.3 % of the surface-rich
// phantom's run one by one; issue 23, docs/benchmarks-log.md).
bool inside_closed_fan(const TriangleMesh& m, std::span<const std::uint32_t> fs, std::uint32_t v) {
  constexpr std::size_t kMax = 16;
  if (fs.size() > kMax) {
    std::vector<EdgeAround> around;
    edges_around(m, fs, v, around);
    return std::all_of(around.begin(), around.end(), [](const EdgeAround& e) { return e.faces == 2; });
  }
  using v4u = std::uint32_t __attribute__((vector_size(16)));
  constexpr std::size_t kLanes = 4;
  alignas(16) std::array<std::uint32_t, 2 * kMax> w;
  w.fill(kNone);
  std::size_t n = 0;
  for (auto f : fs) {
    const auto& t = m.faces[f];
    const int i = t[0] == v ? 0 : t[1] == v ? 1 : 2;
    w[n++] = t[static_cast<std::size_t>((i + 1) % 3)];
    w[n++] = t[static_cast<std::size_t>((i + 2) % 3)];
  }
  const std::size_t chunks = (n + kLanes - 1) / kLanes;
  for (std::size_t i = 0; i < n; ++i) {
    const v4u x = v4u{} + w[i];
    v4u count{};
    for (std::size_t c = 0; c < chunks; ++c) {
      v4u y;
      std::memcpy(&y, w.data() + c * kLanes, sizeof y);
      count -= static_cast<v4u>(x == y);  // a match is all ones, -1
    }
    if (count[0] + count[1] + count[2] + count[3] != 2) return false;
  }
  return true;
}

void add_up(OptimizeReport& total, const OptimizeReport& part) {
  const double w0 = static_cast<double>(total.moving_vertices), w1 = static_cast<double>(part.moving_vertices);
  if (w1 <= 0) return;
  for (std::size_t k = 0; k < 4; ++k) {
    total.terms_before[k] = (total.terms_before[k] * w0 + part.terms_before[k] * w1) / (w0 + w1);
    total.terms_after[k] = (total.terms_after[k] * w0 + part.terms_after[k] * w1) / (w0 + w1);
  }
  total.energy_before += part.energy_before;
  total.energy_after += part.energy_after;
  total.iterations = std::max(total.iterations, part.iterations);
  total.moving_vertices += part.moving_vertices;
  total.face_passes += part.face_passes;
  total.rejected_steps += part.rejected_steps;
  total.faces_evaluated += part.faces_evaluated;
  total.max_displacement = std::max(total.max_displacement, part.max_displacement);
}

}  // namespace

OptimizeReport optimize_energy(TriangleMesh& m, const OptimizeParams& p, std::span<const std::uint8_t> fixed, const Topology* topology) {
  if (m.faces.empty()) return {};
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
  // Which vertices move: not on a boundary or non-manifold edge, not fixed, and (scope bad) on a bad
  // triangle (scope bad-ring: or on a triangle next to one).
  std::vector<std::uint8_t> moving(nv, 0);
  if (p.scope != OptimizeScope::all) {
    const double cos_bad = std::cos(p.bad_angle_deg * kPi / 180.0);
    std::vector<std::uint8_t> bad_face(m.faces.size(), 0);
    parallel_for(0, m.faces.size(), [&](std::size_t f) { bad_face[f] = is_bad(m, m.faces[f], cos_bad); });
    for (std::size_t f = 0; f < m.faces.size(); ++f) {
      if (!bad_face[f]) continue;
      for (auto v : m.faces[f]) {
        if (p.scope == OptimizeScope::bad) {
          moving[v] = 1;
          continue;
        }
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
  Region r;
  std::vector<std::uint32_t> index(nv, kNone);
  for (std::uint32_t v = 0; v < nv; ++v) {
    if (moving[v]) {
      index[v] = static_cast<std::uint32_t>(r.movers.size());
      r.movers.push_back(v);
    }
  }
  if (r.movers.empty()) return {};
  std::vector<std::uint32_t> face_local;
  link_region(m, r, index, [&](std::uint32_t v) { return vf.of(v); }, 0, m.faces.size(), face_local);
  DescendBuffers buffers;
  return descend(m, r, p, s, buffers);
}

namespace {
// Frees each of these arrays whose room is more than four times what it holds and at least 8 MB. The
// streamed optimiser's blocks follow the surface's density through the stack: on the surface-rich
// phantoms a block of the dense middle has 2.4 M active faces and one of the dim deep end a few thousand,
// and the room of the densest block was held to the end of the stream, where the stream's peak comes:
// giving it back lowered the run's peak by 0.2 GB at porosity 0.25 and 0.3, which is then the finish's
// (issue 23, docs/benchmarks-log.md).
template <class... V>
void give_back_room(V&... v) {
  auto one = [](auto& a) {
    constexpr std::size_t kMinBytes = std::size_t{8} << 20;
    using T = typename std::remove_reference_t<decltype(a)>::value_type;
    if (a.capacity() * sizeof(T) >= kMinBytes && a.capacity() > 4 * a.size()) std::remove_reference_t<decltype(a)>().swap(a);
  };
  (one(v), ...);
}
}  // namespace

struct StreamingOptimizer::Scratch {
  std::vector<std::uint32_t> offsets, faces, fill, dense, face_local;
  std::vector<std::uint8_t> moving, bad, near_bad;
  std::vector<std::uint8_t> fan;  // per vertex id: 0 not asked yet, 1 inside a closed fan, 2 not
  Region region;
  DescendBuffers descend;
  // After a block: what a denser block before needed and this one does not (not fan, which is kept).
  void give_back_unused_room() {
    give_back_room(offsets, faces, fill, dense, face_local, moving, bad, near_bad);
    give_back_room(region.movers, region.active, region.offsets, region.corners, region.local);
    auto& d = descend;
    give_back_room(d.x0, d.n0, d.face_n0, d.x, d.trial, d.step, d.still, d.slot, d.node, d.grad_x, d.grad_trial, d.cap);
  }
};

void StreamingOptimizer::last(TriangleMesh& m, std::size_t new_face_begin, const Eigen::AlignedBox3d& bounds) {
  advance(m, m.vertices.size(), new_face_begin, m.faces.size(), bounds, true);
  if (overlap_ && prev_done_ < done_) {
    // The last block has no block after it to move with: its second pass is alone.
    const std::size_t face_begin = prev_face_begin_;
    done_ = prev_done_;
    advance(m, m.vertices.size(), face_begin, m.faces.size(), bounds, false);
  }
  scratch_.reset();  // the finish needs the memory
}

nlohmann::json StreamingOptimizer::to_json() const {
  auto j = report_.to_json();
  j["slabs"] = slabs_;
  j["seconds"] = seconds_;
  j["descend_s"] = descend_seconds_;  // the rest of seconds: finding each block's movers and faces
  return j;
}

void StreamingOptimizer::advance(TriangleMesh& m, std::size_t vertex_end, std::size_t new_face_begin, std::size_t face_end,
                                 const Eigen::AlignedBox3d& bounds, bool revisit) {
  const auto t0 = std::chrono::steady_clock::now();
  vertex_end = std::min(vertex_end, m.vertices.size());
  face_end = std::min(face_end, m.faces.size());
  // The running scale: every face counts once, as it was when it first came in.
  for (std::size_t f = scaled_end_; f < face_end; ++f) {
    const auto& t = m.faces[f];
    area_sum_ += triangle_area(m.vertices[t[0]], m.vertices[t[1]], m.vertices[t[2]]);
    edge_sum_ += (m.vertices[t[1]] - m.vertices[t[0]]).norm() + (m.vertices[t[2]] - m.vertices[t[1]]).norm() +
                 (m.vertices[t[0]] - m.vertices[t[2]]).norm();
  }
  scaled_end_ = std::max(scaled_end_, face_end);
  if (vertex_end <= done_ || scaled_end_ == 0) {
    done_ = std::max(done_, vertex_end);
    prev_done_ = done_;
    prev_face_begin_ = new_face_begin;
    return;
  }
  EnergyScale s;
  s.mean_area = std::max(area_sum_ / static_cast<double>(scaled_end_), 1e-30);
  s.mean_edge = std::max(edge_sum_ / (3.0 * static_cast<double>(scaled_end_)), 1e-15);
  // With overlap, the previous block moves again beside this one (its faces start at the previous call's
  // face_begin), so that vertices on both sides of a block border can meet half way.
  const bool again = overlap_ && revisit;
  const std::size_t face_begin = again ? std::min(prev_face_begin_, new_face_begin) : new_face_begin;
  const std::uint32_t lo = static_cast<std::uint32_t>(again ? prev_done_ : done_), hi = static_cast<std::uint32_t>(vertex_end);
  prev_done_ = done_;
  prev_face_begin_ = new_face_begin;
  auto block = [&](std::uint32_t v) { return v >= lo && v < hi; };
  if (!scratch_) scratch_ = std::make_shared<Scratch>();
  Scratch& sc = *scratch_;
  // The faces of the block's vertices (all within [face_begin, face_end) by the caller's promise) and, per
  // block vertex, its edges: a vertex on an edge without exactly two faces stays.
  auto& offsets = sc.offsets;
  auto& faces = sc.faces;
  offsets.assign(hi - lo + 1, 0);
  // The window's vertices span [window_min, window_max] of its faces (for link_region's dense map below),
  // found in the same pass over the faces.
  std::uint32_t window_min = std::numeric_limits<std::uint32_t>::max(), window_max = 0;
  for (std::size_t f = face_begin; f < face_end; ++f) {
    for (auto v : m.faces[f]) {
      window_min = std::min(window_min, v);
      window_max = std::max(window_max, v);
      if (block(v)) ++offsets[v - lo + 1];
    }
  }
  std::partial_sum(offsets.begin(), offsets.end(), offsets.begin());
  faces.resize(offsets.back());
  {
    auto& fill = sc.fill;
    fill.assign(offsets.begin(), offsets.end() - 1);
    for (std::size_t f = face_begin; f < face_end; ++f) {
      for (auto v : m.faces[f]) {
        if (block(v)) faces[fill[v - lo]++] = static_cast<std::uint32_t>(f);
      }
    }
  }
  auto faces_of = [&](std::uint32_t v) {
    return std::span<const std::uint32_t>(faces.data() + offsets[v - lo], offsets[v - lo + 1] - offsets[v - lo]);
  };
  // Which block vertices move: the window's bad faces; the block vertices with a bad face (scope bad:
  // these move); with bad-ring, the block vertices that share a face with one of those (the same
  // vertices as marking the ring around each bad face, which wrote most vertices many times over).
  // Then a vertex on an edge without exactly two faces stays; a vertex is in two blocks (three for the
  // last), with the same faces each time, so its answer is kept from the first.
  const double cos_bad = std::cos(params_.bad_angle_deg * kPi / 180.0);
  const std::size_t nb = hi - lo;
  auto& moving = sc.moving;
  moving.assign(nb, params_.scope == OptimizeScope::all ? 1 : 0);
  if (params_.scope != OptimizeScope::all) {
    auto& bad = sc.bad;
    // Each pass writes its own entry per face or vertex: parallel, the same marks as serial.
    bad.resize(face_end - face_begin);
    region_for(bad.size(), [&](std::size_t i) { bad[i] = is_bad(m, m.faces[face_begin + i], cos_bad) ? 1 : 0; });
    auto& near_bad = params_.scope == OptimizeScope::bad ? moving : sc.near_bad;
    near_bad.resize(nb);
    region_for(nb, [&](std::size_t i) {
      const auto fs = faces_of(static_cast<std::uint32_t>(lo + i));
      near_bad[i] = std::any_of(fs.begin(), fs.end(), [&](std::uint32_t f) { return bad[f - face_begin] != 0; }) ? 1 : 0;
    });
    if (params_.scope == OptimizeScope::bad_ring) {
      region_for(nb, [&](std::size_t i) {
        const auto fs = faces_of(static_cast<std::uint32_t>(lo + i));
        moving[i] = std::any_of(fs.begin(), fs.end(), [&](std::uint32_t g) {
          const auto& t = m.faces[g];
          return std::any_of(t.begin(), t.end(), [&](std::uint32_t w) { return block(w) && near_bad[w - lo]; });
        }) ? 1 : 0;
      });
    }
  }
  auto& fan = sc.fan;
  if (fan.size() < hi) fan.resize(hi, 0);
  region_for(nb, [&](std::size_t i) {
    if (!moving[i]) return;
    const auto v = static_cast<std::uint32_t>(lo + i);
    if (fan[v] == 0) {
      const auto fs = faces_of(v);
      fan[v] = !fs.empty() && inside_closed_fan(m, fs, v) ? 1 : 2;
    }
    if (fan[v] == 2) moving[i] = 0;
  });
  Region& r = sc.region;
  r.movers.clear();
  for (std::uint32_t v = lo; v < hi; ++v) {
    if (moving[v - lo]) r.movers.push_back(v);
  }
  done_ = vertex_end;
  ++slabs_;
  if (!r.movers.empty()) {
    // link_region wants a dense map over the window's vertices.
    const std::uint32_t vmin = window_min, vmax = window_max;
    auto& dense = sc.dense;
    dense.assign(vmax - vmin + 1, kNone);
    for (std::uint32_t i = 0; i < r.movers.size(); ++i) dense[r.movers[i] - vmin] = i;
    // Shift: link_region indexes mover_index by global id; give it a view that subtracts vmin.
    struct Shifted {
      const std::vector<std::uint32_t>& d;
      std::uint32_t base;
      std::uint32_t operator[](std::uint32_t v) const { return d[v - base]; }
    } shifted{dense, vmin};
    link_region(m, r, shifted, faces_of, face_begin, face_end, sc.face_local);
    auto p = params_;
    p.bounds = bounds;
    if (overlap_) p.max_iterations = (p.max_iterations + 1) / 2;  // two passes per vertex (last() gives the last block its second)
    const auto t_descend = std::chrono::steady_clock::now();
    add_up(report_, descend(m, r, p, s, sc.descend));
    descend_seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_descend).count();
  }
  sc.give_back_unused_room();
  seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace lithoscan::processing::mesh
