// SPDX-License-Identifier: GPL-3.0-or-later
// Streaming marching cubes and the plain mesh operations (processing/mesh), against analytic shapes and
// direct evaluation.
#include <numbers>
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <span>

#include <Eigen/Geometry>

#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/processing/mesh.hpp"

using namespace lithoscan;

namespace {


struct Volume {
  std::uint32_t w, h, d;
  std::vector<float> v;
};

// Field R - |p - c| on a grid with voxel size `vox` (inside the sphere positive).
Volume sphere_volume(std::uint32_t n, double radius, VoxelSize vox, Eigen::Vector3d c) {
  Volume vol{n, n, n, std::vector<float>(std::size_t{n} * n * n)};
  for (std::uint32_t z = 0; z < n; ++z)
    for (std::uint32_t y = 0; y < n; ++y)
      for (std::uint32_t x = 0; x < n; ++x) {
        const Eigen::Vector3d p(x * vox.x_um, y * vox.y_um, z * vox.z_um);
        vol.v[(std::size_t{z} * n + y) * n + x] = static_cast<float>(radius - (p - c).norm());
      }
  return vol;
}

double signed_volume(const TriangleMesh& m) {
  double v = 0;
  for (const auto& f : m.faces) v += m.vertices[f[0]].dot(m.vertices[f[1]].cross(m.vertices[f[2]])) / 6.0;
  return v;
}

}  // namespace

TEST(MarchingCubes, ASphereComesOutClosedManifoldOutwardAndOnItsSurface) {
  const VoxelSize vox{1.0, 1.0, 1.0};
  const Eigen::Vector3d c(15.3, 14.8, 15.1);
  const auto vol = sphere_volume(32, 10.0, vox, c);
  const auto m = processing::mesh::marching_cubes(vol.v, vol.w, vol.h, vol.d, vox, 0.0f);
  ASSERT_GT(m.faces.size(), 1000u);
  const auto q = processing::mesh::measure_quality(m);
  EXPECT_EQ(q.edges.boundary, 0u);
  EXPECT_EQ(q.edges.non_manifold, 0u);
  EXPECT_EQ(q.edges.inconsistent, 0u);
  // Euler characteristic of a sphere.
  EXPECT_EQ(static_cast<long>(q.vertices) - static_cast<long>(q.edges.edges) + static_cast<long>(q.faces), 2);
  EXPECT_NEAR(q.area, 4.0 * std::numbers::pi * 100.0, 0.02 * 4.0 * std::numbers::pi * 100.0);
  EXPECT_GT(signed_volume(m), 0.0);  // normals point out of the inside
  EXPECT_NEAR(signed_volume(m), 4.0 / 3.0 * std::numbers::pi * 1000.0, 0.02 * 4.0 / 3.0 * std::numbers::pi * 1000.0);
  for (const auto& p : m.vertices) EXPECT_NEAR((p - c).norm(), 10.0, 0.05);
}

