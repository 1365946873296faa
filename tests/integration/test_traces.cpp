// SPDX-License-Identifier: GPL-3.0-or-later
// Trace extraction end to end (CGAL triangulation and LSCM included): on simulated slopes scored against
// their ground truth, on the real photogrammetric rock patch, on surfaces that need LSCM or cannot be
// unwrapped, and through the SectorConsumer a live scan uses.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/memory.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/traces/traces.hpp"
#include "slope_scene.hpp"
#include "test_support.hpp"

using namespace lithoscan;
namespace tr = lithoscan::processing::traces;

namespace {

struct Slope {
  std::unique_ptr<sim::SlopeScene> scene;
  PointCloud cloud;
};

// A 7 x 4.5 m face scanned from 14 m at 0.05 deg (about 1.2 cm between points).
Slope slope(std::uint64_t seed, bool georeferenced = true) {
  sim::SlopeParams p;
  p.seed = seed;
  p.width_m = 7;
  p.height_m = 4.5;
  p.block_size_m = 2.5;
  p.colour_traces = 8;
  p.trace_width_m = 0.03;
  if (georeferenced) p.centre = Eigen::Vector3d(662610.0, 5103320.0, 520.0);
  auto s = sim::SlopeScene::create(p);
  EXPECT_TRUE(s);
  Slope out{std::move(*s), {}};
  sim::SweepParams sw;
  sw.station = p.centre + 14.0 * out.scene->face_normal() + Eigen::Vector3d(0, 0, 1.0);
  sw.step_deg = 0.05;
  sw.range_noise_m = 0.002;
  sw.seed = seed;
  out.cloud = out.scene->sweep(sw);
  return out;
}

tr::TraceParams fast_params() {
  tr::TraceParams p;
  p.raster.image_size = 1600;  // about 4.5 mm per pixel here
  return p;
}

std::vector<std::vector<Eigen::Vector3d>> truth(const sim::SlopeScene& s, int which) {  // 0 creases, 1 colour, 2 all
  std::vector<std::vector<Eigen::Vector3d>> out;
  for (const auto& t : s.truth_traces()) {
    const bool colour = t.kind == sim::TruthTrace::Kind::colour;
    if (which == 2 || (which == 1) == colour) out.push_back(t.points);
  }
  return out;
}

std::vector<std::vector<Eigen::Vector3d>> lines_of(const tr::TraceResult& r) {
  std::vector<std::vector<Eigen::Vector3d>> out;
  for (const auto& t : r.traces) out.push_back(t.points);
  return out;
}

// A half cylinder (radius 2 m, 180 degrees, 4 m long) sampled on a jittered grid: no plane sees it well.
PointCloud half_cylinder() {
  PointCloud c;
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> j(-0.3, 0.3);
  for (int a = 0; a <= 250; ++a)
    for (int z = 0; z <= 160; ++z) {
      const double t = std::numbers::pi * (a + 0.5 + j(rng)) / 251.0, h = 4.0 * (z + 0.5 + j(rng)) / 161.0;
      c.points.emplace_back(2.0 * std::cos(t), 2.0 * std::sin(t), h);
      c.colors.push_back(Rgb{static_cast<std::uint8_t>(100 + (a / 25) * 10), 100, 100});
    }
  return c;
}

// A UV sphere (closed, genus 0) and a torus (genus 1) as meshes.
TriangleMesh sphere(int rings, int segments) {
  TriangleMesh m;
  m.vertices.emplace_back(0, 0, 1);
  for (int r = 1; r < rings; ++r)
    for (int s = 0; s < segments; ++s) {
      const double th = std::numbers::pi * r / rings, ph = 2 * std::numbers::pi * s / segments;
      m.vertices.emplace_back(std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), std::cos(th));
    }
  m.vertices.emplace_back(0, 0, -1);
  const auto last = static_cast<std::uint32_t>(m.vertices.size() - 1);
  auto id = [&](int r, int s) { return static_cast<std::uint32_t>(1 + (r - 1) * segments + (s % segments)); };
  for (int s = 0; s < segments; ++s) m.faces.push_back({0, id(1, s), id(1, s + 1)});
  for (int r = 1; r + 1 < rings; ++r)
    for (int s = 0; s < segments; ++s) {
      m.faces.push_back({id(r, s), id(r + 1, s), id(r + 1, s + 1)});
      m.faces.push_back({id(r, s), id(r + 1, s + 1), id(r, s + 1)});
    }
  for (int s = 0; s < segments; ++s) m.faces.push_back({id(rings - 1, s), last, id(rings - 1, s + 1)});
  return m;
}

