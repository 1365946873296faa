// SPDX-License-Identifier: GPL-3.0-or-later
// Every processing step of this build, for lithoscand: the daemon's own ones and the back ends'. Kept out
// of lithoscan::daemon so that linking the daemon library alone needs no PCL or CGAL.
#include <memory>

#include "lithoscan/daemon/steps.hpp"
#include "lithoscan/core/tunnel_design.hpp"
#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/traces/traces.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::daemon {

void register_processing_steps(StepRegistry& registry) {
  register_builtin_steps(registry);
  registry.add_slice_step(
      "reconstruct",
      "pore-surface mesh (mesh.ply), report.json with stage timings and quality, preview.png; accuracy against truth.json when the source exports one",
      "fluorescence", [](const StepContext& c) -> Result<std::unique_ptr<processing::SliceConsumer>> {
        confocal::ReconstructParams p;
        p.voxel = c.voxel;
        p.expected_slices = c.slices_planned;
        p.channel = "fluorescence";
        p.source = c.run_dir.empty() ? std::string("live acquisition") : (c.run_dir / "stack.ome.tif").string();
        if (!c.run_dir.empty()) {
          p.truth = c.run_dir / "truth.json";
          p.truth_if_present = true;
        }
        return std::unique_ptr<processing::SliceConsumer>(std::make_unique<confocal::StackReconstructor>(std::move(p)));
      });
  registry.add_sector_step(
      "tunnel",
      "laser scans of a tunnel against the plan's design (tunnel: {design: FILE}): deviation.ply, mesh.ply, sections.csv, "
      "deviation-map.png (live: deviation-map-live.png), report.json; accuracy against truth.ply from a simulator",
      [](const StepContext& c) -> Result<std::unique_ptr<processing::SectorConsumer>> {
        if (c.tunnel_design.empty()) return fail(Errc::invalid_argument, "processing 'tunnel' needs the design: add tunnel: {{design: FILE}} to the plan");
        auto design = load_tunnel_design(c.tunnel_design);
        if (!design) return fail(design.error());
        processing::tunnel::TunnelParams p;
        p.input = {{"source", "live laser scan"}, {"design", c.tunnel_design.string()}};
        std::filesystem::path live;
        if (!c.run_dir.empty()) {
          p.truth_file = c.run_dir / "truth.ply";  // written by the engine before processing finishes
          p.truth_if_present = true;
          live = c.run_dir / "results" / "tunnel" / "deviation-map-live.png";
        }
        return std::unique_ptr<processing::SectorConsumer>(
            std::make_unique<processing::tunnel::LiveTunnelConsumer>(std::move(*design), std::move(p), live));
      });
  registry.add_sector_step(
      "traces",
      "discontinuity traces of a scanned rock face (the whole cloud, when the scan ends): traces.csv, traces.ply, maps, report.json",
      [](const StepContext&) -> Result<std::unique_ptr<processing::SectorConsumer>> {
        return std::unique_ptr<processing::SectorConsumer>(std::make_unique<processing::traces::TraceExtractor>(processing::traces::TraceParams{}));
      });
}

}  // namespace lithoscan::daemon
