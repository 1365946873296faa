// SPDX-License-Identifier: GPL-3.0-or-later
// Stages 1 and 2 without CGAL in sight: the best-fit frame, the edge filter after the Delaunay, vertex
// normals, the choice between planar projection and LSCM, cutting a component to a disk, distortion.
#include <algorithm>
#include <cmath>
#include <numeric>
#include <queue>
#include <unordered_map>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>

#include "cgal_bridge.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {
namespace {

using mesh::edge_key;
using mesh::triangle_area;

double tri_area2(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c) {
  const Eigen::Vector2d u = b - a, v = c - a;
  return 0.5 * (u.x() * v.y() - u.y() * v.x());
}

double weighted_quantile(std::vector<std::pair<double, double>> values, double q) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  double total = 0.0;
  for (const auto& v : values) total += v.second;
  double acc = 0.0;
  for (const auto& v : values) {
    acc += v.second;
    if (acc >= q * total) return v.first;
  }
  return values.back().first;
}

}  // namespace

LocalFrame fit_plane(const std::vector<Eigen::Vector3d>& points) {
  LocalFrame f;
  if (points.empty()) return f;
  // Two passes relative to the first point: survey coordinates would cancel catastrophically in a
  // single-pass covariance.
  const Eigen::Vector3d p0 = points.front();
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : points) mean += p - p0;
  mean /= static_cast<double>(points.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : points) {
    const Eigen::Vector3d d = p - p0 - mean;
    cov += d * d.transpose();
  }
  f.origin = p0 + mean;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  Eigen::Vector3d n = es.eigenvectors().col(0).normalized();
  if (std::abs(n.z()) > 0.05 && n.z() < 0) n = -n;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d e2 = up - up.dot(n) * n;
  if (e2.norm() < 0.2) e2 = es.eigenvectors().col(1);
  e2.normalize();
  f.normal = n;
  f.e2 = e2;
  f.e1 = e2.cross(n).normalized();  // (e1, e2, n) right-handed
  return f;
}

void compute_vertex_normals(WorkMesh& mesh) {
  const auto acc = mesh::vertex_normal_sums(mesh.vertices, mesh.faces, mesh::NormalWeights::angle);
  mesh.normals.resize(mesh.vertices.size());
  for (std::size_t i = 0; i < acc.size(); ++i) {
    Eigen::Vector3d n = acc[i];
    if (n.norm() < 1e-300) n = mesh.frame.normal;
    n.normalize();
    if (n.dot(mesh.frame.normal) < 0) n = -n;
    mesh.normals[i] = n.cast<float>();
  }
}

Result<WorkMesh> triangulate_cloud(const PointCloud& cloud, const TriangulationParams& params) {
  std::size_t finite = 0;
  for (const auto& p : cloud.points) finite += p.allFinite() ? 1 : 0;
  if (finite < 3) return fail(Errc::invalid_argument, "the cloud has {} usable points (at least 3 are needed to triangulate)", finite);
  WorkMesh m;
  std::vector<Eigen::Vector3d> pts;
  pts.reserve(finite);
  std::vector<std::size_t> source;
  source.reserve(finite);
  for (std::size_t i = 0; i < cloud.points.size(); ++i) {
    if (!cloud.points[i].allFinite()) continue;
    pts.push_back(cloud.points[i]);
    source.push_back(i);
  }
  m.frame = fit_plane(pts);
  if (cloud.has_normals()) {
    // Orient the frame like the majority of the given normals (the scanner side).
    double s = 0;
    for (const auto& n : cloud.normals) s += n.cast<double>().dot(m.frame.normal);
    if (s < 0) {
      m.frame.normal = -m.frame.normal;
      m.frame.e1 = -m.frame.e1;
    }
  }
  for (auto& p : pts) p -= m.frame.origin;
  std::vector<Eigen::Vector2d> proj(pts.size());
  for (std::size_t i = 0; i < pts.size(); ++i) proj[i] = {pts[i].dot(m.frame.e1), pts[i].dot(m.frame.e2)};
  std::vector<std::uint32_t> dup;
  auto faces = detail::delaunay_2d(proj, dup);
  if (!faces) return fail(faces.error());
  // The edge limit: long triangles bridge gaps and the concave outline of the scan.
  std::vector<double> lengths;
  lengths.reserve(faces->size());
  for (const auto& f : *faces) lengths.push_back((pts[f[0]] - pts[f[1]]).norm());
  std::nth_element(lengths.begin(), lengths.begin() + static_cast<std::ptrdiff_t>(lengths.size() / 2), lengths.end());
  m.median_edge_m = lengths[lengths.size() / 2];
  m.max_edge_m = params.max_edge_m > 0 ? params.max_edge_m : params.max_edge_factor * m.median_edge_m;
  const double lim2 = m.max_edge_m * m.max_edge_m;
  m.faces.reserve(faces->size());
  for (const auto& f : *faces) {
    if ((pts[f[0]] - pts[f[1]]).squaredNorm() > lim2 || (pts[f[1]] - pts[f[2]]).squaredNorm() > lim2 ||
        (pts[f[2]] - pts[f[0]]).squaredNorm() > lim2) {
      ++m.dropped_faces;
      continue;
    }
    m.faces.push_back(f);
  }
  if (m.faces.empty()) return fail(Errc::invalid_argument, "no triangle is left after the edge-length limit of {:.4g} m", m.max_edge_m);
  m.vertices = std::move(pts);
  if (cloud.has_colors()) {
    m.colours.resize(source.size());
    for (std::size_t i = 0; i < source.size(); ++i) m.colours[i] = cloud.colors[source[i]];
  }
  m.point_vertex.assign(cloud.points.size(), -1);
  for (std::size_t i = 0; i < source.size(); ++i) m.point_vertex[source[i]] = dup[i];
  compute_vertex_normals(m);
  return m;
}