TriangleMesh torus(int n, int k) {
  TriangleMesh m;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < k; ++j) {
      const double u = 2 * std::numbers::pi * i / n, v = 2 * std::numbers::pi * j / k;
      m.vertices.emplace_back((2 + 0.6 * std::cos(v)) * std::cos(u), (2 + 0.6 * std::cos(v)) * std::sin(u), 0.6 * std::sin(v));
    }
  auto id = [&](int i, int j) { return static_cast<std::uint32_t>((i % n) * k + (j % k)); };
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < k; ++j) {
      m.faces.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m.faces.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  return m;
}

}  // namespace

// ----------------------------------------------------------------------------- triangulation and unwrap

TEST(Triangulation, UsesEveryPointOnceAndDoesNotBridgeAGap) {
  PointCloud c;
  for (int y = 0; y < 60; ++y)
    for (int x = 0; x < 80; ++x) {
      if (x >= 30 && x < 40) continue;  // a 10 cm gap at 1 cm spacing
      c.points.emplace_back(1000.0 + x * 0.01, 2000.0 + y * 0.01, 300.0 + 0.001 * ((x * 7 + y * 3) % 5));
    }
  c.points.push_back(c.points[5]);  // a duplicate
  c.points.emplace_back(std::nan(""), 0.0, 0.0);
  auto m = tr::triangulate_cloud(c, {});
  ASSERT_TRUE(m) << m.error().describe();
  EXPECT_EQ(m->point_vertex.back(), -1);                 // the NaN point has no vertex
  EXPECT_EQ(m->point_vertex[c.size() - 2], m->point_vertex[5]);  // the duplicate shares one
  for (const auto& f : m->faces) {
    for (int k = 0; k < 3; ++k) {
      const double l = (m->vertices[f[static_cast<std::size_t>(k)]] - m->vertices[f[static_cast<std::size_t>((k + 1) % 3)]]).norm();
      ASSERT_LT(l, m->max_edge_m + 1e-12);
    }
  }
  EXPECT_NEAR(m->median_edge_m, 0.01, 0.002);
  // Two grids of 30 x 60 and 40 x 60 points: at least 2 (n - 1)(m - 1) triangles each (slivers along
  // the straight outlines come on top), and none across the gap.
  EXPECT_GE(m->faces.size(), 2u * 29 * 59 + 2u * 39 * 59);
  for (const auto& f : m->faces) {
    int left = 0;
    for (auto v : f) left += (m->vertices[v] + m->frame.origin).x() < 1000.0 + 0.295;
    ASSERT_TRUE(left == 0 || left == 3);
  }
  EXPECT_GT(m->dropped_faces, 0u);
}

TEST(Triangulation, RefusesTooFewOrCollinearPoints) {
  PointCloud two;
  two.points = {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 0, 0)};
  auto r = tr::triangulate_cloud(two, {});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::invalid_argument);
  PointCloud line;
  for (int i = 0; i < 50; ++i) line.points.emplace_back(i * 0.1, 2 * i * 0.1, 0.5);
  r = tr::triangulate_cloud(line, {});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("collinear"), std::string::npos) << r.error().message;
}

TEST(Unwrap, ANearPlanarFaceIsProjectedAndACurvedOneGoesThroughLscm) {
  auto s = slope(21);
  auto flat = tr::triangulate_cloud(s.cloud, {});
  ASSERT_TRUE(flat);
  auto uv = tr::unwrap(*flat, {});
  ASSERT_TRUE(uv) << uv.error().describe();
  EXPECT_EQ(uv->method, "planar");
  EXPECT_LT(uv->distortion.area_ratio_mean, 1.5);
  EXPECT_EQ(uv->distortion.flipped_faces, 0u);

  auto curved = tr::triangulate_cloud(half_cylinder(), {});
  ASSERT_TRUE(curved);
  auto cuv = tr::unwrap(*curved, {});
  ASSERT_TRUE(cuv) << cuv.error().describe();
  EXPECT_EQ(cuv->method, "lscm");
  EXPECT_EQ(cuv->distortion.flipped_faces, 0u);
  EXPECT_LT(cuv->distortion.conformal_mean, 1.1);     // a cylinder unrolls without shearing
  EXPECT_LT(cuv->distortion.area_ratio_p95, 1.3);     // and nearly without stretching
  // Planar would have squashed the flanks: compare with what it measures.
  std::vector<Eigen::Vector2d> planar;
  for (const auto& v : curved->vertices) planar.emplace_back(v.dot(curved->frame.e1), v.dot(curved->frame.e2));
  EXPECT_GT(tr::measure_distortion(*curved, planar).area_ratio_p95, 3.0);
}

