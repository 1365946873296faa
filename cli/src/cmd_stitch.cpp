// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan stitch TILE.ome.tif... --out DIR: registers the tiles of a tile scan offline (issue 21) and
// writes positions.csv (refined), fused.ome.tif (linear blending) and report.json (pairwise shifts,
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
#include "lithoscan/formats/ome_tiff_writer.hpp"
#include "lithoscan/formats/tiff_reader.hpp"
#include "lithoscan/processing/stitch.hpp"

namespace lithoscan::cli {
namespace {

namespace stitch = processing::stitch;
namespace fs = std::filesystem;

struct StitchCliOptions {
  std::vector<std::string> tiles;
  std::string out;
  std::string channel;
  std::string positions;
  double max_shift_um = 50;
  double min_correlation = 0.3;
  double max_residual = 2.0;
  double blend = 64;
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

// The one place the fused volume is written (OME-TIFF today; OME-Zarr can be added beside it).
stitch::FusedSink fused_ome_tiff(const fs::path& file, const VoxelSize& voxel, PixelType type, std::uint8_t bits,
                                 const std::string& channel, std::optional<formats::OmeTiffWriter>& writer) {
  stitch::FusedSink sink;
  sink.begin = [=, &writer](const std::array<std::int64_t, 3>&, const std::array<std::size_t, 3>& size) -> Result<void> {
    formats::OmeMetadata meta;
    meta.image_name = "fused";
    meta.width = static_cast<std::uint32_t>(size[0]);
    meta.height = static_cast<std::uint32_t>(size[1]);
    meta.pixel_type = type;
    meta.significant_bits = bits;
    meta.voxel = voxel;
    meta.channels = {formats::OmeChannel{channel, std::nullopt}};
    auto w = formats::OmeTiffWriter::create(file, meta, static_cast<std::uint32_t>(size[2]), formats::TiffFlavour::automatic, false);
    if (!w) return std::unexpected(w.error());
    writer.emplace(std::move(*w));
    return {};
  };
  sink.slice = [&writer](const Frame& f, std::size_t) -> Result<void> { return writer->append_slice(FrameSet{f}, f.z_um, 0.0); };
  return sink;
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
    if (!o.channel.empty()) {
      auto c = formats::find_channel(in.info, o.channel);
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
  stitch::StitchOptions so;
  so.correlation.max_shift = {o.max_shift_um / voxel.x_um, o.max_shift_um / voxel.y_um, o.max_shift_um / voxel.z_um};
  so.min_correlation = o.min_correlation;
  so.max_residual = o.max_residual;
  so.blend = o.blend;
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return report(Error{Errc::io_error, fmt::format("{}: cannot create the output folder: {}", o.out, ec.message())});
  const fs::path out(o.out);
  for (const char* name : {"fused.ome.tif", "positions.csv", "report.json"}) fs::remove(out / name, ec);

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
  std::optional<formats::OmeTiffWriter> writer;
  const auto t_fuse = Clock::now();
  auto result = stitcher.finish(fused_ome_tiff(out / "fused.ome.tif", voxel, first.pixel_type,
                                               stitcher.tile(0).stack.slice(0).significant_bits, channel_name, writer));
  if (!result) return report(result.error());
  if (writer) {
    if (auto c = writer->close(); !c) return report(c.error());
  }
  const double fuse_seconds = std::chrono::duration<double>(Clock::now() - t_fuse).count();

  // positions.csv: refined positions in um (the frame of the nominal ones; tile 0 keeps its place).
  std::string csv_text = "file,x_um,y_um,z_um\n";
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    const auto& p = result->refined[i];
    csv_text += fmt::format("{},{:.4f},{:.4f},{:.4f}\n", inputs[i].file, p[0] * voxel.x_um, p[1] * voxel.y_um, p[2] * voxel.z_um);
  }
  if (auto w = write_file_atomic(out / "positions.csv", csv_text); !w) return report(w.error());

  nlohmann::json j;
  j["voxel_um"] = {voxel.x_um, voxel.y_um, voxel.z_um};
  j["tiles"] = nlohmann::json::array();
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    const auto& t = stitcher.tile(i);
    j["tiles"].push_back({{"file", inputs[i].file},
                          {"size_px", {t.stack.width(), t.stack.height(), t.stack.depth()}},
                          {"nominal_um", {inputs[i].position.x_um, inputs[i].position.y_um, inputs[i].position.z_um}},
                          {"refined_um", {result->refined[i][0] * voxel.x_um, result->refined[i][1] * voxel.y_um, result->refined[i][2] * voxel.z_um}},
                          {"correction_px", {result->refined[i][0] - t.nominal[0], result->refined[i][1] - t.nominal[1], result->refined[i][2] - t.nominal[2]}}});
  }
  j["links"] = nlohmann::json::array();
  for (const auto& l : result->links) {
    nlohmann::json lj{{"a", l.a},
                      {"b", l.b},
                      {"shift_px", {l.estimate.shift[0], l.estimate.shift[1], l.estimate.shift[2]}},
                      {"correlation", l.estimate.ncc},
                      {"peak", l.estimate.peak},
                      {"textured", l.estimate.textured},
                      {"residual_px", {l.residual[0], l.residual[1], l.residual[2]}},
                      {"used", l.used}};
    if (!l.used) lj["dropped"] = l.dropped;
    j["links"].push_back(std::move(lj));
  }
  j["links_dropped"] = result->dropped;
  j["rms_residual_px"] = result->rms_residual;
  j["max_residual_px"] = result->max_residual;
  j["fused"] = {{"file", "fused.ome.tif"},
                {"origin_um", {static_cast<double>(result->origin[0]) * voxel.x_um, static_cast<double>(result->origin[1]) * voxel.y_um,
                               static_cast<double>(result->origin[2]) * voxel.z_um}},
                {"size_px", {result->size[0], result->size[1], result->size[2]}}};
  const double total = std::chrono::duration<double>(Clock::now() - started).count();
  j["seconds"] = {{"read", read_seconds}, {"register", result->register_seconds}, {"fit", result->fit_seconds}, {"fuse_and_write", fuse_seconds}, {"total", total}};
  if (auto w = write_file_atomic(out / "report.json", j.dump(2) + "\n"); !w) return report(w.error());
  if (!o.quiet) {
    fmt::print("{} tiles, {} links ({} dropped), residual rms {:.3f} px, max {:.3f} px; fused {} x {} x {} in {:.1f} s\n", inputs.size(),
               result->links.size(), result->dropped, result->rms_residual, result->max_residual, result->size[0], result->size[1],
               result->size[2], total);
    for (const auto& l : result->links) {
      if (!l.used) fmt::print("  link {} - {} dropped: {}\n", inputs[l.a].file, inputs[l.b].file, l.dropped);
    }
    print_files({out / "positions.csv", out / "fused.ome.tif", out / "report.json"});
  }
  return kExitOk;
}

const RegisterCommand registered_stitch([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<StitchCliOptions>();
  auto* cmd = app.add_subcommand("stitch", "Stitch tile scans: register the overlaps, fit the positions, fuse one volume");
  cmd->add_option("tiles", o->tiles, "Tile stacks (OME-TIFF with Plane PositionX/Y[/Z] and PhysicalSizeX/Y/Z)")->required();
  cmd->add_option("--out", o->out, "Output folder: positions.csv, fused.ome.tif, report.json")->required();
  cmd->add_option("--channel", o->channel, "Channel to register and fuse, by name or index (default: 0)");
  cmd->add_option("--positions", o->positions, "Nominal positions instead of the OME-XML: CSV file,x_um,y_um[,z_um]");
  cmd->add_option("--max-shift", o->max_shift_um, "Largest correction searched between two tiles, um (default 50)")->check(CLI::PositiveNumber);
  cmd->add_option("--min-correlation", o->min_correlation, "Drop links whose normalised cross-correlation is below this (default 0.3)")
      ->check(CLI::Range(-1.0, 1.0));
  cmd->add_option("--max-residual", o->max_residual, "Drop links whose residual after the global fit exceeds this, voxels (default 2)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--blend", o->blend, "Width of the linear blending ramp at tile borders, pixels (default 64)")->check(CLI::NonNegativeNumber);
  cmd->add_flag("--quiet", o->quiet, "Print nothing on success");
  cmd->callback([o, &exit_code] { exit_code = run_stitch(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
