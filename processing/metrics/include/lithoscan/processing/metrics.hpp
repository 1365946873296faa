// SPDX-License-Identifier: GPL-3.0-or-later
// Accuracy of a reconstructed pore surface against the analytic ground truth of the simulator (a union
// of ellipsoids, models/pore_model.hpp): paper 000's RA (eq. 12), MC (eq. 13), GE (eq. 15) and the Tanks and
// Temples precision / recall / F-score at a tolerance tau. Both surfaces are sampled by area; distances
// are exact point-to-ellipsoid (Newton on the Lagrange parameter) and point-to-triangle distances, found
// through uniform grids. The reconstructor calls evaluate() from finish(); evaluate() uses the worker
// threads of lithoscan::parallel_for and is reentrant.
#pragma once

#include <cstdint>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/geometry.hpp"
#include "lithoscan/models/pore_model.hpp"

namespace lithoscan::processing::metrics {

// Exact unsigned distance from p to the surface of e; `nearest` receives the closest surface point.
double distance_to_ellipsoid(const Ellipsoid& e, const Eigen::Vector3d& p, Eigen::Vector3d* nearest = nullptr);

// Closest point of triangle (a, b, c) to p.
Eigen::Vector3d closest_point_on_triangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                                          const Eigen::Vector3d& c);

// Area-weighted samples of the true pore surface: points on an ellipsoid outside every other one, inside
// the imaged volume, about `spacing` apart, each with the area it stands for.
struct SurfaceSamples {
  std::vector<Eigen::Vector3d> points;
  std::vector<float> weights;         // um^2
  std::vector<std::int32_t> ellipsoid;
  [[nodiscard]] double area() const;
};
SurfaceSamples sample_truth_surface(const PoreModel& truth, double spacing_um);

// Distances to the boundary of the union of ellipsoids (the true pore surface).
class TruthDistance {
 public:
  TruthDistance(const PoreModel& truth, const SurfaceSamples& samples);
  struct Hit {
    double distance = 0.0;
    std::int32_t ellipsoid = -1;  // the ellipsoid the nearest surface point lies on
  };
  [[nodiscard]] Hit query(const Eigen::Vector3d& p) const;

 private:
  const PoreModel& truth_;
  const SurfaceSamples& samples_;
  Eigen::Vector3d origin_;
  double cell_ = 1.0;
  std::array<int, 3> dims_{1, 1, 1};
  std::vector<std::uint32_t> offsets_, items_;
};

// Distances to a triangle mesh, up to a search radius (beyond it: +infinity).
class MeshDistance {
 public:
  MeshDistance(const TriangleMesh& mesh, double cell_um);
  [[nodiscard]] double query(const Eigen::Vector3d& p, double radius) const;

 private:
  const TriangleMesh& mesh_;
  Eigen::Vector3d origin_;
  double cell_ = 1.0;
  std::array<int, 3> dims_{1, 1, 1};
  std::vector<std::uint32_t> offsets_, items_;
};

struct MetricsParams {
  double tau_um = 1.0;                 // tolerance of MC, precision, recall, F
  double spacing_um = 0.0;             // sampling of both surfaces (0: tau / 2 for the truth, tau for the model,
                                       // widened to keep within max_samples)
  std::uint64_t max_samples = 2'000'000;  // per surface
  bool keep_errors = false;            // fill Metrics::model_far / truth_missed
};

struct Metrics {
  double ra = 0.0;         // eq. 12, share (0..1): mean over the model of 1 - |d| / D, D = equivalent radius of the nearest true pore
  double mc = 0.0;         // eq. 13, share of the true surface within tau of the model (= recall)
  double ge_um = 0.0;      // eq. 15, RMS distance of the model to the true surface
  double precision = 0.0;  // share of the model within tau of the true surface
  double recall = 0.0;
  double f_score = 0.0;
  double tau_um = 0.0;
  double spacing_model_um = 0.0, spacing_truth_um = 0.0;
  double mean_abs_um = 0.0, median_abs_um = 0.0, p95_abs_um = 0.0, max_abs_um = 0.0;  // model -> truth
  double truth_to_model_mean_um = 0.0;  // over true samples within 4 tau of the model
  double recall_pores = 0.0, recall_fractures = 0.0;  // recall over the surfaces of pores / of fractures
  double truth_area_pores_um2 = 0.0, truth_area_fractures_um2 = 0.0;
  double truth_area_um2 = 0.0, model_area_um2 = 0.0;
  std::uint64_t model_samples = 0, truth_samples = 0;
  double seconds = 0.0;
  // With keep_errors: the model samples farther than tau from the truth, the true samples farther than tau
  // from the model (where the model is wrong, and what it misses).
  std::vector<Eigen::Vector3d> model_far, truth_missed;
  [[nodiscard]] nlohmann::json to_json() const;
};

Metrics evaluate(const TriangleMesh& model, const PoreModel& truth, const MetricsParams& params = {});

}  // namespace lithoscan::processing::metrics