TEST(MarchingCubes, VerticesLieOnGridEdgesAtTheInterpolatedCrossingInMicrometres) {
  const VoxelSize vox{0.5, 0.7, 2.0};
  std::mt19937 rng(4);
  Volume vol{9, 7, 6, {}};
  vol.v.resize(std::size_t{9} * 7 * 6);
  for (auto& x : vol.v) x = std::uniform_real_distribution<float>(0.0f, 1.0f)(rng);
  const float iso = 0.6f;
  const auto m = processing::mesh::marching_cubes(vol.v, vol.w, vol.h, vol.d, vox, iso);
  ASSERT_FALSE(m.vertices.empty());
  auto value = [&](int x, int y, int z) { return vol.v[(static_cast<std::size_t>(z) * 7 + static_cast<std::size_t>(y)) * 9 + static_cast<std::size_t>(x)]; };
  std::size_t centroids = 0;
  for (const auto& p : m.vertices) {
    const double g[3] = {p.x() / vox.x_um, p.y() / vox.y_um, p.z() / vox.z_um};
    int base[3], off = 0, axis = 0;
    double t = 0;
    for (int i = 0; i < 3; ++i) {
      const double r = std::round(g[i]);
      if (std::fabs(g[i] - r) < 1e-9) {
        base[i] = static_cast<int>(r);
      } else {
        base[i] = static_cast<int>(std::floor(g[i]));
        t = g[i] - base[i];
        axis = i;
        ++off;
      }
    }
    // Vertices on grid edges have exactly one coordinate off the grid; the others are the centroids that
    // some loops are fanned around.
    if (off != 1) {
      ++centroids;
      continue;
    }
    const float a = value(base[0], base[1], base[2]);
    const float b = value(base[0] + (axis == 0), base[1] + (axis == 1), base[2] + (axis == 2));
    EXPECT_NEAR(static_cast<double>(a) + t * static_cast<double>(b - a), static_cast<double>(iso), 1e-4);
    EXPECT_NE(a > iso, b > iso);
  }
  EXPECT_LT(centroids, m.vertices.size() / 10);
}

TEST(MarchingCubes, RandomFieldsGiveClosedConsistentSurfacesWithoutCracks) {
  // Noise inside a frame of outside values: every ambiguous face and cube configuration occurs; the surface
  // must be closed, edge-manifold and consistently oriented everywhere.
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    std::mt19937_64 rng(seed);
    const std::uint32_t n = 18;
    std::vector<float> v(std::size_t{n} * n * n, -1.0f);
    for (std::uint32_t z = 1; z + 1 < n; ++z)
      for (std::uint32_t y = 1; y + 1 < n; ++y)
        for (std::uint32_t x = 1; x + 1 < n; ++x) v[(std::size_t{z} * n + y) * n + x] = std::uniform_real_distribution<float>(-1, 1)(rng);
    const auto m = processing::mesh::marching_cubes(v, n, n, n, {1, 1, 1}, 0.0f);
    const auto q = processing::mesh::measure_quality(m);
    EXPECT_EQ(q.edges.boundary, 0u) << seed;
    EXPECT_EQ(q.edges.non_manifold, 0u) << seed;
    EXPECT_EQ(q.edges.inconsistent, 0u) << seed;
    EXPECT_GT(signed_volume(m), 0.0);
  }
}

TEST(MarchingCubes, StreamingCountsTheInsideVoxelsAndLeavesTheVolumeBoundaryOpen) {
  // A slab of "pore" through the whole volume: its surface is cut by the volume's sides.
  const std::uint32_t n = 10;
  processing::mesh::StreamingMarchingCubes mc(n, n, {1, 1, 1}, 0.5f);
  std::vector<float> slice(n * n);
  for (std::uint32_t z = 0; z < n; ++z) {
    for (std::uint32_t i = 0; i < n * n; ++i) slice[i] = (z >= 3 && z <= 5) ? 1.0f : 0.0f;
    mc.add_slice(slice);
  }
  EXPECT_EQ(mc.inside_voxels(), 300u);
  const auto m = mc.take_mesh();
  processing::mesh::VertexFaces vf(m);
  const auto loops = processing::mesh::boundary_loops(m, vf);
  EXPECT_EQ(loops.size(), 2u);  // the top and bottom sheets, each open along the four sides
  for (const auto& p : m.vertices) EXPECT_TRUE(std::fabs(p.z() - 2.5) < 1e-9 || std::fabs(p.z() - 5.5) < 1e-9);
}

