// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/runner/stored_run.hpp"

#include <algorithm>
#include <cstdio>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/run_folder.hpp"
#include "lithoscan/formats/tiff_reader.hpp"

namespace lithoscan::processing {
namespace fs = std::filesystem;
using nlohmann::json;

Result<StoredRun> open_stored_run(const fs::path& folder) {
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) return fail(Errc::not_found, "{}: no such run folder", folder.string());
  auto text = read_file(folder / "run.json");
  if (!text) return fail(Errc::not_found, "{}: not a run folder (no run.json)", folder.string());
  json run;
  try {
    run = json::parse(*text);
  } catch (const json::exception& e) {
    return fail(Errc::parse_error, "{}: run.json is not valid JSON: {}", folder.string(), e.what());
  }
  // run.json's version (docs/file-formats.md#runjson): 1 is every run.json written so far, and a file
  // without one is taken as 1; a newer one is refused rather than half understood.
  if (!run.is_object()) return fail(Errc::parse_error, "{}: run.json is not a JSON object", folder.string());
  if (const auto v = run.value("version", 1); v > kRunJsonVersion || v < 1) {
    return fail(Errc::invalid_argument, "{}: run.json has version {}; this lithoscan reads versions 1 to {}", folder.string(), v,
                kRunJsonVersion);
  }
  StoredRun out;
  out.folder = folder;
  out.run_id = run.value("run_id", std::string());
  out.kind = run.value("kind", std::string("zstack"));
  out.state = run.value("state", std::string());
  const json plan = run.value("plan", json::object());
  if (plan.contains("processing")) {
    auto doc = parse_config(json{{"processing", plan["processing"]}}.dump(), (folder / "run.json").string() + " plan");
    if (!doc) return fail(doc.error());
    auto steps = parse_steps(*doc->child("processing"));
    if (!steps) return fail(steps.error());
    out.steps = std::move(*steps);
  }
  StepContext& c = out.context;
  c.kind = out.kind;
  c.run_dir = folder;
  try {
    if (out.kind == "zstack") {
      c.channels = run.at("settings").at("channels").get<std::vector<std::string>>();
      const auto v = run.at("derived").at("voxel_size_um").get<std::vector<double>>();
      if (v.size() != 3) return fail(Errc::parse_error, "{}: run.json: derived.voxel_size_um must have 3 values", folder.string());
      c.voxel = VoxelSize{v[0], v[1], v[2]};
      c.slices_planned = plan.at("zstack").at("slices").get<std::uint32_t>();
      out.start_um = plan.at("zstack").value("start_um", 0.0);
      out.step_um = plan.at("zstack").value("step_um", 1.0);
      if (plan.contains("tiles") || plan.contains("timelapse")) {
        // A tile scan or time series: run.json's stacks (tiles per time point, the nominal layout);
        // what is stored counted from tiles/ (every stack complete but the last one may be short).
        const json stacks = run.value("stacks", json::object());
        c.tiles = std::max(1u, stacks.value("tiles", 1u));
        c.time_points = std::max(1u, stacks.value("time_points", 1u));
        for (const auto& t : stacks.value("tiles_list", json::array())) {
          if (t.contains("nominal_um")) c.tile_nominal_um.push_back(t["nominal_um"].get<std::array<double, 2>>());
        }
        for (std::uint32_t s = 0;; ++s) {
          const fs::path file = folder / tile_stack_file(s, c.tiles);
          if (!fs::exists(file, ec)) break;
          auto probe = formats::probe_tiff(file);
          if (!probe) return fail(probe.error().with_context(folder.string()));
          out.stored += probe->slices;
          if (probe->slices < c.slices_planned) break;
        }
      } else {
        auto probe = formats::probe_tiff(folder / "stack.ome.tif");
        if (!probe) return fail(probe.error().with_context(folder.string()));
        out.stored = probe->slices;
      }
    } else if (out.kind == "laser_scan") {
      out.stored = static_cast<std::uint32_t>(formats::stored_sectors(folder).size());
    } else {
      return fail(Errc::parse_error, "{}: run.json: unknown kind '{}'", folder.string(), out.kind);
    }
  } catch (const json::exception& e) {
    return fail(Errc::parse_error, "{}: run.json lacks what processing needs: {}", folder.string(), e.what());
  }
  return out;
}

namespace {

// The stored stacks of a tile scan or time series (tiles/tTTT_tileNNN.ome.tif) in acquisition order:
// time point, then tile.
std::vector<fs::path> stored_tile_files(const fs::path& folder) {
  std::vector<std::pair<std::pair<unsigned, unsigned>, fs::path>> found;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(folder / "tiles", ec)) {
    const std::string name = e.path().filename().string();
    unsigned t = 0, tile = 0;
    char rest[16] = {};
    if (std::sscanf(name.c_str(), "t%u_tile%u%15s", &t, &tile, rest) == 3 && std::string(rest) == ".ome.tif") {
      found.push_back({{t, tile}, e.path()});
    }
  }
  std::sort(found.begin(), found.end());
  std::vector<fs::path> out;
  for (auto& f : found) out.push_back(std::move(f.second));
  return out;
}

