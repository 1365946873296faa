// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan convert IN OUT: a point cloud from one format to another (in: PLY, PCD, XYZ/PTS/TXT/CSV,
// LAS, LAZ, E57; out: PLY, PCD, XYZ/TXT/CSV, LAS, E57), chosen by the extensions. LAS/LAZ to LAS keeps
// every record field exactly (the file's own scale and offset); other conversions go through the
// PointCloud (coordinates in double precision, colour, intensity, normals and the scalars).
#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/formats/cloud_writer.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

namespace lithoscan::cli {
namespace {

struct ConvertOptions {
  std::string in, out;
  std::int64_t scan = -1;
  double scale = 0;
  bool quiet = false;
};

std::string ext_of(const std::string& f) {
  std::string e = std::filesystem::path(f).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

int run_convert(const ConvertOptions& o) {
  const std::string in_ext = ext_of(o.in), out_ext = ext_of(o.out);
  std::error_code ec;
  if (!std::filesystem::exists(o.in, ec)) return report(Error{Errc::not_found, fmt::format("{}: no such file", o.in)});
  if (std::filesystem::equivalent(o.in, o.out, ec)) return report(Error{Errc::invalid_argument, fmt::format("{}: the output would overwrite the input", o.out)});
  if (out_ext == ".laz") {
    return report(Error{Errc::invalid_argument, fmt::format("{}: LAZ is read, not written (write .las)", o.out)});
  }
  if (o.scan >= 0 && in_ext != ".e57") return report(Error{Errc::invalid_argument, "--scan applies to E57 input only"});
  // LAS/LAZ -> LAS: record for record.
  if ((in_ext == ".las" || in_ext == ".laz") && out_ext == ".las" && o.scale == 0) {
    auto n = formats::copy_las(o.in, o.out);
    if (!n) return report(n.error());
    if (!o.quiet) fmt::print("{} -> {}: {} points (records as they were)\n", o.in, o.out, *n);
    return kExitOk;
  }
  Result<formats::LoadedCloud> loaded = in_ext == ".e57" && o.scan >= 0 ? formats::read_e57(o.in, static_cast<std::size_t>(o.scan))
                                                                          : formats::read_point_cloud(o.in);
  if (!loaded) return report(loaded.error());
  if (loaded->cloud.empty()) return report(Error{Errc::invalid_argument, fmt::format("{}: the cloud has no points", o.in)});
  Result<void> written;
  if (out_ext == ".e57") {
    written = formats::write_e57(o.out, loaded->cloud);
  } else if (out_ext == ".las" && o.scale > 0) {
    formats::LasWriteOptions lo;
    lo.scale = o.scale;
    lo.comments = {fmt::format("converted from {} ({})", std::filesystem::path(o.in).filename().string(), loaded->format)};
    written = formats::write_las(o.out, loaded->cloud, lo);
  } else {
    formats::CloudWriteOptions wo;
    wo.comments = {fmt::format("converted from {} ({})", std::filesystem::path(o.in).filename().string(), loaded->format)};
    written = formats::write_point_cloud(o.out, loaded->cloud, wo);
  }
  if (!written) return report(written.error());
  if (!o.quiet) {
    fmt::print("{} -> {}: {} points", o.in, o.out, loaded->cloud.size());
    if (loaded->dropped_non_finite > 0) fmt::print(" ({} invalid or non-finite dropped)", loaded->dropped_non_finite);
    fmt::print("\n");
  }
  return kExitOk;
}

const RegisterCommand registered_convert([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<ConvertOptions>();
  auto* cmd = app.add_subcommand("convert", "Convert a point cloud: PLY, PCD, XYZ, LAS, LAZ, E57 in; PLY, PCD, XYZ, LAS, E57 out");
  cmd->add_option("in", o->in, "Input cloud (.ply .pcd .xyz .pts .txt .csv .asc .las .laz .e57)")->required();
  cmd->add_option("out", o->out, "Output cloud (.ply .pcd .xyz .txt .csv .las .e57)")->required();
  cmd->add_option("--scan", o->scan, "E57 input: convert only scan N (from 0; default: every scan, poses applied)");
  cmd->add_option("--scale", o->scale, "LAS output: coordinate resolution in metres (default: 0.1 mm, or the input LAS's own)");
  cmd->add_flag("--quiet", o->quiet, "Print nothing on success");
  cmd->callback([o, &exit_code] { exit_code = run_convert(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
