// SPDX-License-Identifier: GPL-3.0-or-later
// make_scene(): the one place that maps a profile's `scene: {type: ...}` to a ScanScene. Each scene type
// lives in its own file and adds one line here (tunnel: tunnel_scene.cpp).
#include <fmt/format.h>

#include "lithoscan/simulators/laser_scanner/scene.hpp"
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"
#include "slope_scene.hpp"

namespace lithoscan::sim {

Result<std::unique_ptr<ScanScene>> make_scene(const ConfigNode& node, std::uint64_t seed) {
  if (!node.defined()) return fail(Errc::parse_error, "{}: the scanner simulator needs a 'scene' map", node.where());
  auto type = node.get<std::string>("type");
  if (!type) return fail(type.error());
  if (*type == "tunnel") return make_tunnel_scene(node, seed);
  if (*type == "slope") return make_slope_scene(node, seed);
  return fail(node.child("type")->error(Errc::invalid_argument, fmt::format("unknown scene type '{}' (types: tunnel, slope)", *type)));
}

}  // namespace lithoscan::sim
