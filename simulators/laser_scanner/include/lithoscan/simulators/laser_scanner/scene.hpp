// SPDX-License-Identifier: GPL-3.0-or-later
// ScanScene: what a simulated laser scanner sees. The scanner back end casts one ray per angular step
// from its station and asks the scene for the first surface hit; scenes (a tunnel, a rock slope) know
// their own geometry, colours and ground truth. Seeded and deterministic; cast() is const and
// thread-safe so that sectors can be traced in parallel.
#pragma once

#include <cstdint>
#include <filesystem>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::sim {

struct RayHit {
  double range_m = 0.0;                       // along the unit ray direction
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  Rgb color{128, 128, 128};
  float reflectance = 0.5f;                   // 0..1, drives the intensity
  std::int32_t label = 0;                     // scene-defined class (wall, clutter, facet ...)
  float truth = 0.0f;                         // scene-defined ground-truth value (e.g. true deviation)
  float thickness = std::numeric_limits<float>::quiet_NaN();  // a lined tunnel's true lining thickness (m)
};

class ScanScene {
 public:
  virtual ~ScanScene() = default;
  [[nodiscard]] virtual std::string kind() const = 0;                    // "tunnel", "slope"
  // First hit along origin + t * direction (direction unit length), t in (0, max_range_m].
  [[nodiscard]] virtual std::optional<RayHit> cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                                                   double max_range_m) const = 0;
  // True when hits carry RayHit::thickness (the scanner then adds truth_thickness to its points).
  [[nodiscard]] virtual bool has_thickness_truth() const { return false; }
  // Label names for the `label` values (index = label).
  [[nodiscard]] virtual std::vector<std::string> label_names() const = 0;
  // Writes the scene's ground truth (files documented by each scene) into `dir`.
  virtual Result<std::vector<std::filesystem::path>> export_truth(const std::filesystem::path& dir) const = 0;
};

// Builds a scene from the profile's `scene` map (`type: tunnel | slope`, then the type's own keys).
Result<std::unique_ptr<ScanScene>> make_scene(const ConfigNode& node, std::uint64_t seed);

}  // namespace lithoscan::sim