Result<WorkMesh> work_mesh_from(const TriangleMesh& mesh) {
  if (mesh.faces.empty()) return fail(Errc::invalid_argument, "the mesh has no faces");
  for (const auto& f : mesh.faces) {
    for (auto i : f) {
      if (i >= mesh.vertices.size()) return fail(Errc::parse_error, "a face refers to vertex {} of {}", i, mesh.vertices.size());
    }
  }
  for (const auto& v : mesh.vertices) {
    if (!v.allFinite()) return fail(Errc::invalid_argument, "the mesh has vertices with non-finite coordinates");
  }
  WorkMesh m;
  m.frame = fit_plane(mesh.vertices);
  m.vertices.resize(mesh.vertices.size());
  for (std::size_t i = 0; i < mesh.vertices.size(); ++i) m.vertices[i] = mesh.vertices[i] - m.frame.origin;
  // Faces that are degenerate carry nothing; keep the rest in their given orientation, but make the
  // majority face the frame normal so that planar UV is not mirrored.
  double s = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector3d n = (m.vertices[f[1]] - m.vertices[f[0]]).cross(m.vertices[f[2]] - m.vertices[f[0]]);
    if (n.squaredNorm() == 0) continue;
    s += n.dot(m.frame.normal);
    m.faces.push_back(f);
  }
  if (m.faces.empty()) return fail(Errc::invalid_argument, "every face of the mesh is degenerate");
  if (s < 0) {
    m.frame.normal = -m.frame.normal;
    m.frame.e1 = -m.frame.e1;
  }
  if (mesh.colors.size() == mesh.vertices.size()) m.colours = mesh.colors;
  m.point_vertex.resize(mesh.vertices.size());
  std::iota(m.point_vertex.begin(), m.point_vertex.end(), 0);
  std::vector<double> lengths;
  for (const auto& f : m.faces) lengths.push_back((m.vertices[f[0]] - m.vertices[f[1]]).norm());
  std::nth_element(lengths.begin(), lengths.begin() + static_cast<std::ptrdiff_t>(lengths.size() / 2), lengths.end());
  m.median_edge_m = lengths[lengths.size() / 2];
  compute_vertex_normals(m);
  return m;
}

