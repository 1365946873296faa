// SPDX-License-Identifier: GPL-3.0-or-later
// `lithoscan traces` and `lithoscan scan --profile config/sim-slope.yaml` as a user runs them: files,
// exit codes, the one message bad input gets.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "slope_scene.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return "LITHOSCAN_LOG_LEVEL=warn " + test::cli_path().string(); }

struct SlopeFiles {
  std::unique_ptr<sim::SlopeScene> scene;
  std::filesystem::path cloud, truth;
};

// A 6 x 4 m slope swept from 12 m, written as a binary PLY with colours, and its truth-traces.csv.
SlopeFiles slope_files(const test::TempDir& dir, bool colour = true) {
  sim::SlopeParams p;
  p.seed = 31;
  p.width_m = 6;
  p.height_m = 4;
  p.block_size_m = 2.2;
  p.colour_traces = 6;
  p.trace_width_m = 0.03;
  p.centre = Eigen::Vector3d(662610.0, 5103320.0, 520.0);
  auto s = sim::SlopeScene::create(p);
  EXPECT_TRUE(s);
  SlopeFiles f{std::move(*s), dir / (colour ? "cloud.ply" : "cloud.xyz"), dir / "truth-traces.csv"};
  sim::SweepParams sw;
  sw.station = p.centre + 12.0 * f.scene->face_normal() + Eigen::Vector3d(0, 0, 1.0);
  sw.step_deg = 0.06;
  PointCloud c = f.scene->sweep(sw);
  c.scalars.clear();
  if (colour) {
    EXPECT_TRUE(formats::write_ply(f.cloud, c));
  } else {
    // Plain x y z text in millimetres of precision (a PCD's float32 fields could not hold survey
    // coordinates to better than 6 cm).
    std::string text;
    for (const auto& q : c.points) text += fmt::format("{:.4f} {:.4f} {:.4f}\n", q.x(), q.y(), q.z());
    test::write_text(f.cloud, text);
  }
  EXPECT_TRUE(f.scene->export_truth(dir.path()));
  return f;
}

nlohmann::json report_of(const std::filesystem::path& dir) {
  auto text = read_file(dir / "report.json");
  EXPECT_TRUE(text);
  return text ? nlohmann::json::parse(*text) : nlohmann::json{};
}

}  // namespace

TEST(TracesCli, WritesEveryOutputAndSaysWhatItWrote) {
  test::TempDir dir;
  const auto f = slope_files(dir);
  const auto cp = dir / "control.txt";
  std::string text = "name x y z\n";
  for (double u : {-2.0, 0.0, 2.0}) {
    const auto q = f.scene->surface_at(u, 0.5).position;
    text += fmt::format("CP{:.0f} {:.4f} {:.4f} {:.4f}\n", u + 3, q.x(), q.y(), q.z());
  }
  test::write_text(cp, text);
  const auto out = dir / "traces";
  auto r = test::run(cli() + " traces " + f.cloud.string() + " --out " + out.string() + " --image-size 1400 --control " + cp.string() +
                     " --truth " + f.truth.string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const char* s : {"Traces: ", "from the normal map", "from the texture map", "area density f = L / S", "control points: RMS error",
                        "recall colour", "Wrote:", "traces.csv", "report.json"}) {
    EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
  }
  EXPECT_NE(r.err.find("traces 9/9"), std::string::npos) << r.err;  // progress, one line per stage when not a terminal
  for (const char* name : {"traces.csv", "traces.ply", "traces-on-cloud.ply", "texture.png", "normal.png", "edges-texture.png",
                           "edges-normal.png", "edges-fused.png", "report.json"}) {
    EXPECT_TRUE(std::filesystem::exists(out / name)) << name;
  }
  const auto j = report_of(out);
  EXPECT_EQ(j["input"]["file"], f.cloud.string());
  EXPECT_EQ(j["mode"], "texture+normal");
  EXPECT_EQ(j["parameters"]["image_size"], 1400);
  EXPECT_EQ(j["parameters"]["canny_high"], 100.0);  // 2 x low unless given
  EXPECT_LT(j["control_points"]["rms_eq8_m"].get<double>(), 0.005);
  EXPECT_GE(j["truth"]["recall"]["crease"]["recall"].get<double>(), 0.85);
  EXPECT_GE(j["truth"]["recall"]["colour"]["recall"].get<double>(), 0.8);
  EXPECT_GE(j["truth"]["precision"].get<double>(), 0.85);
  // One trace_id per trace in report.json, rows in seq order.
  auto csv = read_file(out / "traces.csv");
  ASSERT_TRUE(csv);
  EXPECT_EQ(csv->substr(0, csv->find('\n')), "trace_id,seq,x,y,z,source");
  std::set<std::string> ids;
  std::istringstream rows(*csv);
  std::string row;
  std::getline(rows, row);
  long long last_id = -1, last_seq = -1;
  while (std::getline(rows, row)) {
    const auto c1 = row.find(','), c2 = row.find(',', c1 + 1);
    const long long id = std::stoll(row.substr(0, c1)), seq = std::stoll(row.substr(c1 + 1, c2 - c1 - 1));
    EXPECT_EQ(seq, id == last_id ? last_seq + 1 : 0) << row;
    last_id = id;
    last_seq = seq;
    ids.insert(row.substr(0, c1));
  }
  EXPECT_EQ(ids.size(), j["traces"]["count"].get<std::size_t>());
}

