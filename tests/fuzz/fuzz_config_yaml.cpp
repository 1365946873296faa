// SPDX-License-Identifier: GPL-3.0-or-later
// The YAML inputs: the located-error config reader (core), then every parser that takes a parsed
// document: z-stack and laser-scan plans (acquisition), an instrument profile's run policy, a tunnel
// design (models) and a `processing:` list (core).
// Each parser rejects the keys it does not know, so a plan reaches the plan parser's depth, a design the
// design parser's, and so on; all of them see every input. (The daemon's own lithoscand.yaml is left
// out: its reader sits in the daemon library, which the fuzz build does not compile.)
#include "fuzz_support.hpp"
#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/acquisition/laser_scan.hpp"
#include "lithoscan/acquisition/plan.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/core/step_spec.hpp"
#include "lithoscan/models/tunnel_design.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan;
  const auto text = fuzz::as_text(data, size);
  auto doc = parse_config(text, "fuzz.yaml");
  if (!doc) return 0;
  acquisition::PlanLimits limits;
  limits.processing = {"reconstruct", "tunnel", "traces", "summary"};
  limits.max_slices = 4096;
  (void)acquisition::parse_zstack_plan(*doc, limits);
  (void)acquisition::parse_laser_scan_plan(*doc, limits);
  (void)acquisition::parse_run_policy(*doc);
  (void)parse_tunnel_design(*doc);
  if (auto steps = doc->child("processing")) (void)parse_steps(*steps);
  return 0;
}
