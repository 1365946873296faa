// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan stitch TILE.ome.tif... --out DIR: registers the tiles of a tile scan offline (issue 21) and
// writes positions.csv (refined), fused.ome.tif and fused.ome.zarr (linear blending) and report.json (pairwise shifts,
// correlations, residuals after the global fit, links dropped). The nominal layout comes from each
// file's OME-XML (first Plane's PositionX/PositionY/PositionZ, Pixels' PhysicalSizeX/Y/Z), or from
// --positions FILE.csv (file,x_um,y_um[,z_um]). docs/processing-stitch.md.
#include <chrono>
#include <cmath>
#include <fstream>
#include <future>
#include <map>
#include <optional>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "common.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/stitch.hpp"
#include "lithoscan/processing/stitch_outputs.hpp"

namespace lithoscan::cli {
namespace {

namespace stitch = processing::stitch;
namespace fs = std::filesystem;

struct StitchCliOptions {
  std::vector<std::string> tiles;
  std::string out;
  std::string positions;
  processing::StitchStepOptions step;  // --channel, --max-shift, ...: the step's parameters
  bool quiet = false;
};

struct StagePosition {
  double x_um = 0, y_um = 0, z_um = 0;
};

Error bad(std::string message) { return Error{Errc::invalid_argument, std::move(message)}; }

// Length in um from an OME length and its unit (default um, as the OME schema's default).
std::optional<double> to_um(double v, const std::string& unit) {
  if (unit.empty() || unit == "µm" || unit == "um" || unit == "\xC2\xB5m" || unit == "reference frame") return v;
  if (unit == "nm") return v * 1e-3;
  if (unit == "mm") return v * 1e3;
  if (unit == "cm") return v * 1e4;
  if (unit == "m") return v * 1e6;
  return std::nullopt;
}

// An attribute's value in one XML start tag (no entities in numbers and units but µ, which OME spells
// as the character itself).
std::optional<std::string> attribute(std::string_view tag, std::string_view name) {
  std::size_t pos = 0;
  while ((pos = tag.find(name, pos)) != std::string_view::npos) {
    const bool starts = pos > 0 && (tag[pos - 1] == ' ' || tag[pos - 1] == '\t' || tag[pos - 1] == '\n');
    std::size_t eq = pos + name.size();
    while (eq < tag.size() && tag[eq] == ' ') ++eq;
    if (starts && eq < tag.size() && tag[eq] == '=') {
      std::size_t q = eq + 1;
      while (q < tag.size() && tag[q] == ' ') ++q;
      if (q >= tag.size()) return std::nullopt;
      const char quote = tag[q];
      const std::size_t end = tag.find(quote, q + 1);
      if (end == std::string_view::npos) return std::nullopt;
      return std::string(tag.substr(q + 1, end - q - 1));
    }
    pos += name.size();
  }
  return std::nullopt;
}

// The stage position of a tile from the first Plane element of its OME-XML.
Result<StagePosition> ome_position(const std::string& file, const std::string& xml) {
  const std::size_t start = xml.find("<Plane ");
  if (start == std::string::npos) return std::unexpected(bad(fmt::format("{}: no Plane element in its OME-XML: no stage position (give --positions FILE.csv)", file)));
  const std::size_t end = xml.find('>', start);
  const std::string_view tag = std::string_view(xml).substr(start, end == std::string::npos ? std::string::npos : end - start);
  StagePosition p;
  auto read = [&](const char* axis, double& into, bool required) -> Result<void> {
    const std::string name = fmt::format("Position{}", axis);
    const auto v = attribute(tag, name);
    if (!v) {
      if (required) {
        return std::unexpected(bad(fmt::format("{}: its OME-XML Plane has no {}: no stage position (give --positions FILE.csv)", file, name)));
      }
      return {};
    }
    char* e = nullptr;
    const double d = std::strtod(v->c_str(), &e);
    if (e == v->c_str() || !std::isfinite(d)) return std::unexpected(bad(fmt::format("{}: Plane {}=\"{}\" is not a number", file, name, *v)));
    const auto u = to_um(d, attribute(tag, name + "Unit").value_or(""));
    if (!u) return std::unexpected(bad(fmt::format("{}: Plane {}Unit \"{}\" is not a length unit", file, name, attribute(tag, name + "Unit").value_or(""))));
    into = *u;
    return {};
  };
  if (auto r = read("X", p.x_um, true); !r) return std::unexpected(r.error());
  if (auto r = read("Y", p.y_um, true); !r) return std::unexpected(r.error());
  if (auto r = read("Z", p.z_um, false); !r) return std::unexpected(r.error());
  return p;
}

// --positions FILE.csv: file,x_um,y_um[,z_um] per line (a header line starting with "file" is skipped);
// a tile is found by the path as given or by its file name.
Result<std::map<std::string, StagePosition>> read_positions_csv(const std::string& path) {
  std::ifstream in(path);
  if (!in) return std::unexpected(Error{Errc::not_found, fmt::format("{}: cannot read the positions file", path)});
  std::map<std::string, StagePosition> out;
  std::string line;
  int no = 0;
  while (std::getline(in, line)) {
    ++no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty() || line[0] == '#' || line.rfind("file", 0) == 0) continue;
    std::vector<std::string> f;
    std::size_t pos = 0;
    for (;;) {
      const std::size_t c = line.find(',', pos);
      f.push_back(line.substr(pos, c == std::string::npos ? std::string::npos : c - pos));
      if (c == std::string::npos) break;
      pos = c + 1;
    }
    if (f.size() < 3 || f.size() > 4) return std::unexpected(bad(fmt::format("{}:{}: expected file,x_um,y_um[,z_um]", path, no)));
    StagePosition p;
    double* into[3] = {&p.x_um, &p.y_um, &p.z_um};
    for (std::size_t k = 1; k < f.size(); ++k) {
      char* e = nullptr;
      *into[k - 1] = std::strtod(f[k].c_str(), &e);
      if (e == f[k].c_str() || !std::isfinite(*into[k - 1])) return std::unexpected(bad(fmt::format("{}:{}: '{}' is not a number", path, no, f[k])));
    }
    out[f[0]] = p;
  }
  return out;
}

int run_stitch(const StitchCliOptions& o) {
  using Clock = std::chrono::steady_clock;
  const auto started = Clock::now();
  std::map<std::string, StagePosition> csv;
  if (!o.positions.empty()) {
    auto c = read_positions_csv(o.positions);
    if (!c) return report(c.error());
    csv = std::move(*c);
  }
  // Check every file before reading pixels: positions, voxel size, type.
  struct Input {
    std::string file;
    formats::TiffStackInfo info;
    std::uint32_t channel = 0;
    StagePosition position;
  };
  std::vector<Input> inputs;
  for (const auto& file : o.tiles) {
    Input in;
    in.file = file;
    auto info = formats::probe_tiff(file);
    if (!info) return report(info.error());
    in.info = std::move(*info);
    if (!o.step.channel.empty()) {
      auto c = formats::find_channel(in.info, o.step.channel);
      if (!c) return report(Error{c.error().code, fmt::format("{}: {}", file, c.error().message)});
      in.channel = *c;
    }
    if (!in.info.voxel_known) {
      return report(bad(fmt::format("{}: no physical pixel size (OME-XML PhysicalSizeX/Y/Z) in the file", file)));
    }
    if (auto it = csv.count(file) ? csv.find(file) : csv.find(fs::path(file).filename().string()); it != csv.end()) {
      in.position = it->second;
    } else {
      if (!in.info.ome) {
        return report(bad(fmt::format("{}: not an OME-TIFF, so no stage position (give --positions FILE.csv)", file)));
      }
      auto p = ome_position(file, in.info.description);
      if (!p) return report(p.error());
      in.position = *p;
    }
    if (!inputs.empty()) {
      const auto& a = inputs.front().info.voxel;
      const auto& b = in.info.voxel;
      auto differs = [](double p, double q) { return std::abs(p - q) > 1e-6 * std::max(std::abs(p), std::abs(q)); };
      if (differs(a.x_um, b.x_um) || differs(a.y_um, b.y_um) || differs(a.z_um, b.z_um)) {
        return report(bad(fmt::format("{}: voxel size {} x {} x {} um differs from {}'s {} x {} x {} um (mixed pixel sizes)", file,
                                      b.x_um, b.y_um, b.z_um, inputs.front().file, a.x_um, a.y_um, a.z_um)));
      }
      if (in.info.pixel_type != inputs.front().info.pixel_type) {
        return report(bad(fmt::format("{}: pixel type {} differs from {}'s {}", file, pixel_type_name(in.info.pixel_type),
                                      inputs.front().file, pixel_type_name(inputs.front().info.pixel_type))));
      }
    }
    inputs.push_back(std::move(in));
  }
  const VoxelSize voxel = inputs.front().info.voxel;
  const stitch::StitchOptions so = o.step.params(voxel);
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return report(Error{Errc::io_error, fmt::format("{}: cannot create the output folder: {}", o.out, ec.message())});
  const fs::path out(o.out);
  for (const char* name : {"fused.ome.tif", "positions.csv", "report.json"}) fs::remove(out / name, ec);
  fs::remove_all(out / "fused.ome.zarr", ec);

  stitch::Stitcher stitcher(so);
  // Tiles arrive as in a scan: the next one is read while the current one is registered.
  double read_seconds = 0;
  auto read = [&](std::size_t i) {
    return std::async(std::launch::async, [&, i] {
      const auto t0 = Clock::now();
      auto stack = formats::read_tiff_channel(inputs[i].file, inputs[i].channel);
      if (stack) stack->set_voxel_size(voxel);
      return std::make_pair(std::move(stack), std::chrono::duration<double>(Clock::now() - t0).count());
    });
  };
  auto next = read(0);
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    auto [stack, seconds] = next.get();
    if (i + 1 < inputs.size()) next = read(i + 1);
    read_seconds += seconds;
    if (!stack) {
      if (next.valid()) next.wait();
      return report(stack.error());
    }
    const auto& in = inputs[i];
    const stitch::Vec3 nominal{in.position.x_um / voxel.x_um, in.position.y_um / voxel.y_um, in.position.z_um / voxel.z_um};
    auto added = stitcher.add_tile(in.file, std::move(*stack), nominal);
    if (!added) {
      if (next.valid()) next.wait();
      return report(added.error());
    }
  }
  const auto& first = inputs.front().info;
  const std::string channel_name = inputs.front().channel < first.channel_names.size() ? first.channel_names[inputs.front().channel] : "channel0";
  stitch::FusedFiles fused(out, voxel, channel_name);
  const auto t_fuse = Clock::now();
  auto result = stitcher.finish(fused.sink());
  if (!result) return report(result.error());
  if (auto c = fused.close(); !c) return report(c.error());
  const double fuse_seconds = std::chrono::duration<double>(Clock::now() - t_fuse).count();