// The slices of every stored stack, the index counting over the stacks as the engine's does; a slice's
// z from its Plane's PositionZ (z_of(z) without one).
Result<void> feed_stored_tiles(ProcessingPipeline& pipeline, const fs::path& folder, std::size_t channels, std::uint32_t count,
                               const std::function<double(std::uint32_t)>& z_of, const std::function<bool()>& stop) {
  std::uint32_t k = 0;
  for (const auto& file : stored_tile_files(folder)) {
    if (k >= count) break;
    auto info = formats::probe_tiff(file);
    if (!info) return fail(info.error().with_context("reading the stored tiles for processing"));
    std::vector<ImageStack> stacks;
    for (std::uint32_t c = 0; c < channels; ++c) {
      auto s = formats::read_tiff_channel(file, c);
      if (!s) return fail(s.error().with_context("reading the stored tiles for processing"));
      stacks.push_back(std::move(*s));
    }
    for (std::uint32_t z = 0; z < info->slices && k < count; ++z, ++k) {
      if (stop && stop()) return {};
      const std::size_t plane = channels * z;
      const double z_um = info->ome && plane < info->ome->planes.size() ? info->ome->planes[plane].position_z_um : z_of(z);
      auto frames = std::make_shared<FrameSet>();
      for (auto& s : stacks) {
        Frame f = z < s.depth() ? s.slice(z) : Frame{};
        f.z_index = static_cast<std::int32_t>(z);
        f.z_um = z_um;
        frames->push_back(std::move(f));
      }
      if (auto r = pipeline.feed(k, std::move(frames)); !r) {
        if (r.error().code == Errc::aborted) return {};
        return fail(r.error());
      }
    }
  }
  return {};
}

}  // namespace

Result<void> feed_stored_slices(ProcessingPipeline& pipeline, const fs::path& folder, std::size_t channels, std::uint32_t count,
                                const std::function<double(std::uint32_t)>& z_of, const std::function<bool()>& stop) {
  if (pipeline.empty() || count == 0) return {};
  std::error_code ec;
  if (!fs::exists(folder / "stack.ome.tif", ec) && fs::is_directory(folder / "tiles", ec)) {
    return feed_stored_tiles(pipeline, folder, channels, count, z_of, stop);
  }
  std::vector<ImageStack> stacks;
  for (std::uint32_t c = 0; c < channels; ++c) {
    auto s = formats::read_tiff_channel(folder / "stack.ome.tif", c);
    if (!s) return fail(s.error().with_context("reading the stored slices for processing"));
    stacks.push_back(std::move(*s));
  }
  for (std::uint32_t k = 0; k < count; ++k) {
    if (stop && stop()) return {};
    auto frames = std::make_shared<FrameSet>();
    for (auto& s : stacks) {
      Frame f = k < s.depth() ? s.slice(k) : Frame{};
      f.z_index = static_cast<std::int32_t>(k);
      f.z_um = z_of(k);
      frames->push_back(std::move(f));
    }
    if (auto r = pipeline.feed(k, std::move(frames)); !r) {
      if (r.error().code == Errc::aborted) return {};
      return fail(r.error());
    }
  }
  return {};
}

Result<void> feed_stored_sectors(ProcessingPipeline& pipeline, const fs::path& folder, std::uint32_t count,
                                 const std::function<bool()>& stop) {
  if (pipeline.empty()) return {};
  const auto stored = formats::stored_sectors(folder);
  for (std::uint32_t k = 0; k < count && k < stored.size(); ++k) {
    if (stop && stop()) return {};
    auto sector = formats::read_stored_sector(stored[k]);
    if (!sector) return fail(sector.error().with_context("reading the stored sectors for processing"));
    if (auto r = pipeline.feed_sector(k, std::make_shared<const PointSector>(std::move(*sector))); !r) {
      if (r.error().code == Errc::aborted) return {};
      return fail(r.error());
    }
  }
  return {};
}

Result<void> feed_stored_run(ProcessingPipeline& pipeline, const StoredRun& run) {
  if (run.kind == "laser_scan") return feed_stored_sectors(pipeline, run.folder, run.stored);
  return feed_stored_slices(pipeline, run.folder, run.context.channels.size(), run.stored,
                            [&](std::uint32_t k) { return run.start_um + run.step_um * k; });
}

}  // namespace lithoscan::processing
