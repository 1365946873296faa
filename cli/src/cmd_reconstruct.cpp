// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan reconstruct: a z-stack (OME-TIFF, ImageJ or plain TIFF, or a headerless raw volume) -> the
// measured 3D pore model (mesh.ply, report.json, preview.png) through confocal::StackReconstructor, the
// same consumer the daemon feeds live. A reader thread decodes slices while the main thread consumes them.
// Outputs are built in DIR.partial-<pid> and renamed to DIR at the end, so a failed run leaves nothing
// that looks complete. Bad input exits 2 with one message.
#include <unistd.h>

#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>
#include <thread>

#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/pore_model.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/processing/confocal.hpp"

namespace lithoscan::cli {
namespace {

using Clock = std::chrono::steady_clock;

struct Options {
  std::string stack, out, channel, voxel_size, method = "mc", truth, raw, dtype = "uint8";
  bool paper = false;
  // preprocessing
  bool equalize = false, clahe = false;
  double clahe_clip = 2.0;
  int clahe_tiles = 8, mean = 1, z_mean = 3, z_mean_max = 7;
  double z_noise = 0.08;
  // segmentation
  std::string segment = "adaptive", pores = "bright", smoothing = "gaussian";
  double threshold = 0.0, level = 0.5, min_separation = 4.0, min_coherence = 0.4, carry = 0.5, max_noise = 0.065;
  int tiles = 16, matrix_window = 0;
  bool boost = false;
  double boost_radius = 2.0, boost_radius_z = 2.0, boost_min_peak = 0.3;
  // surface
  double gp3_radius = 0.0, gp3_mu = 2.5, gp3_surface_angle = 45.0;
  int gp3_neighbours = 100;
  int min_component_faces = 24;
  // holes, subdivision, optimisation
  bool no_holefill = false, no_subdivide = false, no_optimize = false, no_texture = false, no_preview = false;
  int hole_max_edges = 120, subdivide_iterations = 1, opt_iterations = 8, remesh_iterations = 3;
  double hole_max_diameter = 10.0, opt_tolerance = 1e-3, alpha = 0.2, beta = 0.5, gamma = 1.0, delta = 4.0, remesh_edge = 0.0;
  double bad_angle = 25.0, texture_offset = 1.0;
  std::string hole_weights = "cgal", subdivide_scope = "patches", optimizer = "energy", opt_scope = "bad-ring";
  double tau = 1.0;
  bool quiet = false, json = false, error_clouds = false;
  CLI::App* cmd = nullptr;
  [[nodiscard]] bool given(const char* flag) const { return cmd->count(flag) > 0; }
};

Error bad(std::string message) { return Error{Errc::invalid_argument, std::move(message)}; }

Result<std::vector<double>> parse_numbers(const std::string& text, std::size_t count, const char* flag, char sep) {
  std::vector<double> out;
  std::stringstream s(text);
  std::string item;
  while (std::getline(s, item, sep)) {
    double v = 0;
    auto [p, ec] = std::from_chars(item.data(), item.data() + item.size(), v);
    if (ec != std::errc() || p != item.data() + item.size() || !std::isfinite(v) || v <= 0) {
      return fail(Errc::invalid_argument, "{} {}: '{}' is not a positive number", flag, text, item);
    }
    out.push_back(v);
  }
  if (out.size() != count) return fail(Errc::invalid_argument, "{} {}: expected {} values separated by '{}'", flag, text, count, sep);
  return out;
}

// Builds the reconstructor's parameters from the flags (the --paper preset first, explicit flags on top).
Result<confocal::ReconstructParams> build_params(const Options& o) {
  confocal::ReconstructParams p;
  if (o.paper) {
    // The paper's chain: equalization (eq. 1), CLAHE, mean filter, greedy projection, weighted hole filling.
    p.preprocess.equalize = true;
    p.preprocess.clahe = true;
    p.preprocess.mean_size = 3;
    p.method = confocal::SurfaceMethod::gp3;
    p.holes.weights = mesh::HoleWeights::paper;
  }
  if (o.given("--equalize")) p.preprocess.equalize = o.equalize;
  if (o.given("--clahe")) p.preprocess.clahe = o.clahe;
  p.preprocess.clahe_params = {o.clahe_clip, o.clahe_tiles};
  if (o.clahe_tiles < 1 || o.clahe_tiles > 64) return fail(bad(fmt::format("--clahe-tiles {} is out of range (1 to 64)", o.clahe_tiles)));
  if (o.mean < 1 || o.mean > 31 || o.mean % 2 == 0) return fail(bad(fmt::format("--mean {} must be an odd size from 1 to 31", o.mean)));
  if (o.given("--mean") || !o.paper) p.preprocess.mean_size = o.mean;
  if (o.z_mean < 1 || o.z_mean > 15 || o.z_mean % 2 == 0) return fail(bad(fmt::format("--z-mean {} must be an odd number of slices from 1 to 15", o.z_mean)));
  p.z_mean = o.z_mean;
  if (o.z_mean_max < 1 || o.z_mean_max > 15 || o.z_mean_max % 2 == 0) {
    return fail(bad(fmt::format("--z-mean-max {} must be an odd number of slices from 1 to 15 (at most --z-mean keeps the window fixed)", o.z_mean_max)));
  }
  p.z_mean_max = o.z_mean_max;
  if (!(o.z_noise > 0 && o.z_noise < 1)) return fail(bad(fmt::format("--z-noise {} must be above 0 and below 1", o.z_noise)));
  p.z_noise = o.z_noise;
  auto seg = image::parse_segment_method(o.segment);
  if (!seg) return fail(seg.error());
  p.segment.method = *seg;
  if (o.given("--threshold")) {
    if (!std::isfinite(o.threshold)) return fail(bad("--threshold must be a number"));
    p.segment.method = image::SegmentMethod::threshold;
    p.segment.threshold = o.threshold;
  } else if (p.segment.method == image::SegmentMethod::threshold) {
    return fail(bad("--segment threshold needs --threshold VALUE"));
  }
  if (o.pores != "bright" && o.pores != "dark") return fail(bad(fmt::format("--pores {}: allowed: bright, dark", o.pores)));
  p.segment.pores_bright = o.pores == "bright";
  if (!(o.level > 0 && o.level < 1)) return fail(bad(fmt::format("--level {} must be between 0 and 1", o.level)));
  p.segment.level = o.level;
  if (o.tiles < 2 || o.tiles > 256) return fail(bad(fmt::format("--tiles {} is out of range (2 to 256)", o.tiles)));
  p.segment.tiles = o.tiles;
  p.segment.matrix_window = o.matrix_window;
  p.segment.min_separation = o.min_separation;
  p.segment.min_coherence = o.min_coherence;
  p.segment.carry = std::clamp(o.carry, 0.0, 0.95);
  if (o.smoothing != "box" && o.smoothing != "gaussian") return fail(bad(fmt::format("--smoothing {}: allowed: box, gaussian", o.smoothing)));
  p.segment.smoothing = o.smoothing == "gaussian" ? image::SegmentParams::Smoothing::gaussian : image::SegmentParams::Smoothing::box;
  if (!(o.max_noise >= 0 && o.max_noise < 1)) return fail(bad(fmt::format("--max-noise {} must be at least 0 and below 1 (0 = never smooth)", o.max_noise)));
  p.segment.max_noise = o.max_noise;
  p.boost = o.boost;
  p.boost_radius_um = o.boost_radius;
  p.boost_radius_z_um = o.boost_radius_z;
  if (!(o.boost_min_peak > 0 && o.boost_min_peak < p.boost_params.thin_peak)) {
    return fail(bad(fmt::format("--boost-min-peak {} must be between 0 and {}", o.boost_min_peak, p.boost_params.thin_peak)));
  }
  p.boost_params.min_peak = o.boost_min_peak;
  if (o.given("--method") || !o.paper) {
    auto m = confocal::parse_surface_method(o.method);
    if (!m) return fail(m.error());
    p.method = *m;
  }
  p.gp3.search_radius_um = o.gp3_radius;
  p.gp3.mu = o.gp3_mu;
  p.gp3.max_neighbours = o.gp3_neighbours;
  p.gp3.max_surface_angle_deg = o.gp3_surface_angle;
  if (o.min_component_faces < 0) return fail(bad("--min-component-faces must not be negative"));
  p.min_component_faces = static_cast<std::size_t>(o.min_component_faces);
  p.hole_fill = !o.no_holefill;
  if (o.hole_max_edges < 3) return fail(bad(fmt::format("--hole-max-edges {} must be at least 3", o.hole_max_edges)));
  p.holes.max_boundary_edges = static_cast<std::size_t>(o.hole_max_edges);
  p.hole_max_diameter_voxels = o.hole_max_diameter;
  if (o.given("--hole-weights") || !o.paper) {
    if (o.hole_weights != "cgal" && o.hole_weights != "paper") return fail(bad(fmt::format("--hole-weights {}: allowed: cgal, paper", o.hole_weights)));
    p.holes.weights = o.hole_weights == "paper" ? mesh::HoleWeights::paper : mesh::HoleWeights::cgal;
  }
  p.subdivide = !o.no_subdivide;
  if (o.subdivide_iterations < 0 || o.subdivide_iterations > 4) return fail(bad(fmt::format("--subdivide-iterations {} is out of range (0 to 4)", o.subdivide_iterations)));
  p.subdivide_iterations = o.subdivide_iterations;
  if (o.subdivide_scope != "patches" && o.subdivide_scope != "whole") return fail(bad(fmt::format("--subdivide-scope {}: allowed: patches, whole", o.subdivide_scope)));
  p.subdivide_scope = o.subdivide_scope == "whole" ? confocal::SubdivideScope::whole : confocal::SubdivideScope::patches;
  p.optimize = !o.no_optimize;
  if (o.optimizer != "energy" && o.optimizer != "remesh") return fail(bad(fmt::format("--optimizer {}: allowed: energy, remesh", o.optimizer)));
  p.optimizer = o.optimizer == "remesh" ? confocal::Optimizer::remesh : confocal::Optimizer::energy;
  p.optimize_params.alpha = o.alpha;
  p.optimize_params.beta = o.beta;
  p.optimize_params.gamma = o.gamma;
  p.optimize_params.delta = o.delta;
  p.optimize_params.max_iterations = o.opt_iterations;
  p.optimize_params.tolerance = o.opt_tolerance;
  if (o.opt_scope == "bad") {
    p.optimize_params.scope = mesh::OptimizeScope::bad;
  } else if (o.opt_scope == "bad-ring") {
    p.optimize_params.scope = mesh::OptimizeScope::bad_ring;
  } else if (o.opt_scope == "all") {
    p.optimize_params.scope = mesh::OptimizeScope::all;
  } else {
    return fail(bad(fmt::format("--opt-scope {}: allowed: bad, bad-ring, all", o.opt_scope)));
  }
  p.optimize_params.bad_angle_deg = o.bad_angle;
  p.remesh_edge_um = o.remesh_edge;
  p.remesh_iterations = o.remesh_iterations;
  p.texture = !o.no_texture;
  p.texture_offset_voxels = o.texture_offset;
  p.preview = !o.no_preview;
  if (!(o.tau > 0)) return fail(bad(fmt::format("--tau {} must be positive", o.tau)));
  p.metrics.tau_um = o.tau;
  if (!o.truth.empty()) p.truth = o.truth;
  p.error_clouds = o.error_clouds;
  return p;
}

// The input: how to read it and what it is.
struct Input {
  bool raw = false;
  std::uint32_t width = 0, height = 0, slices = 0;
  PixelType type = PixelType::u8;
  std::uint32_t channel = 0;
  std::string channel_name;
  VoxelSize voxel{};
  std::string description;
};

Result<Input> open_input(const Options& o) {
  Input in;
  std::optional<VoxelSize> given;
  if (!o.voxel_size.empty()) {
    auto v = parse_numbers(o.voxel_size, 3, "--voxel-size", ',');
    if (!v) return fail(v.error());
    given = VoxelSize{(*v)[0], (*v)[1], (*v)[2]};
  }
  if (!o.raw.empty()) {
    auto dims = parse_numbers(o.raw, 3, "--raw", 'x');
    if (!dims) return fail(dims.error());
    if (o.dtype != "uint8" && o.dtype != "uint16") return fail(bad(fmt::format("--dtype {}: allowed: uint8, uint16", o.dtype)));
    in.raw = true;
    in.width = static_cast<std::uint32_t>((*dims)[0]);
    in.height = static_cast<std::uint32_t>((*dims)[1]);
    in.slices = static_cast<std::uint32_t>((*dims)[2]);
    in.type = o.dtype == "uint16" ? PixelType::u16 : PixelType::u8;
    std::error_code ec;
    const auto size = std::filesystem::file_size(o.stack, ec);
    if (ec) return fail(Errc::not_found, "{}: cannot read the raw volume ({})", o.stack, ec.message());
    const std::uint64_t expected = std::uint64_t{in.width} * in.height * in.slices * bytes_per_pixel(in.type);
    if (size != expected) {
      return fail(bad(fmt::format("{}: {} bytes, but --raw {} --dtype {} needs {} bytes", o.stack, size, o.raw, o.dtype, expected)));
    }
    if (!given) return fail(bad(fmt::format("{}: a raw volume has no voxel size: pass --voxel-size X,Y,Z (um)", o.stack)));
    in.voxel = *given;
    in.channel_name = "raw";
    in.description = fmt::format("raw {} {}", o.raw, o.dtype);
  } else {
    auto info = formats::probe_tiff(o.stack);
    if (!info) {
      auto e = info.error();
      if (e.code != Errc::not_found) e.code = Errc::parse_error;  // any unreadable input is bad input
      return fail(e);
    }
    if (info->ome && info->ome->slices > info->slices) {
      // The OME-XML promises more planes than the file holds: cut short (or still being written).
      return fail(Errc::parse_error, "{}: truncated: the OME-XML declares {} slices, the file holds {} complete ones", o.stack,
                  info->ome->slices, info->slices);
    }
    in.width = info->width;
    in.height = info->height;
    in.slices = info->slices;
    in.type = info->pixel_type;
    if (!o.channel.empty()) {
      auto c = formats::find_channel(*info, o.channel);
      if (!c) return fail(c.error());
      in.channel = *c;
    } else {
      auto c = formats::find_channel(*info, "fluorescence");
      in.channel = c ? *c : 0;
    }
    in.channel_name = in.channel < info->channel_names.size() ? info->channel_names[in.channel] : "channel0";
    if (given) {
      in.voxel = *given;
    } else if (info->voxel_known) {
      in.voxel = info->voxel;
    } else {
      const char* kind = info->kind == formats::TiffKind::plain ? "a plain TIFF without OME or ImageJ metadata" : "its metadata gives";
      return fail(bad(fmt::format("{}: the voxel size is unknown ({}: x {} y {} z {} um): pass --voxel-size X,Y,Z (um)", o.stack,
                                  kind, info->voxel.x_um, info->voxel.y_um, info->voxel.z_um)));
    }
    const char* kind = info->kind == formats::TiffKind::ome ? "OME-TIFF" : info->kind == formats::TiffKind::imagej ? "ImageJ TIFF" : "TIFF";
    in.description = kind;
  }
  if (in.slices < 2) return fail(bad(fmt::format("{}: the stack has {} slice{}: a 3D model needs at least two", o.stack, in.slices, in.slices == 1 ? "" : "s")));
  return in;
}

// Reads the slices of `in`, calling on_slice(frame) for each, in z order.
Result<void> read_slices(const Options& o, const Input& in, const std::function<Result<void>(Frame)>& on_slice) {
  if (!in.raw) {
    auto r = formats::for_each_tiff_slice(o.stack, in.channel, true, [&](Frame f) {
      f.pixel_size_x_um = in.voxel.x_um;
      f.pixel_size_y_um = in.voxel.y_um;
      f.z_um = f.z_index * in.voxel.z_um;
      return on_slice(std::move(f));
    });
    return r;
  }
  std::ifstream file(o.stack, std::ios::binary);
  if (!file) return fail(Errc::not_found, "{}: cannot open", o.stack);
  for (std::uint32_t z = 0; z < in.slices; ++z) {
    Frame f = Frame::allocate(in.width, in.height, in.type);
    auto data = f.mutable_data();
    file.read(reinterpret_cast<char*>(data.data()), static_cast<std::streamsize>(data.size()));
    if (!file) return fail(Errc::parse_error, "{}: truncated at slice {}", o.stack, z);
    f.channel = "raw";
    f.z_index = static_cast<std::int32_t>(z);
    f.z_um = z * in.voxel.z_um;
    f.pixel_size_x_um = in.voxel.x_um;
    f.pixel_size_y_um = in.voxel.y_um;
    LITHOSCAN_TRY(on_slice(std::move(f)));
  }
  return {};
}

// --out may be replaced only when it holds nothing but a previous model.
Result<void> check_out(const std::filesystem::path& out) {
  std::error_code ec;
  if (!std::filesystem::exists(out, ec)) return {};
  if (!std::filesystem::is_directory(out, ec)) return fail(bad(fmt::format("--out {}: exists and is not a folder", out.string())));
  for (const auto& e : std::filesystem::directory_iterator(out, ec)) {
    const auto name = e.path().filename().string();
    if (name != "mesh.ply" && name != "report.json" && name != "preview.png" && name != "errors.ply") {
      return fail(bad(fmt::format("--out {}: the folder holds other files ({}); choose a new or empty folder", out.string(), name)));
    }
  }
  return {};
}

int run_reconstruct(const Options& o) {
  const auto started = Clock::now();
  if (o.quiet || o.json) log::set_level("warn");  // quiet: no progress bars and no info lines either
  auto params = build_params(o);
  if (!params) return report(params.error());
  auto in = open_input(o);
  if (!in) return report(in.error());
  const std::filesystem::path out = o.out;
  if (auto c = check_out(out); !c) return report(c.error());
  if (params->truth) {
    auto t = PoreModel::load_json(*params->truth);
    if (!t) return report(Error{exit_code(t.error().code) == 2 ? t.error().code : Errc::parse_error, t.error().message});
  }
  params->voxel = in->voxel;
  params->source = o.stack;
  params->channel = in->channel_name;
  params->expected_slices = in->slices;
  if (params->preprocess.equalize && in->type == PixelType::u16 && params->segment.method == image::SegmentMethod::threshold) {
    // The threshold then applies to the 8-bit equalized values: say so rather than surprise.
    fmt::print(stderr, "lithoscan: note: --threshold applies to the equalized 0..255 values\n");
  }

  confocal::StackReconstructor rec(*params);
  const bool show = !o.quiet && !o.json;
  ProgressBar bar("reconstruct", in->slices, show);
  BoundedQueue<Frame> queue(4);
  Result<void> read_result;
  double read_s = 0;
  std::jthread reader([&] {
    const auto t0 = Clock::now();
    read_result = read_slices(o, *in, [&](Frame f) -> Result<void> {
      while (true) {
        const auto st = queue.push(std::move(f), std::chrono::milliseconds(200));
        if (st == QueueStatus::ok) return {};
        if (st == QueueStatus::closed) return fail(Errc::aborted, "reading stopped");
      }
    });
    read_s = std::chrono::duration<double>(Clock::now() - t0).count();
    queue.close();
  });
  std::uint32_t index = 0;
  Result<void> consumed;
  Frame f;
  while (true) {
    const auto st = queue.pop(f, std::chrono::milliseconds(200));
    if (st == QueueStatus::timeout) continue;
    if (st == QueueStatus::closed) break;
    consumed = rec.consume(f, index);
    if (!consumed) {
      queue.close();
      break;
    }
    ++index;
    bar.update(index, fmt::format("slice {}", index));
  }
  reader.join();
  if (!read_result && read_result.error().code != Errc::aborted) {
    auto e = read_result.error();
    if (exit_code(e.code) != 2) e.code = Errc::parse_error;  // a truncated or corrupt input file
    return report(e);
  }
  if (!consumed) {
    auto e = consumed.error();
    if (e.code == Errc::corrupted_data) e.code = Errc::parse_error;
    return report(e);
  }
  bar.finish(fmt::format("{} slices", index));
  rec.set_input_seconds(read_s);

  const auto tmp = out.parent_path() / fmt::format("{}.partial-{}", out.filename().string(), ::getpid());
  std::error_code ec;
  std::filesystem::remove_all(tmp, ec);
  ProgressBar stages("model", 10, show);
  std::uint64_t stage_count = 0;
  std::string last_stage;
  auto result = rec.finish(tmp, [&](const processing::StageProgress& p) {
    if (p.stage != last_stage) {
      last_stage = p.stage;
      stages.update(++stage_count, p.stage);
    }
  });
  if (!result) {
    std::filesystem::remove_all(tmp, ec);
    return report(result.error());
  }
  stages.finish("done");
  std::filesystem::remove_all(out, ec);
  std::filesystem::rename(tmp, out, ec);
  if (ec) {
    std::filesystem::remove_all(tmp, ec);
    return report(Error{Errc::io_error, fmt::format("{}: cannot move the model into place: {}", out.string(), ec.message())});
  }
  const double wall = std::chrono::duration<double>(Clock::now() - started).count();
  const auto& r = result->report;
  if (o.json) {
    auto j = r;
    j["wall_s"] = wall;
    fmt::print("{}\n", j.dump(2));
    return kExitOk;
  }
  const auto& q = r["quality"];
  fmt::print("Reconstructed {} slices of {} x {} ({}), voxel {:.4g} x {:.4g} x {:.4g} um, method {}: {:.1f} s, model ready {:.2f} s after the last slice\n",
             r["stack"]["slices"].get<int>(), r["stack"]["width"].get<int>(), r["stack"]["height"].get<int>(), in->description, in->voxel.x_um,
             in->voxel.y_um, in->voxel.z_um, r["method"].get<std::string>(), wall, r["streaming"]["finish_s"].get<double>());
  fmt::print("  mesh: {} vertices, {} faces; min angle {:.1f} deg, mean min angle {:.1f} deg, non-manifold edges {}\n",
             r["counts"]["vertices"].get<std::uint64_t>(), r["counts"]["faces"].get<std::uint64_t>(), q["min_angle_deg"].get<double>(),
             q["mean_min_angle_deg"].get<double>(), q["non_manifold_edges"].get<std::uint64_t>());
  if (r["holes"].is_object()) {
    const auto& h = r["holes"];
    fmt::print("  holes: {} before, {} after repair ({} left open as too large; {} boundary loops are cuts by the imaged volume)\n",
               h["holes_before"].get<int>(), h["holes_after"].get<int>(), h["left_open_too_large"].get<int>(), h["volume_cuts"].get<int>());
  }
  fmt::print("  porosity of the segmentation {:.2f} %, PT {:.2f} s\n", 100.0 * r["segmentation"]["porosity"].get<double>(), r["PT_s"].get<double>());
  if (r["metrics"].is_object()) {
    const auto& m = r["metrics"];
    fmt::print("  metrics against {} (tau {} um): RA {:.2f} %  MC {:.2f} %  GE {:.3f} um  precision {:.4f}  recall {:.4f}  F-score {:.4f}\n",
               o.truth, m["tau_um"].get<double>(), 100.0 * m["RA"].get<double>(), 100.0 * m["MC"].get<double>(), m["GE_um"].get<double>(),
               m["precision"].get<double>(), m["recall"].get<double>(), m["f_score"].get<double>());
  }
  for (const auto& w : r["warnings"]) fmt::print(stderr, "lithoscan: warning: {}\n", w.get<std::string>());
  fmt::print("Wrote:\n");
  for (const auto& name : r["files"]) {
    const auto p = out / name.get<std::string>();
    fmt::print("  {} ({:.1f} MB)\n", p.string(), static_cast<double>(std::filesystem::file_size(p, ec)) / 1e6);
  }
  return kExitOk;
}

const RegisterCommand registered([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("reconstruct", "Reconstruct the 3D pore model of a z-stack (mesh.ply, report.json, preview.png)");
  o->cmd = cmd;
  cmd->add_option("stack", o->stack, "OME-TIFF, ImageJ or plain TIFF stack, or a raw volume with --raw")->required();
  cmd->add_option("--out", o->out, "Output folder (created; replaced if it holds only a previous model)")->required();
  cmd->add_option("--channel", o->channel, "Channel name or index (default: fluorescence if present, else 0)");
  cmd->add_option("--voxel-size", o->voxel_size, "X,Y,Z in um (required when the file does not record it)");
  cmd->add_option("--method", o->method, "Surface: mc (marching cubes, streaming; default) or gp3 (greedy projection)")->capture_default_str();
  cmd->add_option("--truth", o->truth, "Ground truth (the simulator's truth.json): adds RA, MC, GE, precision, recall, F");
  cmd->add_flag("--error-clouds", o->error_clouds, "With --truth: also errors.ply, where the model is off and what it misses");
  cmd->add_option("--tau", o->tau, "Tolerance of MC, precision and recall (um)")->capture_default_str();
  cmd->add_option("--raw", o->raw, "Headerless volume: WxHxD (little-endian)");
  cmd->add_option("--dtype", o->dtype, "Raw sample type: uint8 or uint16")->capture_default_str();
  cmd->add_flag("--paper", o->paper, "The paper's chain: equalization, CLAHE, 3 x 3 mean filter, gp3, weighted hole filling");
  auto* pre = "Preprocessing";
  cmd->add_flag("--equalize,!--no-equalize", o->equalize, "Histogram equalization (eq. 1) per slice")->group(pre);
  cmd->add_flag("--clahe,!--no-clahe", o->clahe, "Adaptive histogram equalization (CLAHE) per slice")->group(pre);
  cmd->add_option("--clahe-clip", o->clahe_clip, "CLAHE clip limit")->capture_default_str()->group(pre);
  cmd->add_option("--clahe-tiles", o->clahe_tiles, "CLAHE tiles per side")->capture_default_str()->group(pre);
  cmd->add_option("--mean", o->mean, "Mean filter size (odd; 1 = off)")->capture_default_str()->group(pre);
  cmd->add_option("--z-mean", o->z_mean, "Mean across this many slices (odd; 1 = off)")->capture_default_str()->group(pre);
  cmd->add_option("--z-mean-max", o->z_mean_max, "Adaptive: widen the z mean up to this many slices where the noise is above --z-noise (<= --z-mean: fixed)")->capture_default_str()->group(pre);
  cmd->add_option("--z-noise", o->z_noise, "Adaptive: occupancy noise above which the z mean widens")->capture_default_str()->group(pre);
  auto* sg = "Segmentation";
  cmd->add_option("--segment", o->segment, "adaptive, threshold or global-otsu")->capture_default_str()->group(sg);
  cmd->add_option("--threshold", o->threshold, "Given threshold on the preprocessed intensity (implies --segment threshold)")->group(sg);
  cmd->add_option("--pores", o->pores, "bright (resin in fluorescence) or dark (micro-CT)")->capture_default_str()->group(sg);
  cmd->add_option("--level", o->level, "Adaptive: occupancy of the surface, 0..1")->capture_default_str()->group(sg);
  cmd->add_option("--tiles", o->tiles, "Adaptive: tiles per side for the pore-level fit")->capture_default_str()->group(sg);
  cmd->add_option("--matrix-window", o->matrix_window, "Adaptive: matrix window in px (0 = width/16)")->capture_default_str()->group(sg);
  cmd->add_option("--min-separation", o->min_separation, "Adaptive: pore contrast in matrix sigmas below which a slice has no pores")->capture_default_str()->group(sg);
  cmd->add_option("--min-coherence", o->min_coherence, "Adaptive: share of bright pixels with a bright neighbour below which a slice is noise")->capture_default_str()->group(sg);
  cmd->add_option("--carry", o->carry, "Adaptive: weight of the previous slice's pore level")->capture_default_str()->group(sg);
  cmd->add_option("--max-noise", o->max_noise, "Adaptive: occupancy noise above which a slice is smoothed (0 = never)")->capture_default_str()->group(sg);
  cmd->add_option("--smoothing", o->smoothing, "Adaptive: gaussian (exactly down to --max-noise) or box (the smallest odd box under it)")->capture_default_str()->group(sg);
  cmd->add_flag("--boost,!--no-boost", o->boost, "Adaptive: thin-structure boost (fractures keep a surface at half their peak)")->group(sg);
  cmd->add_option("--boost-radius", o->boost_radius, "Adaptive: in-plane radius of the local peak (um)")->capture_default_str()->group(sg);
  cmd->add_option("--boost-radius-z", o->boost_radius_z, "Adaptive: z radius of the local peak (um)")->capture_default_str()->group(sg);
  cmd->add_option("--boost-min-peak", o->boost_min_peak, "Adaptive: weakest local peak (occupancy) that is boosted")->capture_default_str()->group(sg);
  auto* sf = "Surface";
  cmd->add_option("--gp3-radius", o->gp3_radius, "GP3 search radius in um (0 = 3 voxels)")->capture_default_str()->group(sf);
  cmd->add_option("--gp3-mu", o->gp3_mu, "GP3 nearest-neighbour multiplier")->capture_default_str()->group(sf);
  cmd->add_option("--gp3-neighbours", o->gp3_neighbours, "GP3 maximum nearest neighbours")->capture_default_str()->group(sf);
  cmd->add_option("--gp3-surface-angle", o->gp3_surface_angle, "GP3 maximum surface angle (deg)")->capture_default_str()->group(sf);
  cmd->add_option("--min-component-faces", o->min_component_faces, "Drop surface pieces of fewer faces (noise)")->capture_default_str()->group(sf);
  auto* mp = "Mesh post-processing";
  cmd->add_flag("--no-holefill", o->no_holefill, "Skip hole filling")->group(mp);
  cmd->add_option("--hole-max-edges", o->hole_max_edges, "Holes with more boundary edges are left open")->capture_default_str()->group(mp);
  cmd->add_option("--hole-max-diameter", o->hole_max_diameter, "Holes wider than this many lateral voxels are left open (0 = no bound)")->capture_default_str()->group(mp);
  cmd->add_option("--hole-weights", o->hole_weights, "cgal (fairing) or paper (eqs. 2-6)")->capture_default_str()->group(mp);
  cmd->add_flag("--no-subdivide", o->no_subdivide, "Skip Loop subdivision")->group(mp);
  cmd->add_option("--subdivide-iterations", o->subdivide_iterations, "Loop subdivision steps")->capture_default_str()->group(mp);
  cmd->add_option("--subdivide-scope", o->subdivide_scope, "patches (the filled holes) or whole")->capture_default_str()->group(mp);
  cmd->add_flag("--no-optimize", o->no_optimize, "Skip the mesh optimisation")->group(mp);
  cmd->add_option("--optimizer", o->optimizer, "energy (eq. 8) or remesh (CGAL isotropic remeshing)")->capture_default_str()->group(mp);
  cmd->add_option("--opt-alpha", o->alpha, "eq. 8 area weight")->capture_default_str()->group(mp);
  cmd->add_option("--opt-beta", o->beta, "eq. 8 edge-length weight")->capture_default_str()->group(mp);
  cmd->add_option("--opt-gamma", o->gamma, "eq. 8 angle weight")->capture_default_str()->group(mp);
  cmd->add_option("--opt-delta", o->delta, "eq. 8 shape weight")->capture_default_str()->group(mp);
  cmd->add_option("--opt-iterations", o->opt_iterations, "eq. 8 iteration limit")->capture_default_str()->group(mp);
  cmd->add_option("--opt-tolerance", o->opt_tolerance, "eq. 8 convergence threshold (relative energy decrease)")->capture_default_str()->group(mp);
  cmd->add_option("--opt-scope", o->opt_scope, "bad (vertices of triangles under --bad-angle), bad-ring (and of the triangles around them) or all")->capture_default_str()->group(mp);
  cmd->add_option("--bad-angle", o->bad_angle, "Smallest angle (deg) below which a triangle is optimised")->capture_default_str()->group(mp);
  cmd->add_option("--remesh-edge", o->remesh_edge, "Isotropic remeshing target edge (um; 0 = mean edge)")->capture_default_str()->group(mp);
  cmd->add_option("--remesh-iterations", o->remesh_iterations, "Isotropic remeshing iterations")->capture_default_str()->group(mp);
  cmd->add_flag("--no-texture", o->no_texture, "No per-vertex colour")->group(mp);
  cmd->add_option("--texture-offset", o->texture_offset, "Colour sampled this many voxels out of the pore")->capture_default_str()->group(mp);
  cmd->add_flag("--no-preview", o->no_preview, "No preview.png")->group(mp);
  cmd->add_flag("--quiet", o->quiet, "No progress bars and no info log lines (warnings and errors still)");
  cmd->add_flag("--json", o->json, "Print report.json instead of the summary");
  cmd->callback([o, &exit_code] { exit_code = run_reconstruct(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
