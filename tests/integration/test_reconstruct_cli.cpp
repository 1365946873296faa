// SPDX-License-Identifier: GPL-3.0-or-later
// `lithoscan reconstruct` as a user runs it: a stack from the simulated microscope with its ground truth,
// every kind of bad input (exit 2, one message, nothing left behind), and real stacks that no one here made.
#include <gtest/gtest.h>

#include <tiffio.h>

#include <algorithm>
#include <cmath>
#include <fstream>

#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/ply.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

std::string cli() { return test::cli_path().string(); }
std::filesystem::path data(const std::string& name) { return test::source_dir() / "tests/data" / name; }
std::filesystem::path shared(const std::string& name) { return test::source_dir() / "../shared/data/real" / name; }

// Pages of w x h 8-bit grey, each filled with `value` (plus a pattern when `pattern`).
void write_tiff(const std::filesystem::path& file, const std::vector<std::array<int, 3>>& pages, bool pattern = false) {
  TIFF* t = TIFFOpen(file.c_str(), "w");
  ASSERT_NE(t, nullptr);
  for (const auto& [w, h, value] : pages) {
    TIFFSetField(t, TIFFTAG_IMAGEWIDTH, w);
    TIFFSetField(t, TIFFTAG_IMAGELENGTH, h);
    TIFFSetField(t, TIFFTAG_BITSPERSAMPLE, 8);
    TIFFSetField(t, TIFFTAG_SAMPLESPERPIXEL, 1);
    TIFFSetField(t, TIFFTAG_PHOTOMETRIC, PHOTOMETRIC_MINISBLACK);
    TIFFSetField(t, TIFFTAG_PLANARCONFIG, PLANARCONFIG_CONTIG);
    TIFFSetField(t, TIFFTAG_SUBFILETYPE, FILETYPE_PAGE);
    std::vector<std::uint8_t> row(static_cast<std::size_t>(w));
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const bool disk = (x - w / 2) * (x - w / 2) + (y - h / 2) * (y - h / 2) < (w / 4) * (w / 4);
        row[static_cast<std::size_t>(x)] = static_cast<std::uint8_t>(pattern ? (disk ? 200 : 20) : value);
      }
      TIFFWriteScanline(t, row.data(), static_cast<std::uint32_t>(y), 0);
    }
    TIFFWriteDirectory(t);
  }
  TIFFClose(t);
}

// A small acquisition of the simulated microscope, made once.
const std::filesystem::path& sim_run() {
  static test::TempDir dir;
  static const std::filesystem::path run = [] {
    const auto out = dir / "run";
    auto r = test::run(cli() + " acquire --sim --time-scale 0 --objective 20x --laser 488 --format 160 --zoom 3.2 --slices 24 --out " + out.string());
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return out;
  }();
  return run;
}

void expect_bad_input(const std::string& args, const std::string& words, const std::filesystem::path& out) {
  auto r = test::run(cli() + " reconstruct " + args + " --quiet --out " + out.string());
  EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
  EXPECT_NE(r.err.find(words), std::string::npos) << args << "\n" << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_FALSE(std::filesystem::exists(out)) << args;
  // No partial model next to it either.
  for (const auto& e : std::filesystem::directory_iterator(out.parent_path())) {
    EXPECT_EQ(e.path().filename().string().find(out.filename().string() + ".partial"), std::string::npos) << e.path();
  }
}

}  // namespace

