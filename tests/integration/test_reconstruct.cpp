// SPDX-License-Identifier: GPL-3.0-or-later
// The confocal reconstruction as the daemon drives it (StackReconstructor fed slice by slice from the
// simulated microscope's imaging model) and the CGAL mesh operations it relies on, checked against the
// simulator's analytic ground truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/hal/optics.hpp"
#include "lithoscan/processing/cgal.hpp"
#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/simulators/confocal/imaging.hpp"
#include "lithoscan/simulators/confocal/phantom.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

constexpr double kPi = 3.14159265358979323846;

// A small stack of the simulated confocal (20x / 0.5, 488 nm, the default photon levels) and its truth.
struct SimStack {
  std::vector<Frame> frames;
  PoreModel truth;
  VoxelSize voxel;
};

SimStack simulate(std::uint32_t side, std::uint32_t slices, double pixel_um, double z_step_um = 1.0, std::uint64_t seed = 11) {
  sim::PhantomParams pp;
  pp.seed = seed;
  pp.size_um = {700.0, 700.0, 150.0};
  sim::RockPhantom phantom(pp);
  phantom.index_for_imaging(sim::kImagingPadding);
  SimStack s;
  s.voxel = {pixel_um, pixel_um, z_step_um};
  const Eigen::Vector3d origin(150.0, 150.0, 0.0);
  for (std::uint32_t z = 0; z < slices; ++z) {
    sim::ImagingParams ip;
    ip.width = ip.height = side;
    ip.pixel_x_um = ip.pixel_y_um = pixel_um;
    ip.origin_um = origin;
    ip.z_um = z * z_step_um;
    ip.slice_index = static_cast<std::int32_t>(z);
    ip.lateral_sigma_um = hal::fwhm_to_sigma(hal::lateral_fwhm_um(488.0, 0.5));
    ip.axial_sigma_um = hal::fwhm_to_sigma(hal::axial_fwhm_um(488.0, 0.5, 1.0));
    ip.seed = seed;
    Frame f = sim::render_slice(phantom, ip, {{sim::ChannelKind::fluorescence, "fluorescence", 0, 1.0, 0}}).front();
    s.frames.push_back(std::move(f));
  }
  const Eigen::Vector3d extent((side - 1) * pixel_um, (side - 1) * pixel_um, (slices - 1) * z_step_um);
  s.truth = phantom.truth_in_box(origin, origin + extent, origin, 1.0);
  return s;
}

const SimStack& stack20x() {
  static const SimStack s = simulate(200, 40, 777.8174593052022 / 512.0);
  return s;
}

Result<processing::Outputs> reconstruct(const SimStack& s, processing::confocal::ReconstructParams p, const std::filesystem::path& out) {
  p.voxel = s.voxel;
  processing::confocal::StackReconstructor rec(p);
  for (std::uint32_t i = 0; i < s.frames.size(); ++i) {
    auto r = rec.consume(s.frames[i], i);
    if (!r) return fail(r.error());
  }
  return rec.finish(out, {});
}

// The mesh.ply bytes of a reconstruction of `s` into `out` (empty when it failed), preview off.
std::string model_bytes(const SimStack& s, processing::confocal::ReconstructParams p, const std::filesystem::path& out) {
  p.preview = false;
  if (!reconstruct(s, p, out)) return {};
  auto bytes = read_file(out / "mesh.ply");
  return bytes ? *bytes : std::string{};
}

TriangleMesh sphere_mesh(const Eigen::Vector3d& c, double r, std::uint32_t n) {
  std::vector<float> v(std::size_t{n} * n * n);
  for (std::uint32_t z = 0; z < n; ++z)
    for (std::uint32_t y = 0; y < n; ++y)
      for (std::uint32_t x = 0; x < n; ++x) v[(std::size_t{z} * n + y) * n + x] = static_cast<float>(r - (Eigen::Vector3d(x, y, z) - c).norm());
  return processing::mesh::marching_cubes(v, n, n, n, {1, 1, 1}, 0.0f);
}

}  // namespace

