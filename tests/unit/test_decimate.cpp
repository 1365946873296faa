// SPDX-License-Identifier: GPL-3.0-or-later
// The bounded quadric edge collapse and the vertex Hausdorff distance (processing/mesh/decimate.hpp) on
// marching-cubes meshes of analytic shapes: within the tolerance, manifold, closed, same topology, fewer
// faces, boundaries kept.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <set>

#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/decimate.hpp"

using namespace lithoscan;
namespace pm = lithoscan::processing::mesh;

namespace {

TriangleMesh iso_mesh(std::uint32_t w, std::uint32_t h, std::uint32_t d, const std::function<double(const Eigen::Vector3d&)>& field) {
  std::vector<float> v(std::size_t{w} * h * d);
  for (std::uint32_t z = 0; z < d; ++z)
    for (std::uint32_t y = 0; y < h; ++y)
      for (std::uint32_t x = 0; x < w; ++x) v[(std::size_t{z} * h + y) * w + x] = static_cast<float>(field(Eigen::Vector3d(x, y, z)));
  auto m = pm::marching_cubes(v, w, h, d, VoxelSize{1.0, 1.0, 1.0}, 0.0f);
  pm::remove_degenerate_faces(m);
  pm::remove_unreferenced_vertices(m);
  return m;
}

long euler(const TriangleMesh& m) {
  const auto q = pm::measure_quality(m);
  return static_cast<long>(q.vertices) - static_cast<long>(q.edges.edges) + static_cast<long>(q.faces);
}

void expect_within_bound(const TriangleMesh& full, const TriangleMesh& dec, double tol) {
  const auto h = pm::hausdorff(full, dec);
  EXPECT_LE(h.symmetric(), tol + 1e-9) << h.to_json().dump();
  EXPECT_GT(h.symmetric(), 0.0);  // the surface did change
  const auto man = pm::check_manifold(dec);
  EXPECT_TRUE(man.manifold()) << man.to_json().dump();
  EXPECT_EQ(man.degenerate_faces, 0u);
}

}  // namespace

TEST(Decimate, PointTriangleDistanceMatchesTheRegions) {
  const Eigen::Vector3d a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  EXPECT_NEAR(pm::point_triangle_distance2({0.2, 0.2, 0.5}, a, b, c), 0.25, 1e-12);   // face
  EXPECT_NEAR(pm::point_triangle_distance2({-1, -1, 0}, a, b, c), 2.0, 1e-12);        // vertex a
  EXPECT_NEAR(pm::point_triangle_distance2({0.5, -2, 0}, a, b, c), 4.0, 1e-12);       // edge ab
  EXPECT_NEAR(pm::point_triangle_distance2({1, 1, 0}, a, b, c), 0.5, 1e-12);          // edge bc
  EXPECT_NEAR(pm::point_triangle_distance2({2, 0, 1}, a, b, c), 2.0, 1e-12);          // vertex b
}

TEST(Decimate, HausdorffOfAShiftedSphereIsTheShift) {
  const Eigen::Vector3d centre(16.2, 15.7, 16.1);
  const auto m = iso_mesh(34, 34, 34, [&](const Eigen::Vector3d& p) { return 12.0 - (p - centre).norm(); });
  auto moved = m;
  for (auto& v : moved.vertices) v.x() += 0.05;
  const auto h = pm::hausdorff(m, moved);
  // Vertices where the surface faces along x are 0.05 away, those where it is parallel to x nearly 0.
  EXPECT_LE(h.symmetric(), 0.05 + 1e-9);
  EXPECT_GT(h.symmetric(), 0.045);
  EXPECT_LT(h.mean_a_to_b, 0.045);
  EXPECT_NEAR(h.a_to_b, h.b_to_a, 0.005);
}

TEST(Decimate, ASphereStaysWithinTheToleranceClosedAndManifold) {
  const Eigen::Vector3d centre(20.3, 19.8, 20.1);
  const auto full = iso_mesh(42, 42, 42, [&](const Eigen::Vector3d& p) { return 16.0 - (p - centre).norm(); });
  ASSERT_GT(full.faces.size(), 9000u);
  ASSERT_EQ(euler(full), 2);
  for (const double tol : {0.1, 0.3}) {
    auto dec = full;
    const auto rep = pm::decimate(dec, {.tolerance = tol});
    EXPECT_EQ(rep.faces_before, full.faces.size());
    EXPECT_EQ(rep.faces_after, dec.faces.size());
    EXPECT_LT(dec.faces.size() * 5, full.faces.size()) << "tolerance " << tol << ": " << rep.to_json().dump();
    EXPECT_LE(rep.bound_max, tol);
    expect_within_bound(full, dec, tol);
    const auto q = pm::measure_quality(dec);
    EXPECT_EQ(q.edges.boundary, 0u);
    EXPECT_EQ(euler(dec), 2);
    EXPECT_EQ(rep.locked_vertices, 0u);
  }
  // A larger tolerance keeps fewer faces.
  auto a = full, b = full;
  pm::decimate(a, {.tolerance = 0.05});
  pm::decimate(b, {.tolerance = 0.5});
  EXPECT_LT(b.faces.size(), a.faces.size());
}