TEST(TracesCli, ACloudWithoutColourRunsGeometryOnlyAndSaysSo) {
  test::TempDir dir;
  const auto f = slope_files(dir, false);
  const auto out = dir / "traces";
  auto r = test::run(cli() + " traces " + f.cloud.string() + " --out " + out.string() + " --image-size 1200 --truth " + f.truth.string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("has no colour: geometry-only traces"), std::string::npos) << r.err;
  EXPECT_NE(r.out.find("geometry-only"), std::string::npos) << r.out;
  const auto j = report_of(out);
  EXPECT_EQ(j["mode"], "geometry-only");
  EXPECT_NE(j["geometry_only_reason"].get<std::string>().find("no colour"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(out / "texture.png"));
  EXPECT_FALSE(std::filesystem::exists(out / "edges-texture.png"));
  EXPECT_TRUE(std::filesystem::exists(out / "edges-normal.png"));
  EXPECT_GE(j["truth"]["recall"]["crease"]["recall"].get<double>(), 0.85);
  EXPECT_LT(j["truth"]["recall"]["colour"]["recall"].get<double>(), 0.2);  // what texture adds
}

TEST(TracesCli, AnObjMeshRunsAsAMesh) {
  test::TempDir dir;
  // A folded sheet (two planes meeting at 60 degrees along x = 0) with a dark stripe painted on one side.
  std::string obj = "# folded sheet\n";
  const int n = 60;
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i) {
      const double x = -1.0 + 2.0 * i / n, y = 2.0 * j / n, z = std::abs(x) * std::tan(30.0 * std::numbers::pi / 180.0);
      const double grey = (x > 0.45 && x < 0.5) ? 0.15 : 0.6;
      obj += fmt::format("v {:.5f} {:.5f} {:.5f} {:.3f} {:.3f} {:.3f}\n", x, y, z, grey, grey, grey);
    }
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i + 1;
      obj += fmt::format("f {} {} {} {}\n", a, a + 1, a + n + 2, a + n + 1);  // quads: fanned on reading
    }
  test::write_text(dir / "sheet.obj", obj);
  auto r = test::run(cli() + " traces " + (dir / "sheet.obj").string() + " --out " + (dir / "t").string() + " --image-size 800 --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["input"]["kind"], "mesh");
  EXPECT_EQ(j["input"]["format"], "obj");
  EXPECT_EQ(j["triangulation"]["faces"], 2 * n * n);
  EXPECT_GE(j["traces"]["by_source"]["normal"]["count"].get<int>(), 1);   // the fold
  EXPECT_GE(j["traces"]["by_source"]["texture"]["count"].get<int>(), 1);  // the stripe
}

