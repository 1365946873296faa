// SPDX-License-Identifier: GPL-3.0-or-later
// Every processing step of this build: the light ones and the back ends' (PCL, CGAL). Each step reads
// its parameters with the same options its offline command has (step_options.hpp).
#include <memory>

#include <CLI/CLI.hpp>

#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/processing/tunnel/georef.hpp"
#include "lithoscan/processing/runner/step_options.hpp"
#include "lithoscan/processing/runner/step_params.hpp"
#include "lithoscan/processing/runner/steps.hpp"
#include "lithoscan/processing/register.hpp"

namespace lithoscan::processing {
namespace {

// The step's parameters: parsed, then checked by the options' own params().
template <class Options>
auto params_of(const StepSpec& spec) -> Result<std::pair<Options, std::decay_t<decltype(*std::declval<Options>().params())>>> {
  auto holder = std::make_unique<CLI::App>(spec.name);
  Options o;
  o.add_to(*holder);
  LITHOSCAN_TRY(parse_step_params(*holder, spec));
  auto p = o.params();
  if (!p) {
    return fail(Errc::invalid_argument, "{}{}processing '{}': {}", spec.location, spec.location.empty() ? "" : ": ", spec.name,
                p.error().message);
  }
  o.forget_parser();  // `holder` goes at the return
  return std::pair{o, std::move(*p)};
}

}  // namespace

void register_processing_steps(StepRegistry& registry) {
  register_builtin_steps(registry);
  register_stitch_step(registry);
  registry.add(
      "reconstruct",
      "pore-surface mesh (mesh.ply), report.json with stage timings and quality, preview.png; accuracy against truth.json when the source exports one",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::vector<StepBinding>> {
        LITHOSCAN_TRY(require_kind("reconstruct", c, "zstack"));
        auto parsed = params_of<ReconstructOptions>(spec);
        if (!parsed) return fail(parsed.error());
        auto& [o, p] = *parsed;
        auto channel = resolve_channel("reconstruct", c, o.channel.empty() ? std::string("fluorescence") : o.channel);
        if (!channel) return fail(channel.error());
        p.voxel = c.voxel;
        p.expected_slices = c.slices_planned;
        p.channel = c.channels[*channel];
        p.source = c.run_dir.empty() ? std::string("live acquisition") : (c.run_dir / "stack.ome.tif").string();
        if (!c.run_dir.empty()) {
          p.truth = c.run_dir / "truth.json";
          p.truth_if_present = true;
          // The growing model (issue 18), beside the step's other outputs, announced through the context.
          p.live_preview.file = c.run_dir / "results" / "reconstruct" / "preview.bin";
          if (c.notify) p.live_preview.on_written = [notify = c.notify](const nlohmann::json& body) { notify("preview", body); };
        }
        std::vector<StepBinding> out;
        out.push_back({"reconstruct", c.channels[*channel], *channel, std::make_unique<confocal::StackReconstructor>(std::move(p)), nullptr});
        return out;
      });
  registry.add_sector_step(
      "tunnel",
      "laser scans of a tunnel against a design ({tunnel: {design: FILE}}): deviation.ply, mesh.ply, sections.csv, "
      "deviation-map.png (live: deviation-map-live.png), report.json; accuracy against truth.ply from a simulator",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::unique_ptr<SectorConsumer>> {
        auto parsed = params_of<TunnelOptions>(spec);
        if (!parsed) return fail(parsed.error());
        auto& [o, p] = *parsed;
        if (o.design.empty()) {
          return fail(Errc::invalid_argument, "{}{}processing 'tunnel' needs the design: processing: [{{tunnel: {{design: FILE}}}}]",
                      spec.location, spec.location.empty() ? "" : ": ");
        }
        const auto design_file = resolve_path(c, o.design);
        auto design = load_tunnel_design(design_file);
        if (!design) {
          Error e = design.error();
          if (e.code == Errc::not_found) e.code = Errc::invalid_argument;  // a file the plan names: bad input
          return fail(Error{e.code, fmt::format("{}{}processing 'tunnel': design: {}", spec.location, spec.location.empty() ? "" : ": ", e.message)});
        }
        if (p.sections_dxf.has_parent_path()) {
          return fail(Errc::invalid_argument, "{}{}processing 'tunnel': sections_dxf {}: a file name (written into the step's results folder)",
                      spec.location, spec.location.empty() ? "" : ": ", p.sections_dxf.string());
        }
        p.input = {{"source", c.run_dir.empty() ? "live laser scan" : "laser scan " + c.run_dir.filename().string()},
                   {"design", design_file.string()}};
        std::filesystem::path live;
        if (!c.run_dir.empty()) {
          p.truth_file = c.run_dir / "truth.ply";  // written by the engine before processing finishes
          p.truth_if_present = true;
          live = c.run_dir / "results" / "tunnel" / "deviation-map-live.png";
        }
        return std::unique_ptr<SectorConsumer>(std::make_unique<tunnel::LiveTunnelConsumer>(std::move(*design), std::move(p), live));
      },
      {"design"});
  registry.add_sector_step(
      "thickness",
      "lining thickness of the scan against an earlier scan of the tunnel ({thickness: {design: FILE, before: CLOUD}}) along the "
      "design normal: thickness.ply, thickness-map.png, sections.csv, report.json",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::unique_ptr<SectorConsumer>> {
        auto parsed = params_of<ThicknessStepOptions>(spec);
        if (!parsed) return fail(parsed.error());
        auto& [o, p] = *parsed;
        const std::string where = spec.location.empty() ? std::string() : spec.location + ": ";
        if (o.design.empty() || o.before.empty()) {
          return fail(Errc::invalid_argument, "{}processing 'thickness' needs the design and the earlier scan: {{thickness: {{design: FILE, before: CLOUD}}}}",
                      where);
        }
        const auto design_file = resolve_path(c, o.design);
        auto design = load_tunnel_design(design_file);
        if (!design) return fail(Error{Errc::invalid_argument, fmt::format("{}processing 'thickness': design: {}", where, design.error().message)});
        const auto before_file = resolve_path(c, o.before);
        auto before = formats::read_point_cloud(before_file);
        if (!before) return fail(Error{Errc::invalid_argument, fmt::format("{}processing 'thickness': before: {}", where, before.error().message)});
        p.crs_spec = design->crs;
        if (!p.crs_spec.empty()) {
          auto wkt = tunnel::resolve_crs(p.crs_spec);
          if (!wkt) return fail(Error{Errc::invalid_argument, fmt::format("{}processing 'thickness': the design's crs: {}", where, wkt.error().message)});
          p.crs_wkt = *wkt;
        }
        p.input = {{"before", before_file.string()}, {"after", c.run_dir.empty() ? "live laser scan" : "laser scan " + c.run_dir.filename().string()},
                   {"design", design_file.string()}};
        auto consumer = tunnel::ThicknessConsumer::create(std::move(*design), std::move(p), before->cloud.points);
        if (!consumer) return fail(Error{Errc::invalid_argument, fmt::format("{}processing 'thickness': {}", where, consumer.error().message)});
        return std::unique_ptr<SectorConsumer>(std::move(*consumer));
      },
      {"design", "before"});
  registry.add_sector_step(
      "traces",
      "discontinuity traces of a scanned rock face (the whole cloud, when the scan ends): traces.csv, traces.ply, maps, report.json",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::unique_ptr<SectorConsumer>> {
        StepSpec resolved = spec;  // the control-point file, like a design, is relative to the profile's folder
        if (const auto* control = spec.param("control")) resolved.set("control", resolve_path(c, *control).string());
        auto parsed = params_of<TracesOptions>(resolved);
        if (!parsed) return fail(parsed.error());
        return std::unique_ptr<SectorConsumer>(std::make_unique<traces::TraceExtractor>(std::move(parsed->second)));
      },
      {"control"});
  registry.add_sector_step(
      "sets",
      "discontinuity sets of a scanned rock face (after traces, its traces are assigned to the sets): facets.ply, facets.csv, sets.csv, "
      "stereonet.png, rose.png, traces-by-set.ply, report.json",
      [](const StepContext&, const StepSpec& spec) -> Result<std::unique_ptr<SectorConsumer>> {
        auto parsed = params_of<SetsOptions>(spec);
        if (!parsed) return fail(parsed.error());
        return std::unique_ptr<SectorConsumer>(std::make_unique<sets::SetsExtractor>(std::move(parsed->second)));
      });
  registry.add_sector_step(
      "register",
      "several stations of a laser scan registered when the scan ends (pairwise point-to-plane ICP, pose-graph fit): poses.csv "
      "(corrections of the plan's station poses), report.json (per pair residuals, unconstrained directions), registered.ply",
      [](const StepContext& c, const StepSpec& spec) -> Result<std::unique_ptr<SectorConsumer>> {
        LITHOSCAN_TRY(require_kind("register", c, "laser_scan"));
        registration::RegisterOptions o;
        CLI::App holder("register");
        holder.add_option("--voxel", o.voxel_m)->check(CLI::Range(0.005, 5.0));
        holder.add_option("--max-distance", o.max_distance_m)->check(CLI::Range(0.01, 50.0));
        holder.add_option("--min-overlap", o.min_overlap)->check(CLI::Range(0.0, 1.0));
        holder.add_option("--degenerate-ratio", o.degenerate_ratio)->check(CLI::Range(0.0, 0.5));
        LITHOSCAN_TRY(parse_step_params(holder, spec));
        return registration::make_register_consumer(o);
      });
}

}  // namespace lithoscan::processing
