// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan inspect: what a TIFF stack or an OME-Zarr holds (kind, sizes, channels, voxel size, the
// OME-Zarr's pyramid levels), and optionally one
// slice of one channel as a PNG for a quick look; or what a point cloud file holds (format, version,
// counts, bounds, scans and their poses, VLRs and attributes) for PLY, PCD, XYZ, LAS, LAZ and E57.
#include <algorithm>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "common.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ome_zarr.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/formats/png.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

namespace lithoscan::cli {
namespace {

struct InspectOptions {
  std::string file;
  std::string channel = "0";
  std::int64_t slice = -1;
  std::uint32_t level = 0;  // OME-Zarr: the pyramid level for --png
  std::string png;
};

int write_png(const InspectOptions& o, const ImageStack& stack);

int inspect_zarr(const InspectOptions& o) {
  auto info = formats::probe_ome_zarr(o.file);
  if (!info) return report(info.error());
  fmt::print("{}: OME-Zarr (NGFF 0.4, Zarr v2), {}, {} levels{}\n", o.file, info->compressor, info->levels.size(),
             info->complete ? "" : ", incomplete (still being written or cut short)");
  fmt::print("  {} x {} pixels, {} slices, {} channels ({}), {}\n", info->width, info->height, info->slices, info->channels,
             fmt::join(info->channel_names, ", "), pixel_type_name(info->pixel_type));
  if (info->voxel_known) {
    fmt::print("  voxel size {:.4g} x {:.4g} x {:.4g} um\n", info->voxel.x_um, info->voxel.y_um, info->voxel.z_um);
  } else {
    fmt::print("  voxel size not (fully) recorded: x {} y {} z {} um\n", info->voxel.x_um, info->voxel.y_um, info->voxel.z_um);
  }
  for (const auto& l : info->levels) {
    fmt::print("  level {}: {} x {} x {}, chunks {} x {} x {}, voxel {:.4g} x {:.4g} x {:.4g} um\n", l.path, l.width, l.height, l.slices, l.chunk[2],
               l.chunk[1], l.chunk[0], l.scale.x_um, l.scale.y_um, l.scale.z_um);
  }
  if (o.png.empty()) return kExitOk;
  auto channel = formats::find_channel(formats::as_stack_info(*info), o.channel);
  if (!channel) return report(channel.error());
  if (o.level >= info->levels.size()) {
    return report(Error{Errc::invalid_argument, fmt::format("--level {} is out of range (0 to {})", o.level, info->levels.size() - 1)});
  }
  auto stack = formats::read_ome_zarr(o.file, *channel, o.level);
  if (!stack) return report(stack.error());
  return write_png(o, *stack);
}

bool is_cloud(const std::string& file) {
  std::string e = std::filesystem::path(file).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  for (const char* x : {".ply", ".pcd", ".las", ".laz", ".e57", ".xyz", ".pts", ".txt", ".csv", ".asc"}) {
    if (e == x) return true;
  }
  return false;
}

int inspect_cloud(const InspectOptions& o) {
  std::string e = std::filesystem::path(o.file).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (e == ".las" || e == ".laz") {
    auto r = formats::LasReader::open(o.file);
    if (!r) return report(r.error());
    const auto& h = r->header();
    fmt::print("{}: {} {}.{}, point format {} ({}-byte records{}), {} points\n", o.file, h.compressed ? "LAZ" : "LAS", h.version_major,
               h.version_minor, h.point_format, h.record_length,
               h.record_length > formats::las_point_size(h.point_format)
                   ? fmt::format(", {} extra bytes", h.record_length - formats::las_point_size(h.point_format))
                   : std::string(),
               h.point_count);
    fmt::print("  software '{}', system '{}', created day {} of {}\n", h.generating_software, h.system_identifier, h.creation_day, h.creation_year);
    fmt::print("  scale {} {} {}, offset {} {} {}\n", h.scale[0], h.scale[1], h.scale[2], h.offset[0] + 0.0, h.offset[1] + 0.0, h.offset[2] + 0.0);
    fmt::print("  header bounds x {:.3f} to {:.3f}, y {:.3f} to {:.3f}, z {:.3f} to {:.3f}\n", h.min[0], h.max[0], h.min[1], h.max[1], h.min[2], h.max[2]);
    fmt::print("  points by return {}\n", fmt::join(h.points_by_return.begin(), h.points_by_return.begin() + (h.version_minor >= 4 ? 15 : 5), " "));
    for (const auto& v : r->vlrs()) {
      fmt::print("  {} '{}' {} '{}', {} bytes\n", v.extended ? "EVLR" : "VLR", v.user_id, v.record_id, v.description, v.data.size());
    }
    for (const auto& x : r->extra_bytes()) fmt::print("  extra bytes '{}': data type {}, {} bytes, '{}'\n", x.name, x.data_type, x.size(), x.description);
    if (const auto wkt = formats::las_crs_wkt(r->vlrs()); !wkt.empty()) {
      fmt::print("  CRS (OGC WKT, header WKT bit {}): {}\n", (h.global_encoding & 16) != 0 ? "set" : "NOT set", wkt);
    }
  } else if (e == ".e57") {
    auto r = formats::E57Reader::open(o.file);
    if (!r) return report(r.error());
    fmt::print("{}: E57 {}.{} ('{}'), {} scans, {} images\n", o.file, r->version_major(), r->version_minor(), r->library_version(), r->scans().size(),
               r->images());
    if (!r->coordinate_metadata().empty()) fmt::print("  coordinate metadata (CRS): {}\n", r->coordinate_metadata());
    for (std::size_t i = 0; i < r->scans().size(); ++i) {
      const auto& s = r->scans()[i];
      std::vector<std::string> fields;
      for (const auto& f : s.fields) fields.push_back(fmt::format("{} ({}{})", f.name, f.type, f.type == "Float" ? (f.single ? " single" : " double") : fmt::format(" {} bits", f.bits)));
      fmt::print("  scan {} '{}' {}: {} records, {} coordinates\n", i, s.name, s.guid, s.records, s.spherical ? "spherical" : "cartesian");
      if (s.has_pose) {
        fmt::print("    pose: rotation w {:.6f} x {:.6f} y {:.6f} z {:.6f}, translation {:.4f} {:.4f} {:.4f}\n", s.rotation.w(), s.rotation.x(), s.rotation.y(),
                   s.rotation.z(), s.translation.x(), s.translation.y(), s.translation.z());
      } else {
        fmt::print("    pose: none (identity)\n");
      }
      fmt::print("    fields: {}\n", fmt::join(fields, ", "));
    }
  }
  // Every format: the points as read (E57 and LAS included): counts, bounds, attributes.
  auto loaded = formats::read_point_cloud(o.file);
  if (!loaded) return report(loaded.error());
  const auto& c = loaded->cloud;
  fmt::print("{}: {} ({} points in the file, {} read, {} dropped as invalid or non-finite), unit {}\n", e == ".las" || e == ".laz" || e == ".e57" ? "  read" : o.file,
             loaded->format, loaded->points_in_file, c.size(), loaded->dropped_non_finite, c.unit);
  if (!c.empty()) {
    Eigen::Vector3d lo = c.points[0], hi = c.points[0];
    for (const auto& p : c.points) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
    fmt::print("  bounds x {:.4f} to {:.4f}, y {:.4f} to {:.4f}, z {:.4f} to {:.4f}\n", lo.x(), hi.x(), lo.y(), hi.y(), lo.z(), hi.z());
  }
  std::vector<std::string> attrs;
  if (c.has_colors()) attrs.emplace_back("colour");
  if (c.has_intensity()) attrs.emplace_back("intensity");
  if (c.has_normals()) attrs.emplace_back("normals");
  for (const auto& [name, v] : c.scalars) {
    if (v.size() != c.size() || v.empty() || name == "gps_time_lo") continue;
    if (name == "gps_time") {
      // GPS time in double precision (gps_time + gps_time_lo): seconds of ~1e8 to the microsecond.
      const auto t = formats::las_gps_time(c);
      const auto [mn, mx] = std::minmax_element(t.begin(), t.end());
      attrs.push_back(fmt::format("gps_time [{:.6f}, {:.6f}]", *mn, *mx));
      continue;
    }
    const auto [mn, mx] = std::minmax_element(v.begin(), v.end());
    attrs.push_back(fmt::format("{} [{:.6g}, {:.6g}]", name, *mn, *mx));
  }
  fmt::print("  attributes: {}\n", attrs.empty() ? std::string("none") : fmt::format("{}", fmt::join(attrs, ", ")));
  return kExitOk;
}

int write_png(const InspectOptions& o, const ImageStack& stack) {
  if (stack.depth() == 0) return report(Error{Errc::invalid_argument, fmt::format("{}: no slice stored", o.file)});
  const auto z = o.slice < 0 ? stack.depth() / 2 : static_cast<std::size_t>(o.slice);
  if (z >= stack.depth()) return report(Error{Errc::invalid_argument, fmt::format("--slice {} is out of range (0 to {})", z, stack.depth() - 1)});
  auto png = formats::frame_to_png(stack.slice(z));
  if (!png) return report(png.error());
  if (auto r = write_file_atomic(o.png, *png); !r) return report(r.error());
  fmt::print("  slice {} of channel '{}' written to {}\n", z, stack.channel(), o.png);
  return kExitOk;
}

int run_inspect(const InspectOptions& o) {
  if (formats::is_ome_zarr(o.file)) return inspect_zarr(o);
  if (o.level != 0) return report(Error{Errc::invalid_argument, "--level applies to OME-Zarr stacks only"});
  if (is_cloud(o.file)) {
    if (!o.png.empty()) return report(Error{Errc::invalid_argument, "--png applies to TIFF stacks only"});
    return inspect_cloud(o);
  }
  auto info = formats::probe_tiff(o.file);
  if (!info) return report(info.error());
  const char* kind = info->kind == formats::TiffKind::ome ? "OME-TIFF" : info->kind == formats::TiffKind::imagej ? "ImageJ TIFF" : "TIFF";
  fmt::print("{}: {}, {} pages\n", o.file, kind, info->pages);
  fmt::print("  {} x {} pixels, {} slices, {} channels ({}), {}\n", info->width, info->height, info->slices, info->channels,
             fmt::join(info->channel_names, ", "), pixel_type_name(info->pixel_type));
  if (info->voxel_known) {
    fmt::print("  voxel size {:.4g} x {:.4g} x {:.4g} um\n", info->voxel.x_um, info->voxel.y_um, info->voxel.z_um);
  } else {
    fmt::print("  voxel size not (fully) recorded: x {} y {} z {} um\n", info->voxel.x_um, info->voxel.y_um, info->voxel.z_um);
  }
  if (info->ome && !info->ome->objective_name.empty()) {
    fmt::print("  objective {} (NA {}), laser {} nm\n", info->ome->objective_name, info->ome->objective_na.value_or(0),
               info->ome->laser_nm.value_or(0));
  }
  if (o.png.empty()) return kExitOk;
  auto channel = formats::find_channel(*info, o.channel);
  if (!channel) return report(channel.error());
  auto stack = formats::read_tiff_channel(o.file, *channel);
  if (!stack) return report(stack.error());
  return write_png(o, *stack);
}

const RegisterCommand registered_inspect([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<InspectOptions>();
  auto* cmd = app.add_subcommand("inspect", "Describe a TIFF stack or an OME-Zarr (optionally export a slice as PNG) or a point cloud file (PLY, PCD, XYZ, LAS, LAZ, E57)");
  cmd->add_option("file", o->file, "TIFF, OME-TIFF, ImageJ stack or OME-Zarr directory, or a point cloud")->required();
  cmd->add_option("--channel", o->channel, "Channel name or index (for --png)")->capture_default_str();
  cmd->add_option("--slice", o->slice, "Slice index (for --png; default: the middle one)");
  cmd->add_option("--level", o->level, "OME-Zarr pyramid level (for --png; default 0, full resolution)");
  cmd->add_option("--png", o->png, "Write the slice as an 8-bit PNG (contrast stretched)");
  cmd->callback([o, &exit_code] { exit_code = run_inspect(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