Distortion measure_distortion(const WorkMesh& mesh, const std::vector<Eigen::Vector2d>& uv) {
  Distortion d;
  double a3 = 0, a2 = 0;
  for (const auto& f : mesh.faces) {
    a3 += triangle_area(mesh.vertices[f[0]], mesh.vertices[f[1]], mesh.vertices[f[2]]);
    a2 += std::abs(tri_area2(uv[f[0]], uv[f[1]], uv[f[2]]));
  }
  const double scale = a2 > 0 ? a3 / a2 : 1.0;  // compare shapes, not the overall scale
  std::vector<std::pair<double, double>> area_ratio, conformal;
  area_ratio.reserve(mesh.faces.size());
  conformal.reserve(mesh.faces.size());
  double sum_area = 0, sum_ratio = 0, sum_conf = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector3d& p0 = mesh.vertices[f[0]];
    const Eigen::Vector3d e1 = mesh.vertices[f[1]] - p0, e2 = mesh.vertices[f[2]] - p0;
    const double A = 0.5 * e1.cross(e2).norm();
    if (A <= 0) continue;
    const double s = tri_area2(uv[f[0]], uv[f[1]], uv[f[2]]);
    if (s < 0) ++d.flipped_faces;
    const double A2 = std::abs(s) * scale;
    // The triangle in its own plane, then the 2x2 Jacobian from it to UV.
    const Eigen::Vector3d x = e1.normalized();
    const Eigen::Vector3d y = e1.cross(e2).cross(e1).normalized();
    Eigen::Matrix2d P;
    P << e1.dot(x), e2.dot(x), e1.dot(y), e2.dot(y);
    Eigen::Matrix2d Q;
    const Eigen::Vector2d q1 = uv[f[1]] - uv[f[0]], q2 = uv[f[2]] - uv[f[0]];
    Q << q1.x(), q2.x(), q1.y(), q2.y();
    const Eigen::Matrix2d J = Q * P.inverse();
    // Singular values of a 2 x 2 matrix in closed form: s1,2 = (sqrt(a) +- sqrt(b)) / 2 with
    // a = |J|_F^2 + 2 |det J|, b = |J|_F^2 - 2 |det J|.
    const double fro2 = J.squaredNorm(), det = std::abs(J.determinant());
    const double ra = std::sqrt(fro2 + 2 * det), rb = std::sqrt(std::max(0.0, fro2 - 2 * det));
    const double smax = 0.5 * (ra + rb), smin = std::max(0.5 * (ra - rb), 1e-300);
    const double conf = smax / smin;
    const double ratio = A2 > 0 ? A / A2 : 1e9;
    area_ratio.emplace_back(ratio, A);
    conformal.emplace_back(conf, A);
    sum_area += A;
    sum_ratio += ratio * A;
    sum_conf += std::min(conf, 1e6) * A;
  }
  if (sum_area > 0) {
    d.area_ratio_mean = sum_ratio / sum_area;
    d.conformal_mean = sum_conf / sum_area;
    d.area_ratio_p95 = weighted_quantile(std::move(area_ratio), 0.95);
    d.conformal_p95 = weighted_quantile(std::move(conformal), 0.95);
  }
  return d;
}