TEST(MeshOps, VertexNormalsFromTheVertexFaceListsAreTheScatteredOnesToTheBitAndPointOut) {
  // Large enough (over 4,096 vertices) that the gathering runs on two threads.
  const Eigen::Vector3d c(20.3, 19.8, 20.1);
  const auto vol = sphere_volume(42, 16.0, {1, 1, 1}, c);
  auto scattered = processing::mesh::marching_cubes(vol.v, vol.w, vol.h, vol.d, {1, 1, 1}, 0.0f);
  ASSERT_GT(scattered.vertices.size(), 4096u);
  auto gathered = scattered;
  processing::mesh::compute_vertex_normals(scattered);
  const processing::mesh::VertexFaces vf(gathered);
  processing::mesh::compute_vertex_normals(gathered, &vf);
  ASSERT_EQ(gathered.normals.size(), scattered.normals.size());
  for (std::size_t v = 0; v < scattered.normals.size(); ++v) {
    ASSERT_EQ(gathered.normals[v], scattered.normals[v]) << "vertex " << v;
    // The field is positive inside, so the outward normal points away from the centre.
    EXPECT_GT(gathered.normals[v].cast<double>().dot((gathered.vertices[v] - c).normalized()), 0.9) << v;
  }
}

TEST(MeshOps, VertexNormalsSummedInPlaceAreTheGatheredOnesWithinFloatRoundingAndTheQualityNeedsNoIncidence) {
  const Eigen::Vector3d c(20.3, 19.8, 20.1);
  const auto vol = sphere_volume(42, 16.0, {1, 1, 1}, c);
  auto in_place = processing::mesh::marching_cubes(vol.v, vol.w, vol.h, vol.d, {1, 1, 1}, 0.0f);
  auto gathered = in_place;
  processing::mesh::Topology topology(gathered);
  processing::mesh::compute_vertex_normals(gathered, &topology.vf);
  const auto before = processing::mesh::measure_quality(gathered, &topology);
  // The finish frees the incident faces before the normals: the quality is the same without them.
  topology.release_incidence();
  EXPECT_TRUE(topology.vf.faces.empty());
  const auto after = processing::mesh::measure_quality(gathered, &topology);
  EXPECT_EQ(after.to_json(), before.to_json());
  processing::mesh::compute_vertex_normals_in_place(in_place);
  ASSERT_EQ(in_place.normals.size(), gathered.normals.size());
  for (std::size_t v = 0; v < in_place.normals.size(); ++v) {
    ASSERT_LT((in_place.normals[v] - gathered.normals[v]).norm(), 1e-5f) << "vertex " << v;
    EXPECT_NEAR(in_place.normals[v].norm(), 1.0f, 1e-6f) << v;
  }
  // A vertex of no face gets a zero normal, as compute_vertex_normals gives it.
  in_place.vertices.emplace_back(0, 0, 0);
  processing::mesh::compute_vertex_normals_in_place(in_place);
  EXPECT_EQ(in_place.normals.back(), Eigen::Vector3f::Zero());
}

TEST(MeshOps, QualityOfAnEquilateralTriangleIsPerfect) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0.5, std::sqrt(3.0) / 2.0, 0}};
  m.faces = {{0, 1, 2}};
  const auto q = processing::mesh::measure_quality(m);
  EXPECT_NEAR(q.min_angle_deg, 60.0, 1e-9);
  EXPECT_NEAR(q.max_aspect_ratio, 1.0, 1e-9);
  EXPECT_EQ(q.edges.boundary, 3u);
  EXPECT_EQ(q.boundary_loops, 1u);
}

