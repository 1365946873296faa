// SPDX-License-Identifier: GPL-3.0-or-later
// What the daemon does with a request body before it touches the instrument: POST /runs takes a plan as
// strict JSON (nlohmann) and then reads it with the config reader into the plan parsers, exactly as
// RunManager::submit does (daemon/src/manager.cpp); the other routes' bodies are JSON objects with a
// few allowed keys. The route handlers themselves live in daemon/src/api.cpp's anonymous namespace
// behind cpp-httplib, so this harness reaches them through the same library calls, without a server.
// A simulated run's truth.json (PoreModel::load_json) is JSON from disk and is fed the same bytes.
#include <nlohmann/json.hpp>

#include "fuzz_support.hpp"
#include "lithoscan/acquisition/laser_scan.hpp"
#include "lithoscan/acquisition/plan.hpp"
#include "lithoscan/core/config.hpp"
#include "lithoscan/models/pore_model.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan;
  const auto text = fuzz::as_text(data, size);
  nlohmann::json parsed;
  try {
    parsed = nlohmann::json::parse(text.begin(), text.end());
  } catch (const nlohmann::json::exception&) {
    // As the daemon does (manager.cpp, api.cpp): a number out of range throws out_of_range, which the
    // daemon once let through to a 500 (regressions/json_api/).
    return 0;
  }
  (void)PoreModel::load_json(fuzz::as_file(data, size));
  if (!parsed.is_object()) return 0;
  // The small bodies: {"value": ...} (PUT property), {"on", "channel", "channels"} (live mode), {"steps"}.
  for (const char* key : {"value", "channel", "channels", "steps", "token"}) {
    if (auto it = parsed.find(key); it != parsed.end()) (void)it->dump();
  }
  auto doc = parse_config(text, "plan");
  if (!doc || !doc->is_map()) return 0;
  auto kind = doc->get_or<std::string>("kind", "zstack");
  if (!kind) return 0;
  acquisition::PlanLimits limits;
  limits.processing = {"reconstruct", "tunnel", "traces", "summary"};
  limits.max_slices = 4096;
  if (*kind == "laser_scan") (void)acquisition::parse_laser_scan_plan(*doc, limits);
  else (void)acquisition::parse_zstack_plan(*doc, limits);
  return 0;
}