  // positions.csv: refined positions in um (the frame of the nominal ones; tile 0 keeps its place).
  std::vector<stitch::TileRecord> records;
  for (const auto& in : inputs) records.push_back({in.file, {in.position.x_um, in.position.y_um, in.position.z_um}});
  if (auto w = stitch::write_positions_csv(out / "positions.csv", records, *result, voxel); !w) return report(w.error());
  nlohmann::json j = stitch::stitch_report(stitcher, records, *result, voxel);
  const double total = std::chrono::duration<double>(Clock::now() - started).count();
  j["seconds"] = {{"read", read_seconds}, {"register", result->register_seconds}, {"fit", result->fit_seconds}, {"fuse_and_write", fuse_seconds},
                  {"zarr", fused.zarr_seconds()}, {"total", total}};
  if (auto w = write_file_atomic(out / "report.json", j.dump(2) + "\n"); !w) return report(w.error());
  if (!o.quiet) {
    fmt::print("{} tiles, {} links ({} dropped), residual rms {:.3f} px, max {:.3f} px; fused {} x {} x {} in {:.1f} s\n", inputs.size(),
               result->links.size(), result->dropped, result->rms_residual, result->max_residual, result->size[0], result->size[1],
               result->size[2], total);
    for (const auto& l : result->links) {
      if (!l.used) fmt::print("  link {} - {} dropped: {}\n", inputs[l.a].file, inputs[l.b].file, l.dropped);
    }
    print_files({out / "positions.csv", out / "fused.ome.tif", out / "fused.ome.zarr", out / "report.json"});
  }
  return kExitOk;
}

const RegisterCommand registered_stitch([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<StitchCliOptions>();
  auto* cmd = app.add_subcommand("stitch", "Stitch tile scans: register the overlaps, fit the positions, fuse one volume");
  cmd->add_option("tiles", o->tiles, "Tile stacks (OME-TIFF with Plane PositionX/Y[/Z] and PhysicalSizeX/Y/Z)")->required();
  cmd->add_option("--out", o->out, "Output folder: positions.csv, fused.ome.tif, fused.ome.zarr, report.json")->required();
  cmd->add_option("--positions", o->positions, "Nominal positions instead of the OME-XML: CSV file,x_um,y_um[,z_um]");
  o->step.add_to(*cmd);
  cmd->add_flag("--quiet", o->quiet, "Print nothing on success");
  cmd->callback([o, &exit_code] { exit_code = run_stitch(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