TEST(MeshOps, LoopSubdivisionFollowsEquationSevenOnAnOctahedron) {
  TriangleMesh m;
  m.vertices = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  m.faces = {{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4}, {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}};
  std::vector<std::uint8_t> sel(m.faces.size(), 1);
  const auto rep = processing::mesh::loop_subdivide(m, sel, 1);
  EXPECT_EQ(rep.faces_after, 32u);
  EXPECT_EQ(m.vertices.size(), 18u);
  // Valence 4: beta = (5/8 - (3/8 + cos(pi/2)/4)^2) / 4; the neighbours of (1,0,0) sum to 0.
  const double beta = (5.0 / 8.0 - std::pow(3.0 / 8.0, 2)) / 4.0;
  EXPECT_NEAR(m.vertices[0].x(), 1.0 - 4.0 * beta, 1e-12);
  EXPECT_NEAR(m.vertices[0].y(), 0.0, 1e-12);
  // Edge (1,0,0)-(0,1,0): 3/8 of the ends + 1/8 of the opposite vertices (0,0,1) and (0,0,-1).
  bool found = false;
  for (std::size_t v = 6; v < m.vertices.size(); ++v) {
    if ((m.vertices[v] - Eigen::Vector3d(3.0 / 8.0, 3.0 / 8.0, 0.0)).norm() < 1e-12) found = true;
  }
  EXPECT_TRUE(found);
  const auto q = processing::mesh::measure_quality(m);
  EXPECT_EQ(q.edges.boundary, 0u);
  EXPECT_EQ(q.edges.inconsistent, 0u);
}

TEST(MeshOps, SubdividingARegionKeepsTheMeshConformingAndTheRestInPlace) {
  const auto vol = sphere_volume(24, 8.0, {1, 1, 1}, {11.5, 11.7, 11.2});
  auto m = processing::mesh::marching_cubes(vol.v, 24, 24, 24, {1, 1, 1}, 0.0f);
  const auto before = m.vertices;
  std::vector<std::uint8_t> sel(m.faces.size(), 0);
  for (std::size_t f = 0; f < m.faces.size(); ++f) sel[f] = m.vertices[m.faces[f][0]].z() > 15.0;
  processing::mesh::VertexFaces vf0(m);
  std::vector<std::uint8_t> touches(m.vertices.size(), 0);
  for (std::size_t f = 0; f < m.faces.size(); ++f) {
    if (sel[f]) {
      for (auto v : m.faces[f]) touches[v] = 1;
    }
  }
  processing::mesh::loop_subdivide(m, sel, 2);
  const auto q = processing::mesh::measure_quality(m);
  EXPECT_EQ(q.edges.boundary, 0u);
  EXPECT_EQ(q.edges.non_manifold, 0u);
  EXPECT_EQ(q.edges.inconsistent, 0u);
  for (std::size_t v = 0; v < before.size(); ++v) {
    if (!touches[v]) {
      EXPECT_EQ(m.vertices[v], before[v]);
    }
  }
}

TEST(MeshOps, TheFaceEnergyGradientMatchesFiniteDifferences) {
  // A sliver, a near-equilateral and an obtuse triangle, with area and edge terms far from their means.
  const std::array<std::array<Eigen::Vector3d, 3>, 3> faces{{
      {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1.3, 0.02, 0.1), Eigen::Vector3d(0.7, 0.05, -0.03)},
      {Eigen::Vector3d(0.1, 0, 0.2), Eigen::Vector3d(1, 0.1, 0), Eigen::Vector3d(0.45, 0.9, 0.1)},
      {Eigen::Vector3d(-0.5, 0.2, 0), Eigen::Vector3d(1.5, -0.1, 0.3), Eigen::Vector3d(0.3, 0.4, 0.9)},
  }};
  const double ma = 0.3, me = 0.8, alpha = 0.2, beta = 0.5, gamma = 1.0;
  auto weighted = [&](const std::array<Eigen::Vector3d, 3>& q) {
    const auto fe = processing::mesh::detail::face_energy(q[0], q[1], q[2], ma, me, alpha, beta, gamma, nullptr);
    return alpha * fe.area + beta * fe.edge + gamma * fe.angle;
  };
  for (const auto& q : faces) {
    std::array<Eigen::Vector3d, 3> g;
    const auto fe = processing::mesh::detail::face_energy(q[0], q[1], q[2], ma, me, alpha, beta, gamma, &g);
    EXPECT_NEAR(fe.normal.norm(), (q[1] - q[0]).cross(q[2] - q[0]).norm(), 1e-12);
    for (std::size_t k = 0; k < 3; ++k) {
      for (int d = 0; d < 3; ++d) {
        const double h = 1e-6;
        auto up = q, down = q;
        up[k][d] += h;
        down[k][d] -= h;
        const double fd = (weighted(up) - weighted(down)) / (2 * h);
        EXPECT_NEAR(g[k][d], fd, 1e-5 * std::max(1.0, std::fabs(fd))) << "corner " << k << " axis " << d;
      }
    }
  }
}