TEST(Reconstruct, ASimulatedStackComesOutWithinTheAccuracyTargets) {
  test::TempDir dir;
  const auto& s = stack20x();
  const auto truth_file = dir / "truth.json";
  ASSERT_TRUE(s.truth.save_json(truth_file));
  processing::confocal::ReconstructParams p;
  p.truth = truth_file;
  auto out = reconstruct(s, p, dir / "model");
  ASSERT_TRUE(out) << out.error().message;
  const auto& r = out->report;
  const auto& m = r["metrics"];
  // The targets at 20x / 0.5 and the default photon levels (tau = 1 um, GE <= half a lateral voxel).
  EXPECT_GE(m["RA"].get<double>(), 0.97);
  EXPECT_GE(m["MC"].get<double>(), 0.97);
  EXPECT_GE(m["f_score"].get<double>(), 0.97);
  EXPECT_LE(m["GE_um"].get<double>(), 0.5 * s.voxel.x_um);
  // Inside the volume the marching-cubes surface is closed: its only boundaries are cuts by the volume.
  EXPECT_EQ(r["quality"]["non_manifold_edges"].get<int>(), 0);
  EXPECT_EQ(r["holes"]["holes_before"].get<int>(), 0);
  EXPECT_GT(r["holes"]["volume_cuts"].get<int>(), 0);
  // The porosity of the segmentation is near the truth's.
  EXPECT_NEAR(r["segmentation"]["porosity"].get<double>(), s.truth.porosity(2.0), 0.03);
  // Every stage is timed and PT adds them up.
  double sum = 0;
  for (const auto& st : r["stages"]) sum += st["seconds"].get<double>();
  EXPECT_NEAR(r["PT_s"].get<double>(), sum, 1e-9);
  // The files: a binary PLY in micrometres with normals and colours, a preview, the report.
  auto ply = formats::read_ply(dir / "model/mesh.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  EXPECT_EQ(ply->vertices.unit, "um");
  EXPECT_TRUE(ply->vertices.has_normals());
  EXPECT_TRUE(ply->vertices.has_colors());
  EXPECT_EQ(ply->faces.size(), r["counts"]["faces"].get<std::size_t>());
  EXPECT_TRUE(std::filesystem::exists(dir / "model/preview.png"));
  auto rep = nlohmann::json::parse(read_file(dir / "model/report.json").value());
  EXPECT_EQ(rep["unit"], "um");
}

// The texture is read from the copies of the raw slices the reconstructor keeps (core's FrameStore):
// each vertex's grey is the trilinear value of the slices given, `offset_um` out along its normal,
// mapped from the report's range to 0..255. Recomputed here from the test's own frames.
TEST(Reconstruct, TheTextureIsTheTrilinearGreyOfTheSlicesGivenOutAlongEachNormal) {
  test::TempDir dir;
  const auto& s = stack20x();
  processing::confocal::ReconstructParams p;
  p.preview = false;
  auto out = reconstruct(s, p, dir / "model");
  ASSERT_TRUE(out) << out.error().message;
  const nlohmann::json* texture = nullptr;
  for (const auto& st : out->report["stages"]) {
    if (st["name"] == "texture") texture = &st;
  }
  ASSERT_NE(texture, nullptr);
  const double off = (*texture)["offset_um"].get<double>();
  const double lo = (*texture)["range"][0].get<double>(), hi = (*texture)["range"][1].get<double>();
  ASSERT_GT(off, 0.0);
  ASSERT_GT(hi, lo);
  auto ply = formats::read_ply(dir / "model/mesh.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  const auto& v = ply->vertices;
  ASSERT_TRUE(v.has_normals() && v.has_colors());
  const std::size_t w = s.frames[0].width(), h = s.frames[0].height(), d = s.frames.size();
  std::size_t same = 0, near = 0, bright = 0;
  for (std::size_t i = 0; i < v.size(); ++i) {
    const Eigen::Vector3d q = v.points[i] + off * v.normals[i].cast<double>();
    const double gx = std::clamp(q.x() / s.voxel.x_um, 0.0, w - 1.0), gy = std::clamp(q.y() / s.voxel.y_um, 0.0, h - 1.0),
                 gz = std::clamp(q.z() / s.voxel.z_um, 0.0, d - 1.0);
    const auto x0 = std::min<std::size_t>(static_cast<std::size_t>(gx), w - 2), y0 = std::min<std::size_t>(static_cast<std::size_t>(gy), h - 2),
               z0 = std::min<std::size_t>(static_cast<std::size_t>(gz), d - 2);
    const double fx = gx - x0, fy = gy - y0, fz = gz - z0;
    double value = 0;
    for (std::size_t k = 0; k < 2; ++k) {
      const Frame& f = s.frames[z0 + k];
      auto at = [&](std::size_t x, std::size_t y) { return f.at(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y)); };
      const double plane = (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) + fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
      value += (k ? fz : 1 - fz) * plane;
    }
    const int expected = static_cast<int>(std::clamp((value - lo) / (hi - lo) * 255.0, 0.0, 255.0));
    const int got = v.colors[i][0];
    EXPECT_EQ(v.colors[i][1], got);
    EXPECT_EQ(v.colors[i][2], got);
    same += got == expected;
    near += std::abs(got - expected) <= 1;
    bright += got > 0;
  }
  // The file's positions and normals are floats, the model's were doubles: a value on a grey level's edge
  // may fall one level apart.
  EXPECT_GE(static_cast<double>(same), 0.999 * static_cast<double>(v.size()));
  EXPECT_EQ(near, v.size());
  EXPECT_GT(bright, v.size() / 2);  // the texture is not black: the slices were read
}

TEST(Reconstruct, TheReportSaysWhereThePeakMemoryCameFrom) {
  test::TempDir dir;
  processing::confocal::ReconstructParams p;
  p.preview = false;
  auto out = reconstruct(stack20x(), p, dir / "model");
  ASSERT_TRUE(out) << out.error().message;
  const auto& r = out->report;
  // The process's high-water mark: at the last slice, after the clean-up, after each stage, at the end.
  // It does not fall, but the kernel's per-CPU counters make each reading approximate by a few pages
  // (the same figure as /usr/bin/time's maximum): hence the slack.
  constexpr std::uint64_t kSlack = std::uint64_t{4} << 20;
  const auto at_last = r["streaming"]["peak_rss_bytes"]["at_last_slice"].get<std::uint64_t>();
  const auto after_clean_up = r["streaming"]["peak_rss_bytes"]["after_clean_up"].get<std::uint64_t>();
  const auto end = r["memory"]["peak_rss_bytes"].get<std::uint64_t>();
  EXPECT_GT(at_last, std::uint64_t{1} << 20);
  EXPECT_GE(after_clean_up + kSlack, at_last);
  std::uint64_t before = 0;
  for (const auto& st : r["stages"]) {
    const auto peak = st["peak_rss_bytes"].get<std::uint64_t>();
    EXPECT_GE(peak + kSlack, before) << st["name"];
    EXPECT_LE(peak, end + kSlack) << st["name"];
    before = peak;
  }
  EXPECT_GE(r["streaming"]["finish_parts"]["heap_trim_s"].get<double>(), 0.0);
}

TEST(Reconstruct, OnePlainOtsuThresholdForTheStackIsWorseThanTheAdaptiveDefault) {
  test::TempDir dir;
  const auto& s = stack20x();
  const auto truth_file = dir / "truth.json";
  ASSERT_TRUE(s.truth.save_json(truth_file));
  processing::confocal::ReconstructParams base;
  base.truth = truth_file;
  base.optimize = false;
  base.texture = false;
  base.preview = false;
  auto adaptive = reconstruct(s, base, dir / "a");
  auto otsu_params = base;
  otsu_params.segment.method = processing::image::SegmentMethod::global_otsu;
  otsu_params.z_mean = 1;
  auto otsu = reconstruct(s, otsu_params, dir / "o");
  ASSERT_TRUE(adaptive && otsu);
  EXPECT_GT(adaptive->report["metrics"]["f_score"].get<double>(), otsu->report["metrics"]["f_score"].get<double>());
  EXPECT_LT(adaptive->report["metrics"]["GE_um"].get<double>(), otsu->report["metrics"]["GE_um"].get<double>());
}

TEST(Reconstruct, GreedyProjectionGivesAPlausibleSurfaceOfTheSamePores) {
  test::TempDir dir;
  const auto& s = stack20x();
  const auto truth_file = dir / "truth.json";
  ASSERT_TRUE(s.truth.save_json(truth_file));
  processing::confocal::ReconstructParams p;
  p.truth = truth_file;
  p.method = processing::confocal::SurfaceMethod::gp3;
  p.holes.weights = processing::mesh::HoleWeights::paper;
  auto out = reconstruct(s, p, dir / "g");
  ASSERT_TRUE(out) << out.error().message;
  const auto& m = out->report["metrics"];
  EXPECT_GT(m["precision"].get<double>(), 0.9);
  EXPECT_GT(m["recall"].get<double>(), 0.7);
  EXPECT_GT(out->report["holes"]["filled"].get<int>(), 0);
  EXPECT_EQ(out->report["method"], "gp3");
}

TEST(Reconstruct, SlicesOutOfOrderOrOfAnotherSizeAreRefused) {
  const auto& s = stack20x();
  processing::confocal::ReconstructParams p;
  p.voxel = s.voxel;
  processing::confocal::StackReconstructor rec(p);
  ASSERT_TRUE(rec.consume(s.frames[0], 0));
  auto gap = rec.consume(s.frames[2], 2);
  ASSERT_FALSE(gap);
  EXPECT_NE(gap.error().message.find("in order"), std::string::npos);
  auto other = rec.consume(Frame::allocate(50, 50, PixelType::u8), 1);
  ASSERT_FALSE(other);
  EXPECT_EQ(other.error().code, Errc::invalid_argument);
  Frame truncated = s.frames[1];
  truncated.truncate(100);
  EXPECT_FALSE(rec.consume(truncated, 1));
  // Starting again from slice 0 is a resumption, not an error.
  EXPECT_TRUE(rec.consume(s.frames[0], 0));
  EXPECT_EQ(rec.slices(), 1u);
}

TEST(Reconstruct, StartingAgainFromSliceZeroWhileTheSurfaceThreadRunsGivesTheModelOfOnePass) {
  // The marching cubes and the optimiser run on their own thread; a resumption from slice 0 midway must
  // stop it and start clean, and the model must not depend on how the two threads were interleaved.
  const auto& s = stack20x();
  test::TempDir dir;
  processing::confocal::ReconstructParams p;
  const std::string once = model_bytes(s, p, dir / "once");
  p.preview = false;
  p.voxel = s.voxel;
  processing::confocal::StackReconstructor rec(p);
  for (std::uint32_t i = 0; i < s.frames.size() / 2; ++i) ASSERT_TRUE(rec.consume(s.frames[i], i));
  for (std::uint32_t i = 0; i < s.frames.size(); ++i) ASSERT_TRUE(rec.consume(s.frames[i], i));
  ASSERT_TRUE(rec.finish(dir / "again", {}));
  const auto again = read_file(dir / "again/mesh.ply");
  ASSERT_TRUE(again);
  EXPECT_GT(once.size(), 10000u);
  EXPECT_TRUE(once == *again) << "the model of a resumed stream differs from that of one pass";
  // The report says what the surface thread did.
  const auto rep = nlohmann::json::parse(read_file(dir / "again/report.json").value());
  EXPECT_GT(rep["streaming"]["surface_thread_s"].get<double>(), 0.0);
  EXPECT_LE(rep["streaming"]["surface_queue"]["high_water"].get<std::size_t>(), rep["streaming"]["surface_queue"]["capacity"].get<std::size_t>());
}

TEST(Reconstruct, TheExpectedSliceCountOnlyReservesRoomAndAWrongOneChangesNothing) {
  // expected_slices makes the mesh's arrays reserved once 16 slabs are in: the model must be the same
  // with the true count, with one too small (the arrays then grow again past the reservation) and
  // without a count.
  const auto& s = stack20x();
  test::TempDir dir;
  processing::confocal::ReconstructParams p;
  const std::string none = model_bytes(s, p, dir / "none");
  ASSERT_GT(none.size(), 10000u);
  for (const std::uint32_t expected : {static_cast<std::uint32_t>(s.frames.size()), 18u}) {
    p.expected_slices = expected;
    EXPECT_TRUE(model_bytes(s, p, dir / ("expected-" + std::to_string(expected))) == none)
        << "expected_slices " << expected << " changed the model";
  }
}

TEST(Reconstruct, BadStacksFailWithoutWritingAnything) {
  test::TempDir dir;
  struct Case {
    const char* what;
    std::vector<Frame> frames;
    const char* words;
  };
  auto flat = [](std::uint8_t v, int n) {
    std::vector<Frame> out;
    for (int i = 0; i < n; ++i) {
      Frame f = Frame::allocate(32, 32, PixelType::u8);
      std::fill(f.mutable_pixels8().begin(), f.mutable_pixels8().end(), v);
      out.push_back(f);
    }
    return out;
  };
  std::vector<Case> cases;
  cases.push_back({"one slice", {stack20x().frames[0]}, "one slice"});
  cases.push_back({"black", flat(0, 4), "black"});
  cases.push_back({"saturated", flat(255, 4), "saturated"});
  cases.push_back({"flat", flat(40, 4), "no contrast"});
  for (const auto& c : cases) {
    processing::confocal::ReconstructParams p;
    p.voxel = VoxelSize{1, 1, 1};
    processing::confocal::StackReconstructor rec(p);
    for (std::uint32_t i = 0; i < c.frames.size(); ++i) ASSERT_TRUE(rec.consume(c.frames[i], i)) << c.what;
    auto r = rec.finish(dir / c.what, {});
    ASSERT_FALSE(r) << c.what;
    EXPECT_EQ(exit_code(r.error().code), 2) << c.what;
    EXPECT_NE(r.error().message.find(c.words), std::string::npos) << c.what << ": " << r.error().message;
    EXPECT_FALSE(std::filesystem::exists(dir / c.what)) << c.what;
  }
}

TEST(MeshCgal, HoleFillingClosesAPunchedSphereAndLeavesVolumeCutsAndLargeHolesOpen) {
  const Eigen::Vector3d c(15.2, 15.1, 14.9);
  for (auto weights : {processing::mesh::HoleWeights::cgal, processing::mesh::HoleWeights::paper}) {
    auto m = sphere_mesh(c, 10.0, 32);
    // Punch a small hole at the top and a large one at the bottom.
    std::erase_if(m.faces, [&](const std::array<std::uint32_t, 3>& f) {
      const Eigen::Vector3d g = (m.vertices[f[0]] + m.vertices[f[1]] + m.vertices[f[2]]) / 3.0;
      const Eigen::Vector3d d = (g - c).normalized();
      return d.z() > 0.97 || d.z() < -0.7;
    });
    processing::mesh::HoleFillParams p;
    p.max_boundary_edges = 60;
    p.weights = weights;
    auto rep = processing::mesh::fill_holes(m, p);
    ASSERT_TRUE(rep) << rep.error().message;
    EXPECT_EQ(rep->holes, 2u);
    EXPECT_EQ(rep->filled, 1u);
    EXPECT_EQ(rep->left_open, 1u);
    const auto q = processing::mesh::measure_quality(m);
    EXPECT_EQ(q.boundary_loops, 1u);
    EXPECT_EQ(q.edges.non_manifold, 0u);
    // The patch follows the sphere (fairing or the weighted tangent planes), not a flat lid far inside.
    double worst = 0;
    for (std::size_t f = 0; f < m.faces.size(); ++f) {
      if (!rep->patch_faces[f]) continue;
      for (auto v : m.faces[f]) worst = std::max(worst, std::fabs((m.vertices[v] - c).norm() - 10.0));
    }
    EXPECT_LT(worst, 0.5) << (weights == processing::mesh::HoleWeights::paper ? "paper" : "cgal");
  }
  // The same holes on the faces of the volume are cuts, not holes.
  auto m = sphere_mesh(c, 10.0, 32);
  std::erase_if(m.faces, [&](const std::array<std::uint32_t, 3>& f) { return m.vertices[f[0]].z() > c.z() + 9.5; });
  processing::mesh::HoleFillParams p;
  p.volume = Eigen::AlignedBox3d(Eigen::Vector3d::Constant(-100), Eigen::Vector3d(100, 100, c.z() + 9.5));
  p.cut_distance = 1.0;
  auto rep = processing::mesh::fill_holes(m, p);
  ASSERT_TRUE(rep);
  EXPECT_EQ(rep->volume_cuts, 1u);
  EXPECT_EQ(rep->filled, 0u);
}

TEST(MeshCgal, WholeMeshLoopSubdivisionQuadruplesTheFacesAndRemeshingRaisesTheAngles) {
  auto m = sphere_mesh({10.3, 10.1, 9.8}, 7.0, 22);
  const auto faces = m.faces.size();
  auto sub = m;
  ASSERT_TRUE(processing::mesh::loop_subdivide_all(sub, 1));
  EXPECT_EQ(sub.faces.size(), 4 * faces);
  const auto before = processing::mesh::measure_quality(m);
  ASSERT_TRUE(processing::mesh::isotropic_remesh(m, {before.mean_edge_length, 3, true}));
  const auto after = processing::mesh::measure_quality(m);
  EXPECT_GT(after.mean_min_angle_deg, before.mean_min_angle_deg + 5.0);
  EXPECT_EQ(after.edges.boundary, 0u);
  EXPECT_NEAR(after.area, 4.0 * kPi * 49.0, 0.03 * 4.0 * kPi * 49.0);
}

// The four panels of a sphere's preview: each a disc of radius 0.47 panel (the model fills 94 % of it),
// lit from the upper left; the rest the background (30), the gaps between panels 12.
// `grow`: pixels by which the lit disc is wider (a pixel that any vertex falls in is lit).
void expect_sphere_discs(const processing::confocal::Picture& pic, std::uint32_t panel, double grow) {
  constexpr std::uint32_t kGap = 4;
  ASSERT_EQ(pic.width, 2 * panel + 3 * kGap);
  ASSERT_EQ(pic.height, pic.width);
  ASSERT_EQ(pic.rgb.size(), std::size_t{pic.width} * pic.height * 3);
  auto red = [&](std::uint32_t x, std::uint32_t y) { return pic.rgb[(std::size_t{y} * pic.width + x) * 3]; };
  const double c = 0.5 * panel, radius = 0.47 * panel;
  for (std::uint32_t v = 0; v < 4; ++v) {
    SCOPED_TRACE(v);
    const std::uint32_t px = kGap + (v % 2) * (panel + kGap), py = kGap + (v / 2) * (panel + kGap);
    std::size_t lit = 0;
    double upper_left = 0, lower_right = 0;
    for (std::uint32_t y = 0; y < panel; ++y) {
      for (std::uint32_t x = 0; x < panel; ++x) {
        const auto value = red(px + x, py + y);
        if (value != 30) ++lit;
        const double dx = x + 0.5 - c, dy = y + 0.5 - c, d = std::hypot(dx, dy);
        if (d > radius + 2.0) {
          EXPECT_EQ(value, 30) << x << "," << y;
        } else if (d < radius - 2.0) {
          EXPECT_NE(value, 30) << x << "," << y;
        }
        if (std::hypot(dx + 0.43 * radius, dy + 0.43 * radius) < 0.17 * radius) upper_left += value;
        if (std::hypot(dx - 0.43 * radius, dy - 0.43 * radius) < 0.17 * radius) lower_right += value;
      }
    }
    const double area = kPi * (radius + grow) * (radius + grow);
    EXPECT_NEAR(static_cast<double>(lit), area, 0.05 * area);
    // With the light from the viewer's upper left, the top-left of the disc is brighter (in every view: the
    // oblique one turns the sphere, which looks the same from any side).
    EXPECT_GT(upper_left, 1.2 * lower_right);
    EXPECT_EQ(red(px - 1, py + panel / 2), 12);
  }
}

TEST(Preview, ASphereIsALitDiscInEachOfTheFourViews) {
  // Faces of three pixels: rasterised and flat shaded.
  const auto m = sphere_mesh({20.2, 19.9, 20.1}, 15.0, 41);
  expect_sphere_discs(processing::confocal::render_preview(m, 100), 100, 0.0);
}

TEST(Preview, FacesSmallerThanAPixelAreDrawnAsTheirVerticesWithoutGaps) {
  // Faces of 0.57 pixel on screen, with vertex normals as a reconstruction has them: drawn vertex by vertex.
  auto m = sphere_mesh({20.2, 19.9, 20.1}, 15.0, 41);
  processing::mesh::compute_vertex_normals(m);
  expect_sphere_discs(processing::confocal::render_preview(m, 18), 18, 0.5);
}
