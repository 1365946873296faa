// SPDX-License-Identifier: GPL-3.0-or-later
// Facets: region growing over the triangles of the surface, on normals at a chosen scale, with a
// flatness threshold (the distance of a triangle to the facet's plane).
#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>

#include <Eigen/Eigenvalues>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/sets/stereonet.hpp"

namespace lithoscan::processing::sets {
namespace {


// Running area-weighted sums of triangle centres: the plane through their centroid, normal to the
// direction of least spread.
struct PlaneSums {
  double area = 0.0;
  Eigen::Vector3d first = Eigen::Vector3d::Zero();
  Eigen::Matrix3d second = Eigen::Matrix3d::Zero();
  void add(const Eigen::Vector3d& c, double a) {
    area += a;
    first += a * c;
    second += a * c * c.transpose();
  }
  [[nodiscard]] Eigen::Vector3d centroid() const { return area > 0 ? Eigen::Vector3d(first / area) : Eigen::Vector3d::Zero(); }
  // The normal on the side of `side`.
  [[nodiscard]] Eigen::Vector3d normal(const Eigen::Vector3d& side) const {
    const Eigen::Vector3d mu = centroid();
    const Eigen::Matrix3d cov = second / area - mu * mu.transpose();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
    Eigen::Vector3d n = es.eigenvectors().col(0);
    return n.dot(side) < 0 ? Eigen::Vector3d(-n) : n;
  }
};

}  // namespace

std::vector<Eigen::Vector3f> scaled_normals(const traces::WorkMesh& mesh, int rings) {
  std::vector<Eigen::Vector3f> n = mesh.normals;
  if (n.size() != mesh.vertices.size()) {
    traces::WorkMesh copy;
    copy.frame = mesh.frame;
    copy.vertices = mesh.vertices;
    copy.faces = mesh.faces;
    traces::compute_vertex_normals(copy);
    n = std::move(copy.normals);
  }
  if (rings <= 0) return n;
  const mesh::VertexFaces vf(mesh.vertices.size(), mesh.faces);
  std::vector<Eigen::Vector3f> next(n.size());
  const Eigen::Vector3f side = mesh.frame.normal.cast<float>();
  for (int r = 0; r < rings; ++r) {
    parallel_for(0, n.size(), [&](std::size_t v) {
      // Each neighbour is met once through each face it shares with v (twice inside the mesh): an even
      // weight, the vertex itself the same.
      Eigen::Vector3f s = 2.0f * n[v];
      for (std::uint32_t f : vf.of(v)) {
        for (std::uint32_t u : mesh.faces[f]) {
          if (u != v) s += n[u];
        }
      }
      const float len = s.norm();
      Eigen::Vector3f out = len > 0 ? Eigen::Vector3f(s / len) : n[v];
      if (out.dot(side) < 0) out = -out;
      next[v] = out;
    });
    n.swap(next);
  }
  return n;
}

Result<FacetResult> extract_facets(const traces::WorkMesh& mesh, const FacetParams& params) {
  if (mesh.faces.empty()) return fail(Errc::invalid_argument, "the surface has no triangles");
  if (params.normal_rings < -1 || params.normal_rings > 50) {
    return fail(Errc::invalid_argument, "normal rings {} is out of range (-1 = automatic, 0 to 50)", params.normal_rings);
  }
  if (!(params.max_angle_deg > 0 && params.max_angle_deg < 90)) {
    return fail(Errc::invalid_argument, "facet angle {} deg is out of range (0 to 90)", params.max_angle_deg);
  }
  if (!(params.max_distance_m > 0) || !std::isfinite(params.max_distance_m)) {
    return fail(Errc::invalid_argument, "flatness {} m must be a positive number", params.max_distance_m);
  }
  if (!(params.min_area_m2 >= 0)) return fail(Errc::invalid_argument, "minimum facet area {} m2 must not be negative", params.min_area_m2);
  const int rings = params.normal_rings >= 0 ? params.normal_rings
                                             : std::clamp(static_cast<int>(std::ceil(params.normal_scale_m / std::max(1e-9, mesh.median_edge_m))) - 1, 0, 10);
  const auto normals = scaled_normals(mesh, rings);
  const std::size_t F = mesh.faces.size();
  const auto& V = mesh.vertices;

  // Per triangle: centre, area, normal at the scale, and how much the normals of its corners disagree.
  std::vector<Eigen::Vector3d> centre(F), fnormal(F);
  std::vector<double> area(F);
  std::vector<float> spread(F);
  parallel_for(0, F, [&](std::size_t f) {
    const auto& t = mesh.faces[f];
    centre[f] = (V[t[0]] + V[t[1]] + V[t[2]]) / 3.0;
    area[f] = mesh::triangle_area(V[t[0]], V[t[1]], V[t[2]]);
    const Eigen::Vector3f s = normals[t[0]] + normals[t[1]] + normals[t[2]];
    const float len = s.norm();
    fnormal[f] = len > 0 ? Eigen::Vector3d((s / len).cast<double>()) : mesh.frame.normal;
    spread[f] = 1.0f - len / 3.0f;
  });

  // Triangles across each edge (the first other face that has both ends).
  const mesh::VertexFaces vf(V.size(), mesh.faces);
  std::vector<std::array<std::int32_t, 3>> across(F);
  parallel_for(0, F, [&](std::size_t f) {
    const auto& t = mesh.faces[f];
    for (int e = 0; e < 3; ++e) {
      const std::uint32_t a = t[static_cast<std::size_t>(e)], b = t[static_cast<std::size_t>((e + 1) % 3)];
      std::int32_t found = -1;
      for (std::uint32_t g : vf.of(a)) {
        if (g == f) continue;
        const auto& u = mesh.faces[g];
        if (u[0] == b || u[1] == b || u[2] == b) {
          found = static_cast<std::int32_t>(g);
          break;
        }
      }
      across[f][static_cast<std::size_t>(e)] = found;
    }
  });

  std::vector<std::uint32_t> order(F);
  std::iota(order.begin(), order.end(), 0u);
  std::stable_sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) { return spread[a] < spread[b]; });

  FacetResult out;
  out.normal_rings = rings;
  for (double a : area) out.surface_area_m2 += a;
  // Pass 1: regions grown on the normals at the scale, flattest seeds first.
  struct Region {
    std::vector<std::uint32_t> faces;
    Eigen::Vector3d n, mu;
    double area = 0.0;
  };
  std::vector<Region> regions;
  std::vector<std::int32_t> owner(F, -1);
  const double cos_max = std::cos(params.max_angle_deg * kDeg);
  const double freeze_area = std::max(params.min_area_m2, 64.0 * out.surface_area_m2 / static_cast<double>(F));
  std::vector<std::uint32_t> queue;
  for (std::uint32_t seed : order) {
    if (owner[seed] != -1) continue;
    const auto id = static_cast<std::int32_t>(regions.size());
    PlaneSums sums;
    Eigen::Vector3d n = fnormal[seed], mu = centre[seed];
    std::size_t next_fit = 8;
    queue.clear();
    queue.push_back(seed);
    owner[seed] = id;
    for (std::size_t qi = 0; qi < queue.size(); ++qi) {
      const std::uint32_t f = queue[qi];
      sums.add(centre[f], area[f]);
      // The plane is refitted until the region could be a facet (and holds 64 triangles), then kept: a
      // plane refitted for ever creeps across a shallow crease onto the next facet of the same set.
      if (qi + 1 >= next_fit && sums.area > 0 && sums.area < freeze_area) {
        n = sums.normal(n);
        mu = sums.centroid();
        next_fit = qi + 1 + (qi + 1) / 4 + 1;
      }
      for (std::int32_t g : across[f]) {
        if (g < 0 || owner[static_cast<std::size_t>(g)] != -1) continue;
        const auto gi = static_cast<std::size_t>(g);
        if (fnormal[gi].dot(n) < cos_max) continue;
        if (std::abs(n.dot(centre[gi] - mu)) > params.max_distance_m) continue;
        owner[gi] = id;
        queue.push_back(static_cast<std::uint32_t>(g));
      }
    }
    Region r;
    r.faces = queue;
    r.area = sums.area;
    r.n = sums.area > 0 && queue.size() >= 3 ? sums.normal(n) : n;
    r.mu = sums.centroid();
    regions.push_back(std::move(r));
  }
  // Pass 2: the normals at the scale blur a crease over a few triangles, which pass 1 leaves to thin
  // strips of their own. Each region large enough to be a facet, largest first, takes the triangles next
  // to it that lie within the flatness of its plane when they are unclaimed or nearer to its plane than
  // to their own region's: the strips go back to the planes they lie on, split facets join, and the
  // facets reach the creases.
  auto big = [&](const Region& r) {
    return r.area >= params.min_area_m2 && r.faces.size() >= static_cast<std::size_t>(std::max(1, params.min_triangles));
  };
  std::vector<std::uint32_t> by_area(regions.size());
  std::iota(by_area.begin(), by_area.end(), 0u);
  std::stable_sort(by_area.begin(), by_area.end(), [&](std::uint32_t x, std::uint32_t y) { return regions[x].area > regions[y].area; });
  for (std::size_t f = 0; f < F; ++f) {
    if (!big(regions[static_cast<std::size_t>(owner[f])])) owner[f] = -1;
  }
  auto distance = [&](std::size_t f, std::int32_t r) {
    const Region& g = regions[static_cast<std::size_t>(r)];
    return std::abs(g.n.dot(centre[f] - g.mu));
  };
  for (std::uint32_t rid : by_area) {
    if (!big(regions[rid])) break;
    const auto id = static_cast<std::int32_t>(rid);
    queue.clear();
    for (auto f : regions[rid].faces)
      if (owner[f] == id) queue.push_back(f);
    for (std::size_t qi = 0; qi < queue.size(); ++qi) {
      for (std::int32_t g : across[queue[qi]]) {
        if (g < 0) continue;
        const auto gi = static_cast<std::size_t>(g);
        const std::int32_t other = owner[gi];
        if (other == id) continue;
        const double d = distance(gi, id);
        if (d > params.max_distance_m || (other >= 0 && d >= distance(gi, other))) continue;
        owner[gi] = id;
        queue.push_back(static_cast<std::uint32_t>(g));
      }
    }
  }
  // Pass 3: neighbouring regions on one plane (a facet that pass 1 grew from two seeds) are one facet:
  // each one's triangles within half the flatness of the other's plane (RMS) and their normals within
  // the angle. Two facets of a set that meet in a shallow crease are not: they lie on parallel planes
  // apart, and their far sides leave the other's plane.
  std::vector<std::vector<std::uint32_t>> members(regions.size());
  for (std::size_t f = 0; f < F; ++f)
    if (owner[f] >= 0) members[static_cast<std::size_t>(owner[f])].push_back(static_cast<std::uint32_t>(f));
  auto rms_to = [&](const std::vector<std::uint32_t>& faces, std::size_t r) {
    double ss = 0.0, w = 0.0;
    for (auto f : faces) {
      const double d = distance(f, static_cast<std::int32_t>(r));
      ss += area[f] * d * d;
      w += area[f];
    }
    return w > 0 ? std::sqrt(ss / w) : 0.0;
  };
  std::vector<std::uint64_t> touching;
  for (std::size_t f = 0; f < F; ++f) {
    if (owner[f] < 0) continue;
    for (std::int32_t g : across[f]) {
      if (g < 0 || owner[static_cast<std::size_t>(g)] < 0 || owner[static_cast<std::size_t>(g)] == owner[f]) continue;
      touching.push_back(mesh::edge_key(static_cast<std::uint32_t>(owner[f]), static_cast<std::uint32_t>(owner[static_cast<std::size_t>(g)])));
    }
  }
  std::sort(touching.begin(), touching.end());
  touching.erase(std::unique(touching.begin(), touching.end()), touching.end());
  std::vector<std::uint32_t> root(regions.size());
  std::iota(root.begin(), root.end(), 0u);
  auto find = [&](std::uint32_t x) {
    while (root[x] != x) x = root[x] = root[root[x]];
    return x;
  };
  for (std::uint64_t key : touching) {
    const auto a = static_cast<std::size_t>(key >> 32), b = static_cast<std::size_t>(key & 0xffffffffu);
    if (regions[a].n.dot(regions[b].n) < cos_max) continue;
    if (rms_to(members[b], a) > params.max_distance_m / 2 || rms_to(members[a], b) > params.max_distance_m / 2) continue;
    const auto ra = find(static_cast<std::uint32_t>(a)), rb = find(static_cast<std::uint32_t>(b));
    if (ra == rb) continue;
    // The larger region stays the root.
    if (regions[ra].area >= regions[rb].area) root[rb] = ra;
    else root[ra] = rb;
  }
  for (std::size_t r = 0; r < regions.size(); ++r) {
    const auto top = find(static_cast<std::uint32_t>(r));
    if (top == r || members[r].empty()) continue;
    members[top].insert(members[top].end(), members[r].begin(), members[r].end());
    members[r].clear();
  }
  // The facets: the regions' triangles now, with their planes refitted.
  out.face_facet.assign(F, -1);
  for (std::uint32_t rid : by_area) {
    const auto& region = members[rid];
    double region_area = 0.0;
    for (auto f : region) region_area += area[f];
    if (region_area < params.min_area_m2 || region.size() < static_cast<std::size_t>(std::max(1, params.min_triangles))) {
      if (!region.empty()) ++out.regions_too_small;
      continue;
    }
    const std::int32_t id = static_cast<std::int32_t>(out.facets.size());
    PlaneSums sums;
    for (auto f : region) {
      sums.add(centre[f], area[f]);
      out.face_facet[f] = id;
    }
    Facet fc;
    fc.id = id;
    fc.area_m2 = sums.area;
    fc.centroid = sums.centroid();
    fc.triangles = region.size();
    // The final plane from the facet's vertices (each once), and its flatness.
    std::vector<std::uint32_t> verts;
    verts.reserve(region.size() * 3);
    for (auto f : region)
      for (auto v : mesh.faces[f]) verts.push_back(v);
    std::sort(verts.begin(), verts.end());
    verts.erase(std::unique(verts.begin(), verts.end()), verts.end());
    fc.vertices = verts.size();
    Eigen::Vector3d vm = Eigen::Vector3d::Zero();
    for (auto v : verts) vm += V[v];
    vm /= static_cast<double>(verts.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (auto v : verts) cov += (V[v] - vm) * (V[v] - vm).transpose();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
    Eigen::Vector3d pn = es.eigenvectors().col(0).normalized();
    double ss = 0.0;
    for (auto v : verts) ss += std::pow(pn.dot(V[v] - vm), 2);
    fc.rms_m = std::sqrt(ss / static_cast<double>(verts.size()));
    if (pn.z() < 0) pn = -pn;
    fc.normal = pn;
    fc.orientation = orientation_of(pn);
    out.facet_area_m2 += fc.area_m2;
    out.facets.push_back(fc);
  }
  return out;
}

}  // namespace lithoscan::processing::sets