Result<std::vector<Eigen::Vector2d>> lscm(const WorkMesh& mesh) {
  // CGAL wants compact indices: only the vertices the faces use.
  std::vector<std::int64_t> remap(mesh.vertices.size(), -1);
  std::vector<Eigen::Vector3d> verts;
  std::vector<std::array<std::uint32_t, 3>> faces;
  faces.reserve(mesh.faces.size());
  for (const auto& f : mesh.faces) {
    std::array<std::uint32_t, 3> g{};
    for (int k = 0; k < 3; ++k) {
      auto& r = remap[f[static_cast<std::size_t>(k)]];
      if (r < 0) {
        r = static_cast<std::int64_t>(verts.size());
        verts.push_back(mesh.vertices[f[static_cast<std::size_t>(k)]]);
      }
      g[static_cast<std::size_t>(k)] = static_cast<std::uint32_t>(r);
    }
    faces.push_back(g);
  }
  auto uvc = detail::lscm_cgal(verts, faces);
  if (!uvc) return fail(uvc.error());
  std::vector<Eigen::Vector2d> uv(mesh.vertices.size(), Eigen::Vector2d::Zero());
  for (std::size_t i = 0; i < remap.size(); ++i) {
    if (remap[i] >= 0) uv[i] = (*uvc)[static_cast<std::size_t>(remap[i])];
  }
  // Scale to the 3D area; undo a mirror image; rotate like the planar projection (Procrustes) so that
  // the map keeps the face upright.
  double a3 = 0, a2 = 0;
  for (const auto& f : mesh.faces) {
    a3 += triangle_area(mesh.vertices[f[0]], mesh.vertices[f[1]], mesh.vertices[f[2]]);
    a2 += tri_area2(uv[f[0]], uv[f[1]], uv[f[2]]);
  }
  if (a2 == 0) return fail(Errc::invalid_argument, "LSCM produced a degenerate map");
  const double mirror = a2 < 0 ? -1.0 : 1.0;
  const double s = std::sqrt(a3 / std::abs(a2));
  Eigen::Vector2d cu = Eigen::Vector2d::Zero(), cp = Eigen::Vector2d::Zero();
  std::size_t n = 0;
  for (std::size_t i = 0; i < uv.size(); ++i) {
    if (remap[i] < 0) continue;
    uv[i] = Eigen::Vector2d(mirror * uv[i].x(), uv[i].y()) * s;
    cu += uv[i];
    cp += Eigen::Vector2d(mesh.vertices[i].dot(mesh.frame.e1), mesh.vertices[i].dot(mesh.frame.e2));
    ++n;
  }
  cu /= static_cast<double>(n);
  cp /= static_cast<double>(n);
  Eigen::Matrix2d H = Eigen::Matrix2d::Zero();
  for (std::size_t i = 0; i < uv.size(); ++i) {
    if (remap[i] < 0) continue;
    const Eigen::Vector2d p(mesh.vertices[i].dot(mesh.frame.e1), mesh.vertices[i].dot(mesh.frame.e2));
    H += (uv[i] - cu) * (p - cp).transpose();
  }
  const Eigen::JacobiSVD<Eigen::Matrix2d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix2d R = svd.matrixV() * svd.matrixU().transpose();
  if (R.determinant() < 0) {
    Eigen::Matrix2d D = Eigen::Matrix2d::Identity();
    D(1, 1) = -1;
    R = svd.matrixV() * D * svd.matrixU().transpose();
  }
  for (std::size_t i = 0; i < uv.size(); ++i) {
    if (remap[i] >= 0) uv[i] = R * (uv[i] - cu) + cp;
  }
  return uv;
}

namespace {

// Keeps only the largest connected component (through shared edges, by area); returns the number of
// faces removed.
std::size_t keep_largest_component(WorkMesh& mesh, const mesh::VertexFaces& vf) {
  const std::size_t nf = mesh.faces.size();
  const auto comp = mesh::face_components(mesh.faces, vf);
  std::vector<double> area(comp.count, 0.0);
  for (std::size_t f = 0; f < nf; ++f) {
    const auto& t = mesh.faces[f];
    area[comp.of_face[f]] += triangle_area(mesh.vertices[t[0]], mesh.vertices[t[1]], mesh.vertices[t[2]]);
  }
  const auto best = static_cast<std::uint32_t>(std::max_element(area.begin(), area.end()) - area.begin());
  std::vector<std::array<std::uint32_t, 3>> kept;
  kept.reserve(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    if (comp.of_face[f] == best) kept.push_back(mesh.faces[f]);
  }
  const std::size_t removed = nf - kept.size();
  mesh.faces = std::move(kept);
  return removed;
}

// Edge -> how many faces hold it (an unordered_map filled in face order, so its order of iteration is
// that of the hash table; see unwrap()).
std::unordered_map<std::uint64_t, int> edge_map(const WorkMesh& mesh) {
  std::unordered_map<std::uint64_t, int> edges;
  edges.reserve(mesh.faces.size() * 2);
  for (const auto& t : mesh.faces) {
    for (std::size_t k = 0; k < 3; ++k) ++edges[edge_key(t[k], t[(k + 1) % 3])];
  }
  return edges;
}

// Shortest edge paths (Dijkstra over edge lengths) from `sources` to `target`; returns the edges.
std::vector<std::uint64_t> shortest_path(const WorkMesh& mesh, const std::vector<std::vector<std::uint32_t>>& adjacency,
                                         const std::vector<std::uint32_t>& sources, std::uint32_t target) {
  std::vector<double> dist(mesh.vertices.size(), std::numeric_limits<double>::infinity());
  std::vector<std::int64_t> prev(mesh.vertices.size(), -1);
  using Item = std::pair<double, std::uint32_t>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> queue;
  for (auto s : sources) {
    dist[s] = 0;
    queue.emplace(0.0, s);
  }
  while (!queue.empty()) {
    const auto [d, v] = queue.top();
    queue.pop();
    if (d > dist[v]) continue;
    if (v == target) break;
    for (auto w : adjacency[v]) {
      const double nd = d + (mesh.vertices[v] - mesh.vertices[w]).norm();
      if (nd < dist[w]) {
        dist[w] = nd;
        prev[w] = v;
        queue.emplace(nd, w);
      }
    }
  }
  std::vector<std::uint64_t> path;
  for (std::int64_t v = target; prev[static_cast<std::size_t>(v)] >= 0; v = prev[static_cast<std::size_t>(v)]) {
    path.push_back(edge_key(static_cast<std::uint32_t>(v), static_cast<std::uint32_t>(prev[static_cast<std::size_t>(v)])));
  }
  return path;
}

// Cuts the mesh open along `seams`: every vertex on a seam (and every vertex in `also`) gets one copy
// per fan of faces between seam (or border) edges around it (mesh::split_fans); copies keep the normal
// and colour of their vertex.
void cut_along(WorkMesh& mesh, const std::vector<std::uint64_t>& seams, const std::vector<std::uint32_t>& also = {}) {
  for (const auto v : mesh::split_fans(mesh.vertices.size(), mesh.faces, also, seams)) {
    mesh.vertices.push_back(mesh.vertices[v]);
    mesh.normals.push_back(mesh.normals[v]);
    if (!mesh.colours.empty()) mesh.colours.push_back(mesh.colours[v]);
  }
}

}  // namespace