TEST(ReconstructCli, AStackWithItsTruthGivesTheModelTheReportAndTheMetrics) {
  test::TempDir dir;
  const auto out = dir / "model";
  auto r = test::run(cli() + " reconstruct " + (sim_run() / "stack.ome.tif").string() + " --truth " + (sim_run() / "truth.json").string() +
                     " --out " + out.string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const char* s : {"Reconstructed 24 slices of 160 x 160 (OME-TIFF)", "method mc", "metrics against", "RA ", "MC ", "GE ", "F-score",
                        "holes:", "mesh.ply", "report.json", "preview.png"}) {
    EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
  }
  EXPECT_NE(r.err.find("reconstruct 24/24"), std::string::npos) << r.err;  // progress
  auto ply = formats::read_ply(out / "mesh.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  EXPECT_EQ(ply->vertices.unit, "um");
  EXPECT_GT(ply->faces.size(), 1000u);
  EXPECT_TRUE(ply->vertices.has_normals() && ply->vertices.has_colors());
  const auto report = nlohmann::json::parse(read_file(out / "report.json").value());
  EXPECT_EQ(report["channel"], "fluorescence");
  EXPECT_GT(report["metrics"]["f_score"].get<double>(), 0.9);
  EXPECT_EQ(report["counts"]["faces"].get<std::size_t>(), ply->faces.size());
  // Vertices lie in the stack frame: inside [0, extent].
  const auto ext = report["stack"]["extent_um"];
  for (const auto& p : ply->vertices.points) {
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(p[i], -1e-3);
      EXPECT_LE(p[i], ext[static_cast<std::size_t>(i)].get<double>() + 1e-3);
    }
  }
  // Running again into the same folder replaces the model.
  r = test::run(cli() + " reconstruct " + (sim_run() / "stack.ome.tif").string() + " --method mc --no-optimize --quiet --out " + out.string());
  EXPECT_EQ(r.exit_code, 0) << r.err;
}

TEST(ReconstructCli, TheOtherMethodAndTheStageSwitchesAreHonoured) {
  test::TempDir dir;
  auto r = test::run(cli() + " reconstruct " + (sim_run() / "stack.ome.tif").string() +
                     " --method gp3 --channel 0 --no-holefill --no-subdivide --no-optimize --no-texture --no-preview --quiet --json --out " +
                     (dir / "g").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["method"], "gp3");
  std::vector<std::string> names;
  for (const auto& s : j["stages"]) names.push_back(s["name"]);
  EXPECT_NE(std::find(names.begin(), names.end(), "triangulation"), names.end());
  for (const char* skipped : {"hole_filling", "subdivision", "optimization", "texture"}) {
    EXPECT_EQ(std::find(names.begin(), names.end(), skipped), names.end()) << skipped;
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "g/preview.png"));
}

TEST(ReconstructCli, TheSmoothingOfNoisySlicesIsANoiseMatchedGaussianByDefaultAndABoxWhenAsked) {
  // --max-noise 0.01 is below every slice's noise, so every slice is smoothed: a box is an odd side of
  // 3 px or more, the Gaussian a sigma of a fraction of a pixel to a few.
  test::TempDir dir;
  auto smoothing_of = [&](const std::string& extra, const std::string& name) {
    auto r = test::run(cli() + " reconstruct " + (sim_run() / "stack.ome.tif").string() + " --max-noise 0.01 --no-texture --no-preview --quiet " +
                       extra + " --out " + (dir / name).string());
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return nlohmann::json::parse(read_file(dir / name / "report.json").value())["segmentation"];
  };
  const auto box = smoothing_of("--smoothing box", "box");
  const auto gauss = smoothing_of("", "gauss");
  EXPECT_EQ(box["smoothing"], "box");
  EXPECT_EQ(gauss["smoothing"], "gaussian");
  ASSERT_FALSE(box["smoothing_px_per_slice"].empty());
  ASSERT_EQ(box["smoothing_px_per_slice"].size(), gauss["smoothing_px_per_slice"].size());
  for (std::size_t i = 0; i < box["smoothing_px_per_slice"].size(); ++i) {
    const double b = box["smoothing_px_per_slice"][i], g = gauss["smoothing_px_per_slice"][i];
    EXPECT_GE(b, 3.0) << i;
    EXPECT_EQ(static_cast<int>(b) % 2, 1) << i;
    EXPECT_GT(g, 0.0) << i;
    EXPECT_LT(g, b) << i;  // a box of side b divides white noise by b; the Gaussian for that is narrower
  }
}

