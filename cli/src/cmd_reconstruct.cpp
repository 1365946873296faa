// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan reconstruct: a z-stack (OME-TIFF, ImageJ or plain TIFF, OME-Zarr, or a headerless raw volume) -> the
// measured 3D pore model (mesh.ply, report.json, preview.png) through processing::confocal::StackReconstructor, the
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
#include "lithoscan/formats/ome_zarr.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/models/pore_model.hpp"
#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/runner/step_options.hpp"

namespace lithoscan::cli {
namespace {

using Clock = std::chrono::steady_clock;

struct Options {
  std::string stack, out, voxel_size, truth, raw, dtype = "uint8";
  processing::ReconstructOptions step;  // the reconstruct step's parameters (the same keys as in a plan)
  bool quiet = false, json = false;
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

// The input: how to read it and what it is.
struct Input {
  bool raw = false;
  bool zarr = false;  // an OME-Zarr directory (its level 0)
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
    in.zarr = formats::is_ome_zarr(o.stack);
    auto probe_zarr = [&]() -> Result<formats::TiffStackInfo> {
      auto z = formats::probe_ome_zarr(o.stack);
      if (!z) return fail(z.error());
      if (!z->complete) return fail(Errc::parse_error, "{}: incomplete: the OME-Zarr is still being written or its run was cut short", o.stack);
      return formats::as_stack_info(*z);
    };
    auto info = in.zarr ? probe_zarr() : formats::probe_tiff(o.stack);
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
    if (!o.step.channel.empty()) {
      auto c = formats::find_channel(*info, o.step.channel);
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
    const char* kind = in.zarr ? "OME-Zarr" : info->kind == formats::TiffKind::ome ? "OME-TIFF" : info->kind == formats::TiffKind::imagej ? "ImageJ TIFF" : "TIFF";
    in.description = kind;
  }
  if (in.slices < 2) return fail(bad(fmt::format("{}: the stack has {} slice{}: a 3D model needs at least two", o.stack, in.slices, in.slices == 1 ? "" : "s")));
  return in;
}

// Reads the slices of `in`, calling on_slice(frame) for each, in z order.
Result<void> read_slices(const Options& o, const Input& in, const std::function<Result<void>(Frame)>& on_slice) {
  if (!in.raw) {
    auto with_voxel = [&](Frame f) {
      f.pixel_size_x_um = in.voxel.x_um;
      f.pixel_size_y_um = in.voxel.y_um;
      f.z_um = f.z_index * in.voxel.z_um;
      return on_slice(std::move(f));
    };
    if (in.zarr) return formats::for_each_ome_zarr_slice(o.stack, in.channel, 0, with_voxel);
    return formats::for_each_tiff_slice(o.stack, in.channel, true, with_voxel);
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
  auto params = o.step.params();
  if (!params) return report(params.error());
  if (!o.truth.empty()) params->truth = o.truth;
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
  if (params->preprocess.equalize && in->type == PixelType::u16 && params->segment.method == processing::image::SegmentMethod::threshold) {
    // The threshold then applies to the 8-bit equalized values: say so rather than surprise.
    fmt::print(stderr, "lithoscan: note: --threshold applies to the equalized 0..255 values\n");
  }

  processing::confocal::StackReconstructor rec(*params);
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
  if (r["decimation"].is_object()) {
    const auto& d = r["decimation"];
    fmt::print("  decimated from {} faces to {} ({:.1f} %) within {:.4g} um ({} voxel): Hausdorff {:.4g} um, {:.2f} s\n",
               d["faces_before"].get<std::uint64_t>(), d["faces_after"].get<std::uint64_t>(), 100.0 * d["face_ratio"].get<double>(),
               d["tolerance_um"].get<double>(), d["tolerance_voxels"].get<double>(), d["hausdorff_um"]["symmetric_max"].get<double>(),
               d["seconds"].get<double>());
  }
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

const RegisterCommand registered_reconstruct([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("reconstruct", "Reconstruct the 3D pore model of a z-stack (mesh.ply, report.json, preview.png)");
  cmd->add_option("stack", o->stack, "OME-TIFF, ImageJ or plain TIFF stack, an OME-Zarr directory (level 0), or a raw volume with --raw")->required();
  cmd->add_option("--out", o->out, "Output folder (created; replaced if it holds only a previous model)")->required();
  cmd->add_option("--voxel-size", o->voxel_size, "X,Y,Z in um (required when the file does not record it)");
  cmd->add_option("--truth", o->truth, "Ground truth (the simulator's truth.json): adds RA, MC, GE, precision, recall, F");
  cmd->add_option("--raw", o->raw, "Headerless volume: WxHxD (little-endian)");
  cmd->add_option("--dtype", o->dtype, "Raw sample type: uint8 or uint16")->capture_default_str();
  // The step's own parameters: the same as a plan's {reconstruct: {...}} (processing/runner/step_options.hpp).
  o->step.add_to(*cmd);
  cmd->add_flag("--quiet", o->quiet, "No progress bars and no info log lines (warnings and errors still)");
  cmd->add_flag("--json", o->json, "Print report.json instead of the summary");
  cmd->callback([o, &exit_code] { exit_code = run_reconstruct(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
