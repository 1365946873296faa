// SPDX-License-Identifier: GPL-3.0-or-later
// Registration of the scans of several laser-scan stations (issue 22; docs/processing-register.md):
// each scan voxel-reduced (the improved voxel filter of processing/tunnel) with PCA normals from its 12
// nearest neighbours (the mesh toolkit's kd-tree), pairwise point-to-plane ICP on the overlaps of every
// pair whose rough poses overlap, with Tukey weights on the point-to-plane residuals, then a global fit
// over the pose graph (Gauss-Newton with Levenberg damping on SE(3), the first scan fixed). The
// degeneracy check: the eigenvalues of each pair's point-to-plane normal matrix J^T J (rotation about
// the overlap's centroid, scaled by its radius) name the directions the geometry cannot fix; ICP does
// not move along them (the update is projected onto the constrained directions, after Zhang, Kaess and
// Singh, "On degeneracy of optimization-based state estimation problems", ICRA 2016), the global fit
// keeps them at the rough poses, and the report lists them instead of claiming them.
// In memory; `lithoscan register` (cli/src/cmd_register.cpp) and the `register` processing step read and
// write the files. No PCL: PCL's ICP and GICP are its peers in bench/bench_register.cpp.
// Pure functions (the consumer is used from one thread); parallel inside over the pairs' points.
#pragma once

#include <array>
#include <cstddef>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/consumer.hpp"

namespace lithoscan::processing::registration {

struct RegisterOptions {
  double voxel_m = 0.08;            // voxel of the reduced clouds ICP works on
  std::size_t normal_neighbours = 12;
  double max_distance_m = 1.0;      // correspondence gate of the first ICP iteration (the rough poses' error)
  double min_distance_m = 0.0;      // smallest gate (0: 2 voxels)
  std::size_t max_source_points = 40000;  // per pair, a uniform subset of the reduced source cloud
  int max_iterations = 80;
  double min_overlap = 0.05;        // fraction of the smaller cloud within the gate of the other, at the rough poses
  double degenerate_ratio = 0.001;  // eigenvalue of J^T J / the largest one below which a direction is unconstrained
  double noise_floor_m = 0.002;     // lower bound of the robust scale (the range noise)
};

struct ScanInput {
  std::string name;
  std::span<const Eigen::Vector3d> points;                    // the scan's own (local) frame
  Eigen::Isometry3d initial = Eigen::Isometry3d::Identity();  // rough pose: local -> project frame
};

// A direction that the overlap's geometry does not fix.
struct Direction {
  bool translation = true;          // else a rotation (about `axis` through the overlap's centroid)
  Eigen::Vector3d axis = Eigen::Vector3d::UnitX();  // unit, in the project frame
  double ratio = 0.0;               // its eigenvalue / the largest one
  [[nodiscard]] std::string describe() const;  // "translation along (0.99, 0.01, 0.00) unconstrained"
};

struct PairResult {
  std::size_t a = 0, b = 0;
  double overlap_initial = 0.0;   // at the rough poses (what made it a pair)
  double overlap = 0.0;           // fraction of b's reduced points with a neighbour of a within the final gate
  double inlier_fraction = 0.0;   // of those, within 3 robust sigmas of a's tangent planes (and normals agreeing)
  double rms_m = 0.0;             // point-to-plane RMS of the inliers, at the globally fitted poses
  double icp_rms_m = 0.0;         // the same after pairwise ICP
  std::size_t correspondences = 0;
  int iterations = 0;
  bool converged = false;
  Eigen::Isometry3d relative = Eigen::Isometry3d::Identity();  // pairwise ICP: b's frame -> a's frame
  std::array<double, 6> eigenvalues{};  // of the normalised J^T J, ascending, divided by the largest
  std::vector<Direction> unconstrained;
};

struct RegisterResult {
  std::vector<Eigen::Isometry3d> poses;   // refined: local -> project frame; poses[0] = the first scan's initial pose
  std::vector<PairResult> pairs;
  std::vector<std::size_t> reduced_points;  // per scan, after the voxel filter
  double rms_m = 0.0;                      // over every pair's inliers, at the fitted poses
  int global_iterations = 0;
  double prepare_seconds = 0.0, pairs_seconds = 0.0, fit_seconds = 0.0;
};

// Fails (invalid_argument) with fewer than two scans, a scan without points, or a scan that overlaps
// no other one at the rough poses (naming it and its best overlap).
Result<RegisterResult> register_scans(std::span<const ScanInput> scans, const RegisterOptions& options = {});

// Pairwise point-to-plane ICP of `source` onto `target` (both already voxel-reduced by the caller or
// not), starting from `initial` (source frame -> target frame): the building block of register_scans,
// exposed for the benchmark and the unit tests.
struct IcpResult {
  Eigen::Isometry3d transform = Eigen::Isometry3d::Identity();
  PairResult stats;
};
IcpResult icp_point_to_plane(std::span<const Eigen::Vector3d> target, std::span<const Eigen::Vector3d> source,
                             const Eigen::Isometry3d& initial, const RegisterOptions& options = {});

// The report (per pair residuals, degenerate directions, poses) as report.json holds it.
nlohmann::json report_json(std::span<const std::string> names, const RegisterResult& result);

// What `lithoscan register` and the `register` step write into `dir`: poses.csv, report.json,
// registered.ply (every scan's points in the project frame with a `station` scalar) and, when
// `write_e57`, registered.e57 (every scan in its local frame with its refined pose).
Result<std::vector<std::filesystem::path>> write_outputs(const std::filesystem::path& dir, std::span<const std::string> names,
                                                          std::span<const PointCloud> local_clouds, const RegisterResult& result,
                                                          bool write_e57, nlohmann::json extra_report = {});

// The `register` processing step of a laser-scan run: collects every station's sectors (the plan's
// station poses already applied: they are the rough poses), registers the stations when the scan ends
// and writes the outputs of write_outputs() into results/register/; poses.csv then holds the correction
// of every station (identity for the first).
std::unique_ptr<SectorConsumer> make_register_consumer(RegisterOptions options);

}  // namespace lithoscan::processing::registration