TEST(MeshOps, TheEightFaceKernelIsTheAvx2OneWhereverTheProcessorHasAvx2) {
  // The dispatch itself: where the library was built with its AVX2 kernel (GCC on x86-64, the same
  // condition as in mesh.cpp) and the processor has AVX2, face_energy8 must take that kernel; a
  // dispatch that fell back to the scalar loop would otherwise go unnoticed (the comparison below would
  // then skip, and the optimiser run several times slower).
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
  __builtin_cpu_init();
  EXPECT_EQ(processing::mesh::detail::faces8_vectorised(), __builtin_cpu_supports("avx2") != 0);
#else
  EXPECT_FALSE(processing::mesh::detail::faces8_vectorised()) << "this compiler or architecture has no AVX2 kernel in mesh.cpp";
#endif
}

TEST(MeshOps, EightFacesAtOnceAgreeWithOneAtATimeToFloatPrecision) {
  // The optimiser's AVX2 lanes (single precision) against the scalar kernel (double): random faces, the
  // same moved 700 um from the origin (where float coordinates would keep only 6e-5 of them; the kernel
  // rounds the edges, not the corners), slivers, a face with two equal corners (zero area) and one with
  // all three equal. detail::face_energy is the scalar kernel, always; detail::face_energy8 is the AVX2
  // kernel only where faces8_vectorised() says so: elsewhere it runs the scalar kernel eight times, and
  // the comparison would be of a function with itself.
  if (!processing::mesh::detail::faces8_vectorised()) {
    GTEST_SKIP() << "needs the AVX2 eight-face kernel: this processor has no AVX2 or the build has no AVX2 kernel "
                    "(GCC on x86-64 only), so face_energy8 is the scalar kernel here";
  }
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<std::array<Eigen::Vector3d, 3>> faces;
  for (int i = 0; i < 400; ++i) faces.push_back({Eigen::Vector3d(u(rng), u(rng), u(rng)), Eigen::Vector3d(u(rng), u(rng), u(rng)), Eigen::Vector3d(u(rng), u(rng), u(rng))});
  const Eigen::Vector3d far(700.0, 650.0, 390.0);
  for (int i = 0; i < 200; ++i) faces.push_back({faces[i][0] + far, faces[i][1] + far, faces[i][2] + far});
  const Eigen::Vector3d a(0.1, 0.2, 0.3), b(1.1, 0.2, 0.3);
  faces.push_back({a, b, Eigen::Vector3d(0.6, 0.2 + 1e-9, 0.3)});  // a needle: 1e-7 deg at a and b
  faces.push_back({a, b, Eigen::Vector3d(0.6, 0.2 + 1e-4, 0.3)});  // and one of 0.01 deg
  faces.push_back({a, a, b});
  faces.push_back({a, a, a});
  faces.push_back({a, b, Eigen::Vector3d(-2.0, 0.2, 0.3)});  // collinear, the far corner outside
  while (faces.size() % 8 != 0) faces.push_back({a, b, Eigen::Vector3d(0.5, 0.9, 0.3)});
  const double ma = 0.4, me = 0.9, alpha = 0.2, beta = 0.5, gamma = 1.0;
  double worst = 0;
  for (std::size_t i = 0; i + 8 <= faces.size(); i += 8) {
    std::array<std::array<Eigen::Vector3d, 3>, 8> eight;
    std::copy(faces.begin() + static_cast<std::ptrdiff_t>(i), faces.begin() + static_cast<std::ptrdiff_t>(i + 8), eight.begin());
    std::array<std::array<Eigen::Vector3d, 3>, 8> g8;
    const auto out = processing::mesh::detail::face_energy8(eight, ma, me, alpha, beta, gamma, &g8);
    for (std::size_t l = 0; l < 8; ++l) {
      std::array<Eigen::Vector3d, 3> g;
      const auto& q = eight[l];
      const auto one = processing::mesh::detail::face_energy(q[0], q[1], q[2], ma, me, alpha, beta, gamma, &g);
      // Float's rounding of each term, relative to its size (at least 1).
      auto close = [&](double x, double y) {
        const double rel = std::fabs(x - y) / std::max(1.0, std::fabs(y));
        worst = std::max(worst, rel);
        return rel <= 2e-5;
      };
      EXPECT_TRUE(close(out[l].area, one.area) && close(out[l].edge, one.edge) && close(out[l].angle, one.angle))
          << "face " << i + l << ": " << out[l].area << " " << one.area << ", " << out[l].edge << " " << one.edge << ", " << out[l].angle << " " << one.angle;
      EXPECT_TRUE((out[l].normal - one.normal).norm() <= 2e-5 * std::max(1.0, one.normal.norm())) << "face " << i + l;
      for (std::size_t k = 0; k < 3; ++k) {
        for (int d = 0; d < 3; ++d) EXPECT_TRUE(close(g8[l][k][d], g[k][d])) << "face " << i + l << " corner " << k << " axis " << d << ": " << g8[l][k][d] << " " << g[k][d];
      }
    }
  }
  // And not the same function twice: float leaves a difference somewhere.
  EXPECT_GT(worst, 0.0);
  RecordProperty("vectorised", "avx2");
  RecordProperty("worst_relative_difference", std::to_string(worst));
}