TEST(Unwrap, AClosedSurfaceIsCutToADiskAndOneWithAHoleThroughItIsRefused) {
  auto m = tr::work_mesh_from(sphere(24, 48));
  ASSERT_TRUE(m);
  auto uv = tr::unwrap(*m, {tr::UnwrapMethod::lscm, 1.5});
  ASSERT_TRUE(uv) << uv.error().describe();
  EXPECT_GT(uv->cut_edges, 0u);
  EXPECT_EQ(uv->distortion.flipped_faces, 0u);

  auto t = tr::work_mesh_from(torus(40, 16));
  ASSERT_TRUE(t);
  auto tuv = tr::unwrap(*t, {tr::UnwrapMethod::lscm, 1.5});
  ASSERT_FALSE(tuv);
  EXPECT_EQ(tuv.error().code, Errc::invalid_argument);
  EXPECT_NE(tuv.error().message.find("genus 1"), std::string::npos) << tuv.error().message;
}

TEST(Unwrap, AMeshThatIsNotAManifoldIsRefused) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}};
  m.faces = {{0, 1, 2}, {1, 0, 3}, {0, 1, 4}};  // one edge, three faces
  auto w = tr::work_mesh_from(m);
  ASSERT_TRUE(w);
  auto uv = tr::unwrap(*w, {tr::UnwrapMethod::lscm, 1.5});
  ASSERT_FALSE(uv);
  EXPECT_NE(uv.error().message.find("not a manifold"), std::string::npos) << uv.error().message;
}

// ----------------------------------------------------------------------------- the whole pipeline

TEST(Traces, TextureAndNormalMapsFindTheCreasesAndTheColourOnlyTraces) {
  auto s = slope(7);
  auto p = fast_params();
  for (double u : {-2.5, 0.0, 2.5})
    for (double v : {-1.5, 1.5}) p.control_points.push_back({"", s.scene->surface_at(u, v).position});
  auto r = tr::extract_traces(s.cloud, p);
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_FALSE(r->geometry_only);
  EXPECT_EQ(r->uv.method, "planar");
  const auto detected = lines_of(*r);
  const auto crease = tr::compare_traces(detected, truth(*s.scene, 0), 0.03);
  const auto colour = tr::compare_traces(detected, truth(*s.scene, 1), 0.03);
  const auto all = tr::compare_traces(detected, truth(*s.scene, 2), 0.03);
  EXPECT_GE(crease.recall(), 0.85) << "crease recall";
  EXPECT_GE(colour.recall(), 0.80) << "colour-only recall";
  EXPECT_GE(all.precision(), 0.85) << "precision";
  // Eq. 8 through UV, the pixel grid and the triangle buffer: well inside a pixel.
  ASSERT_EQ(r->control.size(), 6u);
  for (const auto& c : r->control) {
    EXPECT_LT(c.error_m, 0.005);
    EXPECT_NEAR(c.error_eq8_m, c.error_m / std::sqrt(3.0), 1e-12);
  }
  // Every trace point is in the input's (georeferenced) frame, on the face.
  for (const auto& t : r->traces) {
    for (const auto& q : t.points) {
      const Eigen::Vector2d fc = s.scene->face_coordinates(q);
      ASSERT_LT(std::abs(fc.x()), 3.6);
      ASSERT_LT((s.scene->surface_at(fc.x(), fc.y()).position - q).norm(), 0.05);
    }
  }
  // Eq. 7 by hand: trace lengths projected on the plane normal to the mean normal, over the projected area.
  const Eigen::Vector3d n = r->density.normal;
  double L = 0;
  for (const auto& t : r->traces)
    for (std::size_t i = 1; i < t.points.size(); ++i) {
      const Eigen::Vector3d d = t.points[i] - t.points[i - 1];
      L += (d - d.dot(n) * n).norm();
    }
  EXPECT_NEAR(r->density.projected_length_m, L, 1e-9);
  // The face is 7 x 4.5 m; the scan misses the outline's fringe and what steep facets hide.
  EXPECT_GT(r->density.projected_area_m2, 0.9 * 7.0 * 4.5);
  EXPECT_LT(r->density.projected_area_m2, 1.02 * 7.0 * 4.5);
  EXPECT_NEAR(r->density.f_per_m, L / r->density.projected_area_m2, 1e-12);
}

