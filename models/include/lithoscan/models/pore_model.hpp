// SPDX-License-Identifier: GPL-3.0-or-later
// PoreModel: an analytic pore space (a union of ellipsoids: rounded pores and penny-shaped
// micro-fractures), the ground truth that the confocal simulator images and that processing/metrics
// measures reconstructions against. Coordinates are micrometres in the stack frame: x = column x
// PhysicalSizeX, y = row x PhysicalSizeY, z = slice x PhysicalSizeZ, origin at the centre of voxel (0,0,0).
// The file form (truth.json) is documented in docs/file-formats.md. Read-only methods are thread-safe.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

enum class PoreKind : std::uint8_t { pore, fracture };

struct Ellipsoid {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::Vector3d semi_axes = Eigen::Vector3d::Ones();   // a, b, c along the local axes (um)
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();    // columns: unit local axes in the stack frame
  PoreKind kind = PoreKind::pore;
  std::int32_t component = -1;                           // connected pore this ellipsoid belongs to

  // Implicit value sum((q_i / a_i)^2) - 1 with q the local coordinates: < 0 inside, 0 on the surface.
  [[nodiscard]] double implicit(const Eigen::Vector3d& p) const noexcept;
  // Approximate signed distance (exact on the surface, first order near it; negative inside).
  [[nodiscard]] double signed_distance(const Eigen::Vector3d& p) const noexcept;
  // Unit outward normal of the level set through p.
  [[nodiscard]] Eigen::Vector3d gradient_direction(const Eigen::Vector3d& p) const noexcept;
  [[nodiscard]] bool contains(const Eigen::Vector3d& p) const noexcept { return implicit(p) <= 0.0; }
  // Axis-aligned bounding box (min, max).
  [[nodiscard]] std::array<Eigen::Vector3d, 2> bounds() const noexcept;
  [[nodiscard]] double volume() const noexcept;
  // The point of the surface at local spherical angles (theta in [0, pi], phi in [0, 2 pi)).
  [[nodiscard]] Eigen::Vector3d surface_point(double theta, double phi) const noexcept;
};

struct PoreComponent {
  std::int32_t id = 0;
  double volume_um3 = 0.0;             // of the union of its ellipsoids
  double equivalent_radius_um = 0.0;   // radius of the sphere of the same volume
};

class PoreModel {
 public:
  std::vector<Ellipsoid> ellipsoids;
  std::vector<PoreComponent> components;
  std::array<double, 3> extent_um{0, 0, 0};  // the imaged volume: [0, extent] on each axis
  std::string description;

  // Builds the spatial index that contains(), signed_distance() and sample_surface() use; call it after
  // changing `ellipsoids` (load_json and label_components do). Without it they test every ellipsoid.
  // `padding_um` widens every ellipsoid's box (an imaging model that blurs needs its neighbourhood too).
  void build_index(double padding_um = 0.0);
  // Indices of the ellipsoids whose bounding boxes may contain p: with the index, every ellipsoid whose
  // surface is within index_padding() of p is among them.
  [[nodiscard]] const std::vector<std::int32_t>& candidates(const Eigen::Vector3d& p) const noexcept;
  [[nodiscard]] double index_padding() const noexcept { return padding_; }

  // Inside the union of ellipsoids.
  [[nodiscard]] bool contains(const Eigen::Vector3d& p) const noexcept;
  // Approximate signed distance to the union (min over ellipsoids).
  [[nodiscard]] double signed_distance(const Eigen::Vector3d& p) const noexcept;

  // Groups overlapping ellipsoids into components and estimates their volumes by sampling on a grid
  // of `spacing_um` (deterministic). Fills `component` of each ellipsoid and `components`.
  void label_components(double spacing_um);

  // Points on the true pore surface (on an ellipsoid and outside every other one), spaced about
  // `spacing_um` apart, with the outward normal of the pore space; only inside the imaged volume.
  struct SurfaceSample {
    Eigen::Vector3d point;
    Eigen::Vector3d normal;
    std::int32_t component;
  };
  [[nodiscard]] std::vector<SurfaceSample> sample_surface(double spacing_um) const;

  // Volume fraction of pore space in the imaged volume, by sampling on a grid of `spacing_um`.
  [[nodiscard]] double porosity(double spacing_um) const;

  [[nodiscard]] Result<void> save_json(const std::filesystem::path& file) const;
  [[nodiscard]] static Result<PoreModel> load_json(const std::filesystem::path& file);

 private:
  std::vector<std::int32_t> all_;                  // every index, when there is no spatial index
  std::vector<std::vector<std::int32_t>> bins_;    // uniform grid over the bounds of all ellipsoids
  Eigen::Vector3d bin_origin_ = Eigen::Vector3d::Zero();
  double bin_size_ = 0.0;
  double padding_ = 0.0;
  std::array<int, 3> bin_count_{0, 0, 0};
  std::vector<std::int32_t> empty_;
};

}  // namespace lithoscan