TEST(MeshOps, EnergyOptimisationRaisesTheSmallestAnglesAndStaysOnTheSurface) {
  const Eigen::Vector3d c(12.3, 11.6, 12.2);
  const auto vol = sphere_volume(26, 9.0, {1, 1, 1}, c);
  auto m = processing::mesh::marching_cubes(vol.v, 26, 26, 26, {1, 1, 1}, 0.0f);
  const auto q0 = processing::mesh::measure_quality(m);
  processing::mesh::OptimizeParams p;
  p.scope = processing::mesh::OptimizeScope::all;
  const auto rep = processing::mesh::optimize_energy(m, p);
  const auto q1 = processing::mesh::measure_quality(m);
  EXPECT_GT(rep.iterations, 0);
  EXPECT_LT(rep.energy_after, rep.energy_before);
  EXPECT_GT(q1.mean_min_angle_deg, q0.mean_min_angle_deg + 3.0);
  EXPECT_LT(q1.share_min_angle_below_10, q0.share_min_angle_below_10);
  EXPECT_EQ(q1.edges.inconsistent, 0u);
  double worst = 0;
  for (const auto& v : m.vertices) worst = std::max(worst, std::fabs((v - c).norm() - 9.0));
  EXPECT_LT(worst, 0.15);
}

TEST(MeshOps, StreamedOptimisationSlabBySlabMendsTheSliversLikeTheWholeMeshOneAndKeepsTheFaces) {
  // A sphere cut by the top of the volume (an open boundary there), fed slice by slice; after each slice
  // the vertices of the slab before last are optimised, as StackReconstructor does.
  const Eigen::Vector3d c(12.3, 11.6, 14.2);
  const std::uint32_t n = 26;
  const auto vol = sphere_volume(n, 9.0, {1, 1, 1}, c);
  const std::uint32_t depth = 21;  // the sphere reaches z = 23.2: cut at z = 20
  const auto plain = processing::mesh::marching_cubes(std::span(vol.v).first(std::size_t{n} * n * depth), n, n, depth, {1, 1, 1}, 0.0f);
  processing::mesh::OptimizeParams p;
  p.scope = processing::mesh::OptimizeScope::bad_ring;
  processing::mesh::StreamingOptimizer opt(p, true);
  processing::mesh::StreamingMarchingCubes mc(n, n, {1, 1, 1}, 0.0f);
  std::array<std::array<std::size_t, 2>, 3> marks{};
  for (std::uint32_t z = 0; z < depth; ++z) {
    mc.add_slice(std::span(vol.v).subspan(std::size_t{z} * n * n, std::size_t{n} * n));
    auto& m = mc.mesh_for_update();
    marks = {marks[1], marks[2], {m.vertices.size(), m.faces.size()}};
    const Eigen::AlignedBox3d box(Eigen::Vector3d::Zero(), Eigen::Vector3d(n - 1, n - 1, z));
    if (z >= 2) opt.advance(m, marks[1][0], marks[0][1], marks[2][1], box);
  }
  auto& m = mc.mesh_for_update();
  opt.last(m, marks[0][1], Eigen::AlignedBox3d(Eigen::Vector3d::Zero(), Eigen::Vector3d(n - 1, n - 1, depth - 1)));
  const auto streamed = mc.take_mesh();
  // Moving vertices never changes the polygonisation.
  ASSERT_EQ(streamed.faces, plain.faces);
  ASSERT_EQ(streamed.vertices.size(), plain.vertices.size());
  EXPECT_EQ(opt.done(), streamed.vertices.size());
  EXPECT_GT(opt.report().moving_vertices, plain.vertices.size() / 2);
  EXPECT_LT(opt.report().energy_after, opt.report().energy_before);
  // The same mend as the whole-mesh optimisation, within a little.
  auto whole = plain;
  processing::mesh::optimize_energy(whole, p);
  const auto q0 = processing::mesh::measure_quality(plain), qs = processing::mesh::measure_quality(streamed), qw = processing::mesh::measure_quality(whole);
  EXPECT_GT(qs.mean_min_angle_deg, q0.mean_min_angle_deg + 3.0);
  EXPECT_GT(qs.mean_min_angle_deg, qw.mean_min_angle_deg - 1.0);
  EXPECT_LT(qs.share_min_angle_below_10, 0.1 * q0.share_min_angle_below_10);
  EXPECT_LT(qs.share_min_angle_below_10, 1.5 * qw.share_min_angle_below_10 + 1e-9);
  EXPECT_EQ(qs.edges.inconsistent, 0u);
  // On the sphere still, and the cut rim (vertices on the top plane) did not move.
  double worst = 0;
  for (std::size_t v = 0; v < streamed.vertices.size(); ++v) {
    const auto& x = streamed.vertices[v];
    if (std::fabs(plain.vertices[v].z() - (depth - 1)) < 1e-9) {
      EXPECT_EQ(x, plain.vertices[v]);
    } else {
      worst = std::max(worst, std::fabs((x - c).norm() - 9.0));
    }
  }
  EXPECT_LT(worst, 0.15);
}