TEST(Traces, TheGeometryOnlyVariantMissesTheColourOnlyTraces) {
  auto s = slope(7);
  auto p = fast_params();
  p.geometry_only = true;
  auto r = tr::extract_traces(s.cloud, p);
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_TRUE(r->geometry_only);
  EXPECT_EQ(r->fusion.texture_kept.size() + r->fusion.texture_dropped.size(), 0u);
  const auto detected = lines_of(*r);
  EXPECT_GE(tr::compare_traces(detected, truth(*s.scene, 0), 0.03).recall(), 0.85);
  EXPECT_LT(tr::compare_traces(detected, truth(*s.scene, 1), 0.03).recall(), 0.2);
}

TEST(Traces, ACloudWithoutColourRunsGeometryOnlyAndSaysWhy) {
  auto s = slope(8);
  s.cloud.colors.clear();
  auto r = tr::extract_traces(s.cloud, fast_params());
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_TRUE(r->geometry_only);
  EXPECT_NE(r->geometry_only_reason.find("no colour"), std::string::npos);
  EXPECT_EQ(r->report["mode"], "geometry-only");
  EXPECT_FALSE(r->traces.empty());
}

TEST(Traces, AMeshOfTheSameFaceGivesTheSameTraces) {
  auto s = slope(9);
  auto m = tr::triangulate_cloud(s.cloud, {});
  ASSERT_TRUE(m);
  TriangleMesh mesh;
  for (const auto& v : m->vertices) mesh.vertices.push_back(v + m->frame.origin);
  mesh.faces = m->faces;
  mesh.colors = m->colours;
  auto from_mesh = tr::extract_traces(mesh, fast_params());
  ASSERT_TRUE(from_mesh) << from_mesh.error().describe();
  EXPECT_EQ(from_mesh->input_kind, "mesh");
  const auto detected = lines_of(*from_mesh);
  EXPECT_GE(tr::compare_traces(detected, truth(*s.scene, 0), 0.03).recall(), 0.85);
  EXPECT_GE(tr::compare_traces(detected, truth(*s.scene, 1), 0.03).recall(), 0.8);
}

TEST(Traces, AnImageThatWouldNotFitIsRefusedBeforeAnythingIsAllocated) {
  auto r = tr::check_image_size(40000, 1ULL << 30);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::invalid_argument);
  EXPECT_NE(r.error().message.find("--image-size 40000"), std::string::npos) << r.error().message;
  EXPECT_FALSE(tr::check_image_size(100000, 0));  // beyond any 32-bit pixel index
  EXPECT_FALSE(tr::check_image_size(8, 0));
  EXPECT_TRUE(tr::check_image_size(4096, 0));
  // The pipeline checks the real map size against the limit after the unwrap, before the maps.
  auto s = slope(10);
  auto p = fast_params();
  p.memory_limit_bytes = 100ULL << 20;
  const auto before = lithoscan::peak_rss_bytes();
  auto t = tr::extract_traces(s.cloud, p);
  ASSERT_FALSE(t);
  EXPECT_NE(t.error().message.find("choose a smaller --image-size"), std::string::npos) << t.error().message;
  EXPECT_LT(lithoscan::peak_rss_bytes() - before, 200ULL << 20);
}

