// SPDX-License-Identifier: GPL-3.0-or-later
// Every processing step of this build, for lithoscand: the daemon's own ones and the back ends'. Kept out
// of lithoscan::daemon so that linking the daemon library alone needs no PCL or CGAL.
#include <memory>

#include "lithoscan/daemon/steps.hpp"
#include "lithoscan/processing/confocal.hpp"

namespace lithoscan::daemon {

void register_processing_steps(StepRegistry& registry) {
  register_builtin_steps(registry);
  registry.add_slice_step(
      "reconstruct",
      "pore-surface mesh (mesh.ply), report.json with stage timings and quality, preview.png; accuracy against truth.json when the source exports one",
      "fluorescence", [](const StepContext& c) -> Result<std::unique_ptr<processing::SliceConsumer>> {
        confocal::ReconstructParams p;
        p.voxel = c.voxel;
        p.channel = "fluorescence";
        p.source = c.run_dir.empty() ? std::string("live acquisition") : (c.run_dir / "stack.ome.tif").string();
        if (!c.run_dir.empty()) {
          p.truth = c.run_dir / "truth.json";
          p.truth_if_present = true;
        }
        return std::unique_ptr<processing::SliceConsumer>(std::make_unique<confocal::StackReconstructor>(std::move(p)));
      });
}

}  // namespace lithoscan::daemon
