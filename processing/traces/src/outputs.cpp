// SPDX-License-Identifier: GPL-3.0-or-later
// The files of a trace run (docs/processing-traces.md lists them with their columns and units).
#include <chrono>
#include <future>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/memory.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/png.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::processing::traces {
namespace {

// Planar channels to interleaved rows for PNG.
std::vector<std::uint8_t> interleave(const Planes<std::uint8_t>& img) {
  std::vector<std::uint8_t> out(img.pixels() * static_cast<std::size_t>(img.channels));
  for (int c = 0; c < img.channels; ++c) {
    const std::uint8_t* p = img.plane(c);
    for (std::size_t i = 0; i < img.pixels(); ++i) out[i * static_cast<std::size_t>(img.channels) + static_cast<std::size_t>(c)] = p[i];
  }
  return out;
}

Result<void> png(const std::filesystem::path& file, const Planes<std::uint8_t>& img) {
  const auto rows = interleave(img);
  return formats::write_png(file, rows, static_cast<std::uint32_t>(img.width), static_cast<std::uint32_t>(img.height), img.channels);
}

constexpr Rgb kNormalColour{230, 30, 30};
constexpr Rgb kTextureColour{30, 120, 255};

}  // namespace

Result<std::vector<std::filesystem::path>> write_trace_outputs(const TraceResult& r, const PointCloud& cloud, const std::filesystem::path& dir) {
  const auto t0 = std::chrono::steady_clock::now();
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return fail(Errc::io_error, "cannot create {}: {}", dir.string(), ec.message());
  std::vector<std::filesystem::path> files;
  const int W = r.raster.width, H = r.raster.height;

  // The images, encoded in parallel with the text and PLY files below.
  std::vector<std::pair<std::string, Planes<std::uint8_t>>> images;
  if (!r.raster.texture.empty()) images.emplace_back("texture.png", r.raster.texture);
  images.emplace_back("normal.png", encode_normal_map(r.raster.normal, r.raster.mask));
  if (!r.texture_edges.empty()) images.emplace_back("edges-texture.png", r.texture_edges);
  images.emplace_back("edges-normal.png", r.normal_edges);
  {
    Planes<std::uint8_t> fused(W, H, 3, 0);
    auto paint = [&](const std::vector<Chain>& chains, Rgb c) {
      for (const auto& ch : chains)
        for (const auto& p : ch)
          for (int k = 0; k < 3; ++k) fused.at(p[0], p[1], k) = c[static_cast<std::size_t>(k)];
    };
    paint(r.fusion.texture_dropped, Rgb{110, 110, 110});
    paint(r.fusion.texture_kept, kTextureColour);
    paint(r.fusion.normal, kNormalColour);
    images.emplace_back("edges-fused.png", std::move(fused));
  }
  // Two encoders, each taking every other image (PNG's deflate is the slow part).
  auto encode = [&](std::size_t first) -> Result<void> {
    for (std::size_t i = first; i < images.size(); i += 2) LITHOSCAN_TRY(png(dir / images[i].first, images[i].second));
    return {};
  };
  auto image_job = std::async(std::launch::async, encode, std::size_t{0});
  auto image_job2 = std::async(std::launch::async, encode, std::size_t{1});

  std::string csv = "trace_id,seq,x,y,z,source\n";
  Polylines lines;
  lines.unit = "m";
  for (const auto& t : r.traces) {
    for (std::size_t k = 0; k < t.points.size(); ++k) {
      csv += fmt::format("{},{},{:.4f},{:.4f},{:.4f},{}\n", t.id, k, t.points[k].x(), t.points[k].y(), t.points[k].z(), t.source);
    }
    lines.lines.push_back(t.points);
    lines.labels.push_back(t.source);
  }
  auto csv_ok = write_file_atomic(dir / "traces.csv", csv);
  formats::PlyWriteOptions opt;
  opt.comments.push_back("lithoscan discontinuity traces; vertex property 'line' = trace_id of traces.csv");
  auto ply_ok = formats::write_ply(dir / "traces.ply", lines, opt);

  // The cloud with its trace points highlighted: a point is on a trace when its pixel (or a neighbour)
  // is on a kept chain.
  PointCloud marked;
  marked.unit = cloud.unit;
  marked.points = cloud.points;
  marked.colors = cloud.has_colors() ? cloud.colors : std::vector<Rgb>(cloud.size(), Rgb{160, 160, 160});
  auto& flag = marked.scalars["trace"];
  flag.assign(cloud.size(), 0.0f);
  Mask kind(W, H, 1, 0);  // 1 texture, 2 normal
  for (const auto& c : r.fusion.texture_kept)
    for (const auto& p : c) kind.at(p[0], p[1]) = 1;
  for (const auto& c : r.fusion.normal)
    for (const auto& p : c) kind.at(p[0], p[1]) = 2;
  std::size_t on_trace = 0;
  for (std::size_t i = 0; i < cloud.size() && i < r.mesh.point_vertex.size(); ++i) {
    const std::int64_t v = r.mesh.point_vertex[i];
    if (v < 0 || static_cast<std::size_t>(v) >= r.uv.uv.size()) continue;
    const Eigen::Vector2d px = uv_to_pixel(r.raster, r.uv.uv[static_cast<std::size_t>(v)]);
    const int x = static_cast<int>(std::floor(px.x())), y = static_cast<int>(std::floor(px.y()));
    std::uint8_t k = 0;
    for (int j = -1; j <= 1; ++j)
      for (int q = -1; q <= 1; ++q) {
        const int xx = x + q, yy = y + j;
        if (xx >= 0 && yy >= 0 && xx < W && yy < H) k = std::max(k, kind.at(xx, yy));
      }
    if (k == 0) continue;
    ++on_trace;
    flag[i] = static_cast<float>(k);
    marked.colors[i] = k == 2 ? kNormalColour : kTextureColour;
  }
  formats::PlyWriteOptions copt;
  copt.comments.push_back("lithoscan traces on the input cloud; scalar 'trace': 0 none, 1 texture, 2 normal");
  auto cloud_ok = formats::write_ply(dir / "traces-on-cloud.ply", marked, copt);

  auto images_ok = image_job.get();
  auto images_ok2 = image_job2.get();
  LITHOSCAN_TRY(csv_ok);
  LITHOSCAN_TRY(ply_ok);
  LITHOSCAN_TRY(cloud_ok);
  LITHOSCAN_TRY(images_ok);
  LITHOSCAN_TRY(images_ok2);
  files.push_back(dir / "traces.csv");
  files.push_back(dir / "traces.ply");
  files.push_back(dir / "traces-on-cloud.ply");
  for (const auto& [name, img] : images) files.push_back(dir / name);

  nlohmann::json report = r.report;
  report["traces"]["cloud_points_on_traces"] = on_trace;
  const double out_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  nlohmann::json timings = nlohmann::json::object();
  double total = 0;
  for (const auto& [stage, s] : r.timings_s) {
    timings[stage] = s;
    total += s;
  }
  timings["outputs"] = out_s;
  total += out_s;
  timings["total"] = total;
  report["timings_s"] = timings;
  report["memory"] = {{"peak_rss_bytes", peak_rss_bytes()}};
  nlohmann::json names = nlohmann::json::array();
  for (const auto& f : files) names.push_back(f.filename().string());
  names.push_back("report.json");
  report["files"] = names;
  LITHOSCAN_TRY(write_file_atomic(dir / "report.json", report.dump(2) + "\n"));
  files.push_back(dir / "report.json");
  return files;
}

}  // namespace lithoscan::processing::traces