TEST(ReconstructCli, TheZMeanWidensWhereTheNoiseIsAboveZNoiseAndStaysFixedWhenAskedTo) {
  test::TempDir dir;
  auto segmentation_of = [&](const std::string& extra, const std::string& name) {
    auto r = test::run(cli() + " reconstruct " + (sim_run() / "stack.ome.tif").string() + " --no-texture --no-preview --quiet " + extra +
                       " --out " + (dir / name).string());
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return nlohmann::json::parse(read_file(dir / name / "report.json").value());
  };
  // --z-noise 0.001 is below every slice's noise: from the second slice on, the window is the widest.
  const auto wide = segmentation_of("--z-noise 0.001 --z-mean-max 9", "wide");
  const auto& sizes = wide["segmentation"]["z_mean_per_slice"];
  ASSERT_GE(sizes.size(), 3u);
  EXPECT_EQ(sizes[0], 3);
  for (std::size_t i = 1; i < sizes.size(); ++i) EXPECT_EQ(sizes[i], 9) << i;
  // On the simulator's white noise the widening does lower the noise, so it is never stopped.
  EXPECT_TRUE(wide["segmentation"]["z_widening_stopped_at_slice"].is_null()) << wide["segmentation"]["z_widenings"];
  EXPECT_EQ(wide["parameters"]["preprocess"]["z_mean_max_slices"], 9);
  // The wider mean lowers the noise the segmentation measures.
  const auto fixed = segmentation_of("--z-noise 0.001 --z-mean-max 3", "fixed");
  for (const auto& z : fixed["segmentation"]["z_mean_per_slice"]) EXPECT_EQ(z, 3);
  const auto& nw = wide["segmentation"]["noise_per_slice"];
  const auto& nf = fixed["segmentation"]["noise_per_slice"];
  ASSERT_EQ(nw.size(), nf.size());
  double sum_w = 0, sum_f = 0;
  for (std::size_t i = 1; i < nw.size(); ++i) sum_w += nw[i].get<double>(), sum_f += nf[i].get<double>();
  EXPECT_LT(sum_w, 0.8 * sum_f);
}

