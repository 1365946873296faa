// SPDX-License-Identifier: GPL-3.0-or-later
// One definition of a step's parameters for the command line, a plan and the API. Each step registers
// its options on a CLI11 app (step_options.hpp); `lithoscan reconstruct|tunnel|traces` add them to their
// subcommand, and a plan's `{reconstruct: {method: gp3, z_mean_max: 5}}` is parsed by the same options,
// as if it were `--method gp3 --z-mean-max 5`: the same names, defaults, checks and messages.
#pragma once

#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/step_spec.hpp"

namespace CLI {
class App;
}

namespace lithoscan::processing {

// Parses spec.params into `options` (the step's options, registered, nothing parsed yet). A key may be
// written with '_' or '-'; a boolean is a flag (`no_mesh: true`). A key the step does not have, or a
// value its option refuses, is an invalid_argument naming the plan's location, the step, the key and
// the allowed keys. `file_only` lists options that exist for files only (`--out`, `--json`) and that a
// plan may not set.
Result<void> parse_step_params(CLI::App& options, const StepSpec& spec, const std::vector<std::string>& file_only = {});

// The option names (without "--") a step takes from a plan, in registration order.
std::vector<std::string> step_param_names(const CLI::App& options, const std::vector<std::string>& file_only = {});

}  // namespace lithoscan::processing