TEST(MeshOps, CleanUpDropsDegenerateFacesSmallPiecesAndUnusedVertices) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {5, 5, 5}, {2, 0, 0}};
  m.faces = {{0, 1, 2}, {0, 1, 1}, {0, 1, 4}};
  m.colors = {{1, 1, 1}, {2, 2, 2}, {3, 3, 3}, {4, 4, 4}, {5, 5, 5}};
  EXPECT_EQ(processing::mesh::remove_degenerate_faces(m), 2u);  // a repeated vertex and a collinear triangle
  const auto map = processing::mesh::remove_unreferenced_vertices(m);
  EXPECT_EQ(m.vertices.size(), 3u);
  EXPECT_EQ(m.colors.size(), 3u);
  EXPECT_EQ(m.colors[2][0], 3);
  EXPECT_EQ(map[3], UINT32_MAX);
  EXPECT_EQ(processing::mesh::remove_small_components(m, 2), 1u);
  EXPECT_TRUE(m.faces.empty());
}

TEST(MeshOps, ATinyClosedPieceInTheRegionDoesNotStopTheRestOfItFromBeingOptimised) {
  // A speck: a closed piece of marching cubes around one voxel barely above the level, its edges a few
  // thousandths of the mesh's mean edge. The step is in units of the mean edge, so a speck vertex's step is
  // its cap (a quarter of its own edges) at every step size tried, and that folds its faces. The folds
  // outweighed what the rest of a region gained: 54 of the surface-rich phantom's 101 streamed blocks had
  // every step rejected and were not optimised at all (issue 23). The cap now shrinks with the step size.
  const Eigen::Vector3d c(12.3, 11.6, 12.2);
  const auto vol = sphere_volume(26, 9.0, {1, 1, 1}, c);
  auto m = processing::mesh::marching_cubes(vol.v, 26, 26, 26, {1, 1, 1}, 0.0f);
  processing::mesh::OptimizeParams p;
  p.scope = processing::mesh::OptimizeScope::all;
  p.max_iterations = 40;
  p.tolerance = 1e-6;
  processing::mesh::optimize_energy(m, p);  // near its optimum first: little is left to gain there
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  // Specks beside it: octahedra of 0.002-0.006 voxel, squashed (poor angles), outward faces.
  const std::size_t sphere_faces = m.faces.size();
  for (int k = 0; k < 6; ++k) {
    const auto b = static_cast<std::uint32_t>(m.vertices.size());
    const Eigen::Vector3d o(2.0 + k, 2.0, 2.0);
    const double ax = 0.002 * (1 + k % 3), ay = 0.0004 * (1 + k % 2), az = 0.006;
    m.vertices.insert(m.vertices.end(), {o + Eigen::Vector3d(ax, 0, 0), o - Eigen::Vector3d(ax, 0, 0), o + Eigen::Vector3d(0, ay, 0),
                                         o - Eigen::Vector3d(0, ay, 0), o + Eigen::Vector3d(0, 0, az), o - Eigen::Vector3d(0, 0, az)});
    const std::array<std::array<std::uint32_t, 3>, 8> oct{{{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4}, {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}}};
    for (const auto& t : oct) m.faces.push_back({b + t[0], b + t[1], b + t[2]});
    // Not symmetric (a symmetric one has no tangential gradient).
    for (std::uint32_t v = b; v < b + 6; ++v) m.vertices[v] += 0.3 * ax * Eigen::Vector3d(u(rng), u(rng), u(rng));
  }
  auto sphere_only = [&](const TriangleMesh& mesh) {
    TriangleMesh s = mesh;
    s.faces.resize(sphere_faces);
    return processing::mesh::measure_quality(s);
  };
  const auto before = m;
  p.max_iterations = 8;
  p.tolerance = 1e-3;
  const auto rep = processing::mesh::optimize_energy(m, p);
  EXPECT_GT(rep.iterations, 0) << rep.to_json().dump();
  EXPECT_LT(rep.energy_after, rep.energy_before);
  const auto q0 = sphere_only(before), q1 = sphere_only(m);
  EXPECT_GE(q1.mean_min_angle_deg, q0.mean_min_angle_deg);
  EXPECT_EQ(processing::mesh::measure_quality(m).edges.inconsistent, 0u);
  // Each speck stays where it was, and none is turned inside out.
  for (std::size_t f = sphere_faces; f < m.faces.size(); ++f) {
    const auto& t = m.faces[f];
    auto normal = [&](const TriangleMesh& mesh) {
      return (mesh.vertices[t[1]] - mesh.vertices[t[0]]).cross(mesh.vertices[t[2]] - mesh.vertices[t[0]]);
    };
    EXPECT_GT(normal(m).dot(normal(before)), 0.0) << "speck face " << f;
    for (auto v : t) EXPECT_LT((m.vertices[v] - before.vertices[v]).norm(), 0.01) << "speck vertex " << v;
  }
}