TEST(Traces, TheExtractorTakesSectorsAndWritesEveryOutput) {
  auto s = slope(12);
  tr::TraceExtractor consumer(fast_params());
  constexpr std::size_t kChunk = 20000;
  for (std::size_t b = 0, k = 0; b < s.cloud.size(); b += kChunk, ++k) {
    PointSector sector;
    sector.index = static_cast<std::uint32_t>(k);
    const auto e = std::min(s.cloud.size(), b + kChunk);
    sector.points.points.assign(s.cloud.points.begin() + static_cast<std::ptrdiff_t>(b), s.cloud.points.begin() + static_cast<std::ptrdiff_t>(e));
    sector.points.colors.assign(s.cloud.colors.begin() + static_cast<std::ptrdiff_t>(b), s.cloud.colors.begin() + static_cast<std::ptrdiff_t>(e));
    ASSERT_TRUE(consumer.consume(sector));
  }
  EXPECT_EQ(consumer.points(), s.cloud.size());
  test::TempDir dir;
  std::vector<std::string> stages;
  auto out = consumer.finish(dir.path(), [&](const processing::StageProgress& p) {
    if (p.fraction == 0.0) stages.push_back(p.stage);
  });
  ASSERT_TRUE(out) << out.error().describe();
  for (const char* f : {"traces.csv", "traces.ply", "traces-on-cloud.ply", "texture.png", "normal.png", "edges-texture.png",
                        "edges-normal.png", "edges-fused.png", "report.json"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / f)) << f;
  }
  EXPECT_EQ(stages.front(), "triangulate");
  auto csv = read_file(dir / "traces.csv");
  ASSERT_TRUE(csv);
  EXPECT_EQ(csv->rfind("trace_id,seq,x,y,z,source\n", 0), 0u);
  EXPECT_NE(csv->find(",texture\n"), std::string::npos);
  EXPECT_NE(csv->find(",normal\n"), std::string::npos);
  auto lines = formats::read_ply(dir / "traces.ply");
  ASSERT_TRUE(lines);
  EXPECT_GT(lines->edges.size(), 0u);
  EXPECT_NE(std::find(lines->comments.begin(), lines->comments.end(), "unit: m"), lines->comments.end());
  auto marked = formats::read_ply(dir / "traces-on-cloud.ply");
  ASSERT_TRUE(marked);
  ASSERT_EQ(marked->vertices.size(), s.cloud.size());
  const auto& flag = marked->vertices.scalars.at("trace");
  EXPECT_GT(std::count_if(flag.begin(), flag.end(), [](float f) { return f > 0; }), 100);
  EXPECT_LT((marked->vertices.points[0] - s.cloud.points[0]).norm(), 1e-6);  // survey coordinates kept in double
  const auto report = nlohmann::json::parse(*read_file(dir / "report.json"));
  EXPECT_EQ(report["unit"], "m");
  EXPECT_EQ(report["traces"]["count"], out->report["traces"]["count"]);
  for (const char* k : {"triangulate", "unwrap", "rasterize", "rgf_texture", "edges_texture", "rgf_normal", "edges_normal", "outputs", "total"}) {
    EXPECT_TRUE(report["timings_s"].contains(k)) << k;
  }
  EXPECT_GT(report["area_density"]["f_per_m"].get<double>(), 0.0);
  EXPECT_TRUE(report["unwrap"]["distortion"].contains("conformal_mean"));
  EXPECT_TRUE(report["control_points"].is_null());
}

TEST(Traces, TheRealPhotogrammetricRockPatchRuns) {
  // riccarl/JFM's test patch (CC0, tests/data/PROVENANCE.md): 1,133 coloured points of a rock face in
  // UTM coordinates, about 7 x 11 x 9 m, so about 30 cm between points.
  auto loaded = formats::read_point_cloud(test::source_dir() / "tests/data/jfm_test_rockmass_xyzrgb.txt");
  ASSERT_TRUE(loaded) << loaded.error().describe();
  ASSERT_EQ(loaded->cloud.size(), 1133u);
  ASSERT_TRUE(loaded->cloud.has_colors());
  auto p = fast_params();
  p.raster.image_size = 1024;
  p.min_trace_length_m = 0.5;
  // Control points: six of the cloud's own points, spread over it.
  for (std::size_t i = 0; i < 6; ++i) p.control_points.push_back({fmt::format("Pt{}", i + 1), loaded->cloud.points[i * 180 + 7]});
  auto r = tr::extract_traces(loaded->cloud, p);
  ASSERT_TRUE(r) << r.error().describe();
  EXPECT_FALSE(r->geometry_only);
  EXPECT_EQ(r->mesh.frame.origin.x() > 662000.0, true);  // the origin was subtracted, not lost
  EXPECT_GT(r->mesh.faces.size(), 1500u);
  // A cloud point is a mesh vertex: the error is the pixel grid's alone (a point on the outline goes to
  // the nearest covered pixel, up to two pixels away, stretched where the face is steep).
  ASSERT_EQ(r->control.size(), 6u);
  for (const auto& c : r->control) {
    EXPECT_LT(c.surface_distance_m, 1e-6);
    EXPECT_LT(c.error_m, 3 * r->raster.pixel_m);
  }
  for (const auto& t : r->traces) {
    EXPECT_GE(t.length_m, 0.5);
    for (const auto& q : t.points) {
      EXPECT_GT(q.x(), 662600.0);
      EXPECT_LT(q.x(), 662620.0);
    }
  }
  test::TempDir dir;
  ASSERT_TRUE(tr::write_trace_outputs(*r, loaded->cloud, dir.path()));
  const auto report = nlohmann::json::parse(*read_file(dir / "report.json"));
  EXPECT_EQ(report["input"]["points"], 1133);
  EXPECT_LT(report["control_points"]["rms_eq8_m"].get<double>(), 0.01);  // the paper's "within 1 cm"
}
