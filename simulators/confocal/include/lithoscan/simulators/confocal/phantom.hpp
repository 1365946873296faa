// SPDX-License-Identifier: GPL-3.0-or-later
// RockPhantom: a seeded, procedural block of rock for the simulated confocal microscope. Mineral grains
// (a jittered Voronoi tessellation with five minerals), pores filled with fluorescent resin (ellipsoids
// with log-normal sizes, partly clustered so that they connect), penny-shaped micro-fractures (flat
// ellipsoids, also resin-filled) and laminations (a periodic modulation of the matrix along one
// direction). Sample coordinates in micrometres: x, y across the block, z the depth below its polished
// surface (z = 0). Immutable after construction; every query is thread-safe.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/config.hpp"
#include "lithoscan/models/pore_model.hpp"

namespace lithoscan::sim {

struct PhantomParams {
  std::uint64_t seed = 20240607;
  std::array<double, 3> size_um{2400.0, 2400.0, 800.0};
  double porosity = 0.12;                // target pore volume fraction (before overlaps)
  double pore_radius_median_um = 14.0;   // log-normal pore size
  double pore_radius_sigma = 0.45;       // of ln(radius)
  double pore_radius_min_um = 4.0;
  double pore_radius_max_um = 60.0;
  double pore_aspect_max = 2.0;          // longest / shortest semi-axis up to this
  double cluster_fraction = 0.45;        // share of pores placed touching an earlier one
  double fractures_per_mm3 = 12.0;
  double fracture_radius_min_um = 80.0;
  double fracture_radius_max_um = 300.0;
  double fracture_half_aperture_min_um = 1.0;
  double fracture_half_aperture_max_um = 2.0;
  double grain_size_um = 90.0;           // Voronoi cell spacing
  double lamination_period_um = 70.0;
  double lamination_amplitude = 0.2;     // relative modulation of matrix signals
  Eigen::Vector3d lamination_normal{0.2, 0.0, 1.0};

  // Reads the `phantom` map of a profile's back-end section; unknown keys are errors.
  static Result<PhantomParams> from_config(const ConfigNode& node, std::uint64_t seed);
};

struct Mineral {
  std::string name;
  double reflectance;     // relative reflection signal
  double transmittance;   // relative transmitted light
  double autofluorescence;// relative to the matrix photon level
};

struct GrainSample {
  std::uint8_t mineral = 0;
  double boundary_distance_um = 1e9;  // to the nearest grain boundary (Voronoi bisector)
};

class RockPhantom {
 public:
  explicit RockPhantom(const PhantomParams& params);

  [[nodiscard]] const PhantomParams& params() const noexcept { return params_; }
  // The pore space in sample coordinates, indexed with a padding for blurred imaging.
  [[nodiscard]] const PoreModel& pores() const noexcept { return pores_; }
  [[nodiscard]] const std::vector<Mineral>& minerals() const noexcept { return minerals_; }
  [[nodiscard]] GrainSample grain(const Eigen::Vector3d& p) const noexcept;
  // 1 + amplitude * sin(2 pi (n . p) / period)
  [[nodiscard]] double lamination(const Eigen::Vector3d& p) const noexcept;

  // The pores that intersect the box [lo, hi] (sample coordinates), translated by -origin (into a
  // stack frame), with components labelled and volumes estimated at `spacing_um`.
  [[nodiscard]] PoreModel truth_in_box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi,
                                       const Eigen::Vector3d& origin, double spacing_um) const;

  void index_for_imaging(double padding_um);

 private:
  struct Seed {
    Eigen::Vector3d position;
    std::uint8_t mineral;
  };

  PhantomParams params_;
  PoreModel pores_;
  std::vector<Mineral> minerals_;
  std::vector<Seed> seeds_;  // one per grain cell
  std::array<int, 3> cells_{0, 0, 0};
  Eigen::Vector3d lamination_unit_;
};

// SplitMix64: the hash behind every random number of the simulators (counter based, so results do not
// depend on threads or call order).
constexpr std::uint64_t splitmix64(std::uint64_t x) noexcept {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

}  // namespace lithoscan::sim