TEST(ReconstructCli, TheModelIsDecimatedWithinTheToleranceAndTheFullResolutionIsTheDefault) {
  test::TempDir dir;
  const auto stack = (sim_run() / "stack.ome.tif").string();
  const auto truth = (sim_run() / "truth.json").string();
  auto r = test::run(cli() + " reconstruct " + stack + " --truth " + truth + " --tolerance 0.1 --no-preview --quiet --json --out " +
                     (dir / "d").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto d = nlohmann::json::parse(r.out);
  ASSERT_TRUE(d["decimation"].is_object()) << d.dump();
  const auto& dec = d["decimation"];
  const double tol_um = dec["tolerance_um"].get<double>();
  EXPECT_DOUBLE_EQ(dec["tolerance_voxels"].get<double>(), 0.1);
  const auto& vs = d["stack"]["voxel_size_um"];
  EXPECT_NEAR(tol_um, 0.1 * std::max(vs[0].get<double>(), vs[1].get<double>()), 1e-9);  // lateral voxels
  EXPECT_EQ(d["counts"]["decimated_faces"], d["counts"]["faces"]);
  EXPECT_EQ(d["counts"]["full_resolution_faces"], dec["faces_before"]);
  EXPECT_LT(d["counts"]["faces"].get<std::size_t>(), dec["faces_before"].get<std::size_t>() / 2);
  EXPECT_LE(dec["hausdorff_um"]["symmetric_max"].get<double>(), tol_um * (1 + 1e-9));
  EXPECT_GT(dec["hausdorff_um"]["symmetric_max"].get<double>(), 0.0);
  EXPECT_EQ(d["quality"]["non_manifold_edges"].get<int>(), 0);
  EXPECT_EQ(d["quality"]["inconsistently_oriented_edges"].get<int>(), 0);
  auto ply = formats::read_ply(dir / "d/mesh.ply");
  ASSERT_TRUE(ply) << ply.error().message;
  EXPECT_EQ(ply->faces.size(), d["counts"]["faces"].get<std::size_t>());

  // The default: the full resolution, the same pipeline without the decimation.
  r = test::run(cli() + " reconstruct " + stack + " --truth " + truth + " --no-preview --quiet --json --out " + (dir / "f").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto f = nlohmann::json::parse(r.out);
  EXPECT_TRUE(f["decimation"].is_null());
  EXPECT_TRUE(f["counts"]["decimated_faces"].is_null());
  EXPECT_EQ(f["counts"]["faces"], d["counts"]["full_resolution_faces"]);
  EXPECT_EQ(f["quality"]["boundary_edges"], d["quality"]["boundary_edges"]);  // the cuts by the volume are kept
  // The accuracy stays close to the full resolution's.
  EXPECT_LE(d["metrics"]["GE_um"].get<double>(), 1.05 * f["metrics"]["GE_um"].get<double>() + 0.01);

  // A looser tolerance keeps fewer faces.
  r = test::run(cli() + " reconstruct " + stack + " --tolerance 0.5 --no-preview --no-texture --quiet --json --out " + (dir / "l").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto l = nlohmann::json::parse(r.out);
  EXPECT_LT(l["counts"]["faces"].get<std::size_t>(), d["counts"]["faces"].get<std::size_t>());
  EXPECT_LE(l["decimation"]["hausdorff_um"]["symmetric_max"].get<double>(), l["decimation"]["tolerance_um"].get<double>() * (1 + 1e-9));

  // Bad values: exit 2 naming the option and its range.
  const auto out = dir / "never";
  for (const char* t : {"0", "-0.1", "2.5", "nan"}) {
    expect_bad_input(stack + " --tolerance " + t, std::string("--tolerance ") + (std::string(t) == "nan" ? "nan" : t), out);
    expect_bad_input(stack + " --tolerance " + t, "(above 0, at most 2 voxels)", out);
  }
  expect_bad_input(stack + " --full-resolution --tolerance 0.2", "--full-resolution and --tolerance 0.2 exclude each other", out);
}

TEST(ReconstructCli, EveryBadInputExitsTwoWithOneMessageAndLeavesNothing) {
  test::TempDir dir;
  const auto out = dir / "never";
  // Unreadable and truncated TIFFs.
  test::write_text(dir / "not.tif", "this is not a TIFF");
  expect_bad_input((dir / "not.tif").string(), "not a readable TIFF", out);
  {
    const auto full = read_file(sim_run() / "stack.ome.tif").value();
    test::write_text(dir / "cut.tif", full.substr(0, full.size() / 2));
    auto r = test::run(cli() + " reconstruct " + (dir / "cut.tif").string() + " --quiet --out " + out.string());
    EXPECT_EQ(r.exit_code, 2) << r.err;
    EXPECT_FALSE(std::filesystem::exists(out));
  }
  {
    // A plain multi-page TIFF cut in the middle: its page chain breaks, which is a truncated file (it was
    // read as a one-slice stack before).
    std::vector<std::array<int, 3>> pages(8, {64, 64, 40});
    write_tiff(dir / "plain8.tif", pages, true);
    const auto full = read_file(dir / "plain8.tif").value();
    test::write_text(dir / "plain-cut.tif", full.substr(0, full.size() / 2));
    expect_bad_input((dir / "plain-cut.tif").string() + " --voxel-size 1,1,1", "truncated", out);
  }
  expect_bad_input((dir / "missing.tif").string(), "no such file", out);
  // Mismatched page sizes.
  write_tiff(dir / "sizes.tif", {{32, 32, 10}, {16, 16, 10}, {32, 32, 10}});
  expect_bad_input((dir / "sizes.tif").string() + " --voxel-size 1,1,1", "page 1 is 16x16", out);
  // A stack of one slice.
  write_tiff(dir / "one.tif", {{32, 32, 0}}, true);
  expect_bad_input((dir / "one.tif").string() + " --voxel-size 1,1,1", "needs at least two", out);
  // All black and saturated stacks.
  write_tiff(dir / "black.tif", {{32, 32, 0}, {32, 32, 0}, {32, 32, 0}});
  expect_bad_input((dir / "black.tif").string() + " --voxel-size 1,1,1", "black", out);
  write_tiff(dir / "white.tif", {{32, 32, 255}, {32, 32, 255}, {32, 32, 255}});
  expect_bad_input((dir / "white.tif").string() + " --voxel-size 1,1,1", "saturated", out);
  // A plain TIFF without a voxel size, and voxel sizes that are not numbers.
  write_tiff(dir / "plain.tif", {{32, 32, 0}, {32, 32, 0}, {32, 32, 0}}, true);
  expect_bad_input((dir / "plain.tif").string(), "pass --voxel-size X,Y,Z", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size nan,1,1", "not a positive number", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1", "expected 3 values", out);
  // Raw volumes of the wrong size, or without a voxel size.
  expect_bad_input(data("drptemplate_data_raw_uint16_50cube.raw").string() + " --raw 50x50x40 --dtype uint16 --voxel-size 1,1,1", "needs 200000 bytes", out);
  expect_bad_input(data("drptemplate_data_raw_uint16_50cube.raw").string() + " --raw 50x50x50 --dtype uint16", "no voxel size", out);
  // Options out of their sets.
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --method poisson", "allowed: gp3, mc", out);
  expect_bad_input((sim_run() / "stack.ome.tif").string() + " --channel 7", "out of range", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --smoothing median", "allowed: box, gaussian", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --max-noise -0.1", "--max-noise -0.1 must be", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --z-mean-max 4", "--z-mean-max 4 must be an odd number", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --z-mean-max 17", "--z-mean-max 17 must be an odd number", out);
  expect_bad_input((dir / "plain.tif").string() + " --voxel-size 1,1,1 --z-noise 0", "--z-noise 0 must be above 0", out);
  test::write_text(dir / "truth.json", "{}");
  expect_bad_input((sim_run() / "stack.ome.tif").string() + " --truth " + (dir / "truth.json").string(), "ground-truth", out);
  // An output folder that holds other files is not touched.
  std::filesystem::create_directories(dir / "busy");
  test::write_text(dir / "busy/notes.txt", "mine");
  auto r = test::run(cli() + " reconstruct " + (dir / "plain.tif").string() + " --voxel-size 1,1,1 --quiet --out " + (dir / "busy").string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("holds other files"), std::string::npos) << r.err;
  EXPECT_TRUE(std::filesystem::exists(dir / "busy/notes.txt"));
}

TEST(ReconstructCli, APlainTiffWithAGivenVoxelSizeIsReconstructed) {
  test::TempDir dir;
  write_tiff(dir / "disk.tif", {{48, 48, 0}, {48, 48, 0}, {48, 48, 0}, {48, 48, 0}}, true);
  auto r = test::run(cli() + " reconstruct " + (dir / "disk.tif").string() + " --voxel-size 0.5,0.5,2 --quiet --json --out " + (dir / "m").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["stack"]["voxel_size_um"][2].get<double>(), 2.0);
  // A cylinder of radius 12 px through the whole stack: porosity pi r^2 / area.
  EXPECT_NEAR(j["segmentation"]["porosity"].get<double>(), 3.14159 * 144.0 / (48.0 * 48.0), 0.03);
}

TEST(ReconstructCli, RealConfocalStacksGivePlausibleSurfaces) {
  test::TempDir dir;
  // Sub-resolution beads (CC-BY-4.0): blobs elongated along z by the axial PSF.
  auto r = test::run(cli() + " reconstruct " + data("Bead_Image1_crop.tif").string() + " --quiet --json --out " + (dir / "beads").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_GT(j["counts"]["faces"].get<int>(), 1000);
  EXPECT_GT(j["segmentation"]["porosity"].get<double>(), 0.005);
  EXPECT_LT(j["segmentation"]["porosity"].get<double>(), 0.2);
  EXPECT_NEAR(j["stack"]["voxel_size_um"][2].get<double>(), 0.125, 1e-9);  // from the ImageJ metadata
  // A line grid (CC-BY-4.0).
  r = test::run(cli() + " reconstruct " + data("DeconvolutionSampleVerticalGrid1AU-crop.tif").string() + " --quiet --json --out " + (dir / "grid").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_GT(j["counts"]["faces"].get<int>(), 1000);
  EXPECT_EQ(j["quality"]["non_manifold_edges"].get<int>(), 0);
  {
    // Its noise does not fall when the z mean widens (the lines are thin along z, and the noise is not
    // independent from slice to slice): the widening stops, and the window is 3 again after it.
    const auto& seg = j["segmentation"];
    ASSERT_FALSE(seg["z_widening_stopped_at_slice"].is_null()) << seg["z_widenings"];
    const auto stop = seg["z_widening_stopped_at_slice"].get<std::size_t>();
    ASSERT_LT(stop + 1, seg["z_mean_per_slice"].size());
    for (std::size_t i = stop + 1; i < seg["z_mean_per_slice"].size(); ++i) EXPECT_EQ(seg["z_mean_per_slice"][i], 3) << i;
    const auto& last = seg["z_widenings"].back();
    EXPECT_GT(last["noise_ratio"].get<double>(), std::sqrt(last["expected"].get<double>()));
  }
  // A plant embryo without a voxel size in the file (CC-BY-4.0; read from ../shared when it is there).
  if (std::filesystem::exists(shared("microscopy/arabidopsis-embryo.tif"))) {
    r = test::run(cli() + " reconstruct " + shared("microscopy/arabidopsis-embryo.tif").string() + " --voxel-size 1,1,1 --quiet --json --out " +
                  (dir / "embryo").string());
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_GT(nlohmann::json::parse(r.out)["counts"]["faces"].get<int>(), 1000);
  }
}

TEST(ReconstructCli, RealMicroCtCubesRunAndSayWhenThereIsNoContrast) {
  test::TempDir dir;
  // The 50^3 cube (GPL-3.0) has one unimodal grey level (its published segmentation is not separable by
  // intensity): no pore contrast, so no surface, and a warning rather than noise turned into pores.
  auto r = test::run(cli() + " reconstruct " + data("drptemplate_data_raw_uint16_50cube.raw").string() +
                     " --raw 50x50x50 --dtype uint16 --voxel-size 1,1,1 --pores dark --out " + (dir / "c50").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("no pore surface was found"), std::string::npos) << r.err;
  const auto p8 = shared("microct/drptemplate_data_100cube.raw");
  if (!std::filesystem::exists(p8)) GTEST_SKIP() << "../shared/data/real is absent";
  // The 100^3 8-bit cube: dark pores, a few per cent of the volume.
  r = test::run(cli() + " reconstruct " + p8.string() + " --raw 100x100x100 --dtype uint8 --voxel-size 1,1,1 --pores dark --quiet --json --out " +
                (dir / "c100").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_GT(j["segmentation"]["porosity"].get<double>(), 0.01);
  EXPECT_LT(j["segmentation"]["porosity"].get<double>(), 0.15);
  EXPECT_EQ(j["quality"]["non_manifold_edges"].get<int>(), 0);
  // A binary CT volume (LGPL-3.0) given without a voxel size in the file.
  const auto cochlea = shared("microct/morpholibj_bat-cochlea-volume.tif");
  r = test::run(cli() + " reconstruct " + cochlea.string() + " --voxel-size 1,1,1 --quiet --json --out " + (dir / "cochlea").string());
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_GT(nlohmann::json::parse(r.out)["counts"]["faces"].get<int>(), 1000);
}