TEST(TracesCli, BadInputExitsTwoWithOneClearMessageAndWritesNothing) {
  test::TempDir dir;
  test::write_text(dir / "empty.ply", "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n");
  test::write_text(dir / "two.xyz", "0 0 0\n1 0 0\n");
  test::write_text(dir / "line.xyz", "0 0 0\n1 1 1\n2 2 2\n3 3 3\n4 4 4\n");
  test::write_text(dir / "scan.las", "LASF");
  test::write_text(dir / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n");
  test::write_text(dir / "cp.txt", "1 2 3\n4 five 6\n");
  std::string torus = "";
  const int nu = 30, nv = 12;
  for (int i = 0; i < nu; ++i)
    for (int k = 0; k < nv; ++k) {
      const double u = 2 * std::numbers::pi * i / nu, v = 2 * std::numbers::pi * k / nv;
      torus += fmt::format("v {} {} {}\n", (2 + 0.6 * std::cos(v)) * std::cos(u), (2 + 0.6 * std::cos(v)) * std::sin(u), 0.6 * std::sin(v));
    }
  for (int i = 0; i < nu; ++i)
    for (int k = 0; k < nv; ++k) {
      auto id = [&](int a, int b) { return (a % nu) * nv + (b % nv) + 1; };
      torus += fmt::format("f {} {} {} {}\n", id(i, k), id(i + 1, k), id(i + 1, k + 1), id(i, k + 1));
    }
  test::write_text(dir / "torus.obj", torus);
  // Two sheets one above the other (a surface that overlaps itself in every projection and is not one
  // piece to unwrap): the planar map would draw both into the same pixels.
  std::string stacked;
  for (int layer = 0; layer < 2; ++layer)
    for (int j = 0; j <= 10; ++j)
      for (int i = 0; i <= 10; ++i) stacked += fmt::format("v {} {} {}\n", 0.1 * i, 0.1 * j, 0.3 * layer + 0.01 * ((i * j) % 3));
  for (int layer = 0; layer < 2; ++layer)
    for (int j = 0; j < 10; ++j)
      for (int i = 0; i < 10; ++i) {
        const int a = layer * 121 + j * 11 + i + 1;
        stacked += fmt::format("f {} {} {}\nf {} {} {}\n", a, a + 1, a + 12, a, a + 12, a + 11);
      }
  test::write_text(dir / "stacked.obj", stacked);
  const auto real = (test::source_dir() / "tests/data/jfm_test_rockmass_xyzrgb.txt").string();
  struct Case {
    std::string args;
    const char* words;
  } cases[] = {
      {(dir / "missing.ply").string(), "no such file"},
      {(dir / "empty.ply").string(), "has no points"},
      {(dir / "two.xyz").string(), "2 usable points"},
      {(dir / "line.xyz").string(), "collinear"},
      {(dir / "scan.las").string(), ".las"},
      {(dir / "bad.obj").string(), "bad.obj:4"},
      {(dir / "torus.obj").string() + " --unwrap lscm", "genus 1"},
      {(dir / "stacked.obj").string(), "overlaps itself when unwrapped"},
      {real + " --image-size 100000", "--image-size 100000 is too large"},
      {real + " --image-size 30000", "choose a smaller --image-size"},
      {real + " --image-size 8", "too small"},
      {real + " --overlap 1.5", "--overlap 1.5 is out of range"},
      {real + " --scales 1,0", "--scales: 0 is not in (0, 1]"},
      {real + " --canny-low 50 --canny-high 20", "--canny-high 20 is below --canny-low 50"},
      {real + " --unwrap cylinder", "--unwrap cylinder: expected auto, planar or lscm"},
      {real + " --control " + (dir / "cp.txt").string(), "cp.txt:2"},
      {real + " --truth " + (dir / "cp.txt").string(), "expected the header"},
  };
  for (const auto& c : cases) {
    const auto out = dir / "never";
    auto r = test::run(cli() + " traces " + c.args + " --quiet --out " + out.string());
    EXPECT_EQ(r.exit_code, 2) << c.args << ": " << r.err;
    EXPECT_NE(r.err.find(c.words), std::string::npos) << c.args << ": " << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << c.args << ": " << r.err;
    EXPECT_FALSE(std::filesystem::exists(out)) << c.args;
  }
  // --out naming a file.
  test::write_text(dir / "afile", "x");
  auto r = test::run(cli() + " traces " + real + " --quiet --out " + (dir / "afile").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("is not a folder"), std::string::npos) << r.err;
}

TEST(TracesCli, TheRealRockPatchRunsFromTheCommandLine) {
  test::TempDir dir;
  const auto real = test::source_dir() / "tests/data/jfm_test_rockmass_xyzrgb.txt";
  auto r = test::run(cli() + " traces " + real.string() + " --out " + (dir / "t").string() + " --image-size 1024 --min-trace-length 0.5");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = report_of(dir / "t");
  EXPECT_EQ(j["input"]["points"], 1133);
  EXPECT_EQ(j["input"]["format"], "txt");
  EXPECT_EQ(j["mode"], "texture+normal");
  EXPECT_GT(j["area_density"]["projected_area_m2"].get<double>(), 10.0);
  EXPECT_TRUE(std::filesystem::exists(dir / "t" / "texture.png"));
}

TEST(ScanCli, TheSlopeProfileScansAFaceWhoseTracesTheCommandFinds) {
  test::TempDir dir;
  const auto run = dir / "run";
  auto s = test::run(cli() + " scan --profile " + (test::source_dir() / "config/sim-slope.yaml").string() + " --out " + run.string());
  ASSERT_EQ(s.exit_code, 0) << s.err;
  for (const char* name : {"scan.ply", "truth-traces.csv", "truth-traces.ply", "truth-slope.json", "run.json"}) {
    EXPECT_TRUE(std::filesystem::exists(run / name)) << name;
  }
  auto loaded = formats::read_point_cloud(run / "scan.ply");
  ASSERT_TRUE(loaded);
  EXPECT_TRUE(loaded->cloud.has_colors());
  EXPECT_GT(loaded->cloud.size(), 400000u);
  // The defaults (4096 pixels: 4.9 mm here, for points 2.5 cm apart and traces 3 cm wide).
  auto t = test::run(cli() + " traces " + (run / "scan.ply").string() + " --out " + (run / "traces").string() +
                     " --quiet --json --truth " + (run / "truth-traces.csv").string());
  ASSERT_EQ(t.exit_code, 0) << t.err;
  const auto j = nlohmann::json::parse(t.out);
  EXPECT_GE(j["truth"]["recall"]["crease"]["recall"].get<double>(), 0.85);
  EXPECT_GE(j["truth"]["recall"]["colour"]["recall"].get<double>(), 0.8);
  EXPECT_GE(j["truth"]["precision"].get<double>(), 0.85);
}