TEST(Decimate, ATorusKeepsItsGenus) {
  const Eigen::Vector3d centre(22.1, 21.7, 12.2);
  const auto full = iso_mesh(46, 46, 26, [&](const Eigen::Vector3d& p) {
    const Eigen::Vector3d q = p - centre;
    const double ring = std::hypot(q.x(), q.y()) - 14.0;
    return 5.0 - std::hypot(ring, q.z());
  });
  ASSERT_EQ(euler(full), 0);
  auto dec = full;
  const auto rep = pm::decimate(dec, {.tolerance = 0.1});
  EXPECT_LT(dec.faces.size() * 4, full.faces.size()) << rep.to_json().dump();
  expect_within_bound(full, dec, 0.1);
  EXPECT_EQ(pm::measure_quality(dec).edges.boundary, 0u);
  EXPECT_EQ(euler(dec), 0);
}

TEST(Decimate, TheCutsByTheVolumeKeepEveryBoundaryVertex) {
  // A sphere that the grid cuts on two sides: two boundary loops.
  const Eigen::Vector3d centre(14.0, 15.3, 15.6);
  const auto full = iso_mesh(29, 32, 32, [&](const Eigen::Vector3d& p) { return 15.5 - (p - centre).norm(); });
  const pm::Topology topo(full);
  ASSERT_GT(topo.counts.boundary, 0u);
  std::set<std::array<double, 3>> boundary_before;
  for (std::size_t v = 0; v < full.vertices.size(); ++v) {
    if (topo.on_boundary[v]) boundary_before.insert({full.vertices[v].x(), full.vertices[v].y(), full.vertices[v].z()});
  }
  auto dec = full;
  const auto rep = pm::decimate(dec, {.tolerance = 0.1});
  EXPECT_EQ(rep.locked_vertices, boundary_before.size());
  expect_within_bound(full, dec, 0.1);
  const pm::Topology after(dec);
  EXPECT_EQ(after.counts.boundary, topo.counts.boundary);
  std::set<std::array<double, 3>> boundary_after;
  for (std::size_t v = 0; v < dec.vertices.size(); ++v) {
    if (after.on_boundary[v]) boundary_after.insert({dec.vertices[v].x(), dec.vertices[v].y(), dec.vertices[v].z()});
  }
  EXPECT_EQ(boundary_after, boundary_before);
  EXPECT_EQ(pm::boundary_loops(after).size(), pm::boundary_loops(topo).size());
  EXPECT_LT(dec.faces.size() * 3, full.faces.size()) << rep.to_json().dump();
}

TEST(Decimate, StopsAtATargetFaceCount) {
  const Eigen::Vector3d centre(16.2, 15.7, 16.1);
  const auto full = iso_mesh(34, 34, 34, [&](const Eigen::Vector3d& p) { return 12.0 - (p - centre).norm(); });
  auto dec = full;
  const std::uint64_t target = full.faces.size() / 2;
  const auto rep = pm::decimate(dec, {.tolerance = 1.0, .target_faces = target});
  EXPECT_LE(dec.faces.size(), target);
  EXPECT_GE(dec.faces.size() + 64, target);  // stops within a few collapses of it
  EXPECT_TRUE(pm::check_manifold(dec).manifold());
  EXPECT_LE(rep.bound_max, 1.0);
}

TEST(Decimate, BlocksSideBySideKeepTheBoundTheTopologyAndTheReduction) {
  // An ellipsoid standing along z (cut by slabs of z into blocks) with a tunnel through it (genus 1),
  // decimated serially and in 1, 3 and 5 blocks: every run within the bound, closed, manifold, genus
  // kept, and the blocks (the seams decimated after them) about as small as the serial run.
  const Eigen::Vector3d centre(17.2, 16.7, 30.4);
  const auto full = iso_mesh(36, 36, 62, [&](const Eigen::Vector3d& p) {
    const Eigen::Vector3d q = p - centre;
    const double shell = 1.0 - std::sqrt(q.x() * q.x() / 196.0 + q.y() * q.y() / 169.0 + q.z() * q.z() / 729.0);
    const double tunnel = std::hypot(q.x(), q.z() - 4.0) - 4.5;  // along y
    return std::min(shell * 12.0, tunnel);
  });
  ASSERT_EQ(euler(full), 0);
  std::size_t serial_faces = 0;
  for (const int blocks : {1, 3, 5}) {
    auto dec = full;
    const auto rep = pm::decimate(dec, {.tolerance = 0.2, .blocks = blocks});
    EXPECT_EQ(rep.blocks, static_cast<std::uint64_t>(blocks));
    expect_within_bound(full, dec, 0.2);
    EXPECT_LE(rep.bound_max, 0.2);
    EXPECT_EQ(pm::measure_quality(dec).edges.boundary, 0u) << blocks;
    EXPECT_EQ(euler(dec), 0) << blocks;
    EXPECT_LT(dec.faces.size() * 4, full.faces.size()) << rep.to_json().dump();
    if (blocks == 1) {
      serial_faces = dec.faces.size();
      EXPECT_EQ(rep.seam_faces, 0u);
    } else {
      EXPECT_GT(rep.seam_faces, 0u);
      EXPECT_LT(static_cast<double>(dec.faces.size()), 1.15 * static_cast<double>(serial_faces)) << rep.to_json().dump();
    }
  }
}