Result<UvMap> unwrap(WorkMesh& mesh, const UnwrapParams& params) {
  auto log = log::get("processing.traces");
  UvMap out;
  std::vector<Eigen::Vector2d> planar(mesh.vertices.size());
  for (std::size_t i = 0; i < mesh.vertices.size(); ++i) planar[i] = {mesh.vertices[i].dot(mesh.frame.e1), mesh.vertices[i].dot(mesh.frame.e2)};
  const Distortion pd = measure_distortion(mesh, planar);
  const bool planar_ok = pd.flipped_faces == 0 && pd.area_ratio_mean <= params.max_planar_stretch;
  if (params.method == UnwrapMethod::planar || (params.method == UnwrapMethod::automatic && planar_ok)) {
    out.method = "planar";
    out.reason = params.method == UnwrapMethod::planar
                     ? "requested"
                     : fmt::format("near-planar: area stretch {:.3f} <= {:.2f} and no fold-over", pd.area_ratio_mean, params.max_planar_stretch);
    if (pd.flipped_faces > 0) {
      return fail(Errc::invalid_argument,
                  "planar projection folds {} triangles over: the surface is not a height field over its best-fit plane "
                  "(use the automatic or LSCM unwrap)", pd.flipped_faces);
    }
    out.uv = std::move(planar);
    out.distortion = pd;
    return out;
  }
  out.method = "lscm";
  out.reason = params.method == UnwrapMethod::lscm ? "requested"
               : pd.flipped_faces > 0 ? fmt::format("planar projection folds {} triangles over", pd.flipped_faces)
                                      : fmt::format("planar area stretch {:.3f} > {:.2f}", pd.area_ratio_mean, params.max_planar_stretch);
  {
    const mesh::Topology topology(mesh.vertices.size(), mesh.faces);
    if (topology.counts.non_manifold > 0) {
      return fail(Errc::invalid_argument, "the mesh is not a manifold ({} edges have more than two faces): it cannot be unwrapped",
                  topology.counts.non_manifold);
    }
    out.dropped_faces = keep_largest_component(mesh, topology.vf);
  }
  {
    const mesh::Topology topology(mesh.vertices.size(), mesh.faces);
    // Vertices with more than two border edges join fans that touch in the vertex only (gaps in a
    // triangulated scan leave them): give each fan its own vertex so that the mesh is a manifold.
    std::vector<std::uint32_t> border_degree(mesh.vertices.size(), 0);
    for (const auto& e : topology.boundary_edges) {
      ++border_degree[e[0]];
      ++border_degree[e[1]];
    }
    std::vector<std::uint32_t> pinched;
    for (std::uint32_t v = 0; v < border_degree.size(); ++v) {
      if (border_degree[v] > 2) pinched.push_back(v);
    }
    if (!pinched.empty()) {
      cut_along(mesh, {}, pinched);
    }
  }
  // Topology of the component: chi = V - E + F = 2 - 2g - b. The border loops and the adjacency come
  // from an edge hash map, in its order, as before the mesh toolkit: which vertex starts a loop decides
  // the seams, and LSCM's result (tests/integration/test_traces.cpp, the half cylinder) depends on them.
  // (A seam choice of its own, independent of hashing, is left to do.)
  const auto edges = edge_map(mesh);
  std::vector<std::vector<std::uint32_t>> adjacency(mesh.vertices.size());
  std::vector<char> used(mesh.vertices.size(), 0);
  for (const auto& [k, e] : edges) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k & 0xffffffffu);
    adjacency[a].push_back(b);
    adjacency[b].push_back(a);
    used[a] = used[b] = 1;
  }
  std::vector<std::vector<std::uint32_t>> loops;
  {
    std::unordered_map<std::uint32_t, std::vector<std::uint32_t>> border_adj;
    for (const auto& [k, e] : edges) {
      if (e != 1) continue;
      const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k & 0xffffffffu);
      border_adj[a].push_back(b);
      border_adj[b].push_back(a);
    }
    std::unordered_map<std::uint32_t, bool> seen;
    for (const auto& [start, nb] : border_adj) {
      if (seen[start]) continue;
      std::vector<std::uint32_t> loop;
      std::vector<std::uint32_t> stack{start};
      seen[start] = true;
      while (!stack.empty()) {
        const auto v = stack.back();
        stack.pop_back();
        loop.push_back(v);
        for (auto w : border_adj[v]) {
          if (!seen[w]) {
            seen[w] = true;
            stack.push_back(w);
          }
        }
      }
      loops.push_back(std::move(loop));
    }
  }
  const auto V = static_cast<long long>(std::count(used.begin(), used.end(), 1));
  const auto E = static_cast<long long>(edges.size());
  const auto F = static_cast<long long>(mesh.faces.size());
  const long long b = static_cast<long long>(loops.size());
  const long long chi = V - E + F;
  const long long genus2 = 2 - chi - b;
  if (genus2 != 0) {
    return fail(Errc::invalid_argument,
                "the surface has genus {} (Euler characteristic {}, {} border loops): it cannot be cut to a disk; split it "
                "into simpler parts", genus2 / 2.0, chi, b);
  }
  std::vector<std::uint64_t> seams;
  if (b == 0) {
    // Closed (a sphere): cut along a shortest path between two far apart vertices.
    std::uint32_t a = 0;
    double best = -1;
    for (std::uint32_t v = 0; v < mesh.vertices.size(); ++v) {
      if (used[v] && mesh.vertices[v].norm() > best) {
        best = mesh.vertices[v].norm();
        a = v;
      }
    }
    std::uint32_t c = a;
    best = -1;
    for (std::uint32_t v = 0; v < mesh.vertices.size(); ++v) {
      if (used[v] && (mesh.vertices[v] - mesh.vertices[a]).norm() > best) {
        best = (mesh.vertices[v] - mesh.vertices[a]).norm();
        c = v;
      }
    }
    seams = shortest_path(mesh, adjacency, {a}, c);
  } else if (b > 1) {
    // Holes: cut from every inner loop to the longest one so that the component becomes a disk.
    std::sort(loops.begin(), loops.end(), [](const auto& x, const auto& y) { return x.size() > y.size(); });
    std::vector<std::uint32_t> sources = loops.front();
    for (std::size_t l = 1; l < loops.size(); ++l) {
      auto path = shortest_path(mesh, adjacency, sources, loops[l].front());
      seams.insert(seams.end(), path.begin(), path.end());
      sources.insert(sources.end(), loops[l].begin(), loops[l].end());
    }
  }
  out.cut_edges = seams.size();
  if (!seams.empty()) cut_along(mesh, seams);
  log->info("traces: LSCM unwrap of {} faces ({} seam edges cut, {} faces in other components dropped)", mesh.faces.size(),
            seams.size(), out.dropped_faces);
  auto uv = lscm(mesh);
  if (!uv) return fail(uv.error());
  out.uv = std::move(*uv);
  out.distortion = measure_distortion(mesh, out.uv);
  if (out.distortion.flipped_faces * 200 > mesh.faces.size()) {
    return fail(Errc::invalid_argument,
                "the surface overlaps itself when unwrapped: LSCM folds {} of {} triangles over; it cannot be unwrapped to a "
                "disk without overlap (split it into parts)", out.distortion.flipped_faces, mesh.faces.size());
  }
  return out;
}

}  // namespace lithoscan::processing::traces
