// SPDX-License-Identifier: GPL-3.0-or-later
#include "surface_input.hpp"

#include "common.hpp"
#include "lithoscan/core/files.hpp"

#include <algorithm>
#include <cctype>
#include <filesystem>

#include <fmt/format.h>

#include "lithoscan/formats/obj.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

namespace lithoscan::cli {

Result<SurfaceInput> read_surface_input(const std::string& file, bool verbose) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return fail(Errc::not_found, "{}: no such file", file);
  std::string ext = std::filesystem::path(file).extension().string();
  for (auto& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  SurfaceInput in;
  if (ext == ".obj") {
    auto m = formats::read_obj(file);
    if (!m) return fail(m.error());
    in.format = "obj";
    in.mesh = std::move(*m);
  } else if (ext == ".ply") {
    auto d = formats::read_ply(file);
    if (!d) return fail(d.error());
    in.format = "ply/" + d->format;
    if (!d->faces.empty()) {
      auto m = formats::to_mesh(std::move(*d));
      if (!m) return fail(m.error());
      in.mesh = std::move(*m);
    } else {
      in.cloud = std::move(d->vertices);
    }
  } else {
    auto loaded = formats::read_point_cloud(file);
    if (!loaded) return fail(loaded.error());
    in.format = loaded->format;
    if (loaded->dropped_non_finite > 0 && verbose) {
      fmt::print(stderr, "lithoscan: {} of {} points with NaN or infinite coordinates dropped\n", loaded->dropped_non_finite, loaded->points_in_file);
    }
    in.cloud = std::move(loaded->cloud);
  }
  if (in.mesh) {
    if (in.mesh->faces.empty()) return fail(Errc::invalid_argument, "{}: the mesh has no faces", file);
    in.cloud.unit = in.mesh->unit;
    in.cloud.points = in.mesh->vertices;
    in.cloud.colors = in.mesh->colors;
    return in;
  }
  if (in.cloud.empty()) return fail(Errc::invalid_argument, "{}: the cloud has no points", file);
  const auto usable = std::count_if(in.cloud.points.begin(), in.cloud.points.end(), [](const Eigen::Vector3d& q) { return q.allFinite(); });
  if (usable < 3) return fail(Errc::invalid_argument, "{}: the cloud has {} usable points (at least 3 are needed to triangulate)", file, usable);
  return in;
}

Result<void> check_out_folder(const std::string& out) {
  std::error_code ec;
  if (std::filesystem::exists(out, ec) && !std::filesystem::is_directory(out, ec)) {
    return fail(Errc::invalid_argument, "--out {}: exists and is not a folder", out);
  }
  return {};
}

Result<void> feed_cloud(processing::SectorConsumer& consumer, const PointCloud& cloud, std::size_t chunk,
                        const std::function<void(std::size_t)>& progress) {
  const auto total = static_cast<std::uint32_t>((cloud.size() + chunk - 1) / chunk);
  for (std::size_t b = 0, k = 0; b < cloud.size(); b += chunk, ++k) {
    const std::size_t e = std::min(cloud.size(), b + chunk);
    PointSector s;
    s.index = static_cast<std::uint32_t>(k);
    s.sectors_total = total;
    s.points.points.assign(cloud.points.begin() + static_cast<std::ptrdiff_t>(b), cloud.points.begin() + static_cast<std::ptrdiff_t>(e));
    if (cloud.has_intensity()) {
      s.points.intensity.assign(cloud.intensity.begin() + static_cast<std::ptrdiff_t>(b), cloud.intensity.begin() + static_cast<std::ptrdiff_t>(e));
    }
    LITHOSCAN_TRY(consumer.consume(s));
    if (progress) progress(e);
  }
  return {};
}

int print_report_json(const std::string& dir) {
  auto text = read_file(std::filesystem::path(dir) / "report.json");
  if (!text) return report(text.error());
  fmt::print("{}", *text);
  return kExitOk;
}

}  // namespace lithoscan::cli
