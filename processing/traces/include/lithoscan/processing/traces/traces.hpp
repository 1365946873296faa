// SPDX-License-Identifier: GPL-3.0-or-later
// Discontinuity traces of a rock face from a coloured point cloud or a mesh (Guo et al. 2019): the
// whole pipeline of stages.hpp with its outputs (traces.csv, traces.ply, traces-on-cloud.ply, the maps
// and edge images, report.json). `lithoscan traces` calls extract_traces() and write_trace_outputs();
// live scans feed a TraceExtractor sector by sector (processing::SectorConsumer).
//
// Threads: extract_traces() is reentrant and uses a few worker threads of its own inside the filters.
// TraceExtractor follows the SectorConsumer contract (consume() and finish() from one thread).
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/consumer.hpp"
#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {

struct ControlPoint {
  std::string name;
  Eigen::Vector3d position;  // input coordinates (metres)
};

struct TraceParams {
  TriangulationParams triangulation;
  UnwrapParams unwrap;
  RasterParams raster;
  RgfParams rgf;
  MsEdgeParams texture_edges;  // low / high on the Sobel magnitude of the eq. 1 grey (0..255)
  MsEdgeParams normal_edges;   // low / high in degrees (eqs. 4-6)
  double overlap = 0.5;        // fusion: drop a texture chain above this share next to normal chains
  int fusion_radius_px = 2;
  double min_trace_length_m = 0.2;
  bool geometry_only = false;  // use the normal map only (also the automatic mode for clouds without colour)
  // Refuse images whose maps and filter buffers need more than this (0: the available memory, from
  // /proc/meminfo, less a quarter).
  std::uint64_t memory_limit_bytes = 0;
  std::vector<ControlPoint> control_points;
};

struct Trace {
  int id = 0;
  std::string source;                   // "normal" or "texture"
  std::vector<Eigen::Vector3d> points;  // input coordinates, metres, in chain order
  double length_m = 0.0;
};

struct ControlResult {
  ControlPoint point;
  Eigen::Vector3d transformed;  // through UV, the pixel grid and the triangle buffer back to 3D
  double error_eq8_m = 0.0;     // sqrt((dX^2 + dY^2 + dZ^2) / 3), the paper's eq. 8
  double error_m = 0.0;         // Euclidean
  double surface_distance_m = 0.0;  // from the point to the mesh (the part no pipeline can remove)
};

struct AreaDensity {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // the cloud's overall (area-weighted) normal
  double projected_length_m = 0.0;                    // L: traces projected on the plane
  double projected_area_m2 = 0.0;                     // S: the mesh projected on the plane
  double f_per_m = 0.0;                               // eq. 7: f = L / S
};

struct TraceResult {
  std::vector<Trace> traces;
  bool geometry_only = false;
  std::string geometry_only_reason;
  std::size_t input_points = 0;
  std::string input_kind;  // "cloud" or "mesh"
  WorkMesh mesh;
  UvMap uv;
  Raster raster;
  Mask texture_edges;  // the texture chains (thinned, long enough), 0/255; empty in geometry-only mode
  Mask normal_edges;
  MsEdgeResult texture_msedge, normal_msedge;  // MSEdge before chain linking (fused and thinned)
  FusionResult fusion;
  std::size_t texture_chains_short = 0, normal_chains_short = 0;  // below --min-trace-length
  AreaDensity density;
  std::vector<ControlResult> control;
  std::vector<std::pair<std::string, double>> timings_s;  // per stage, in order
  nlohmann::json report;  // what report.json holds (filled by extract_traces)
};

using ProgressFn = std::function<void(const StageProgress&)>;

Result<TraceResult> extract_traces(const PointCloud& cloud, const TraceParams& params, const ProgressFn& progress = {});
Result<TraceResult> extract_traces(const TriangleMesh& mesh, const TraceParams& params, const ProgressFn& progress = {});

// Writes traces.csv, traces.ply, traces-on-cloud.ply, texture.png (unless geometry-only), normal.png,
// edges-texture.png, edges-normal.png, edges-fused.png and report.json into `dir` (created).
// `cloud` is the input (a mesh's vertices for mesh input).
Result<std::vector<std::filesystem::path>> write_trace_outputs(const TraceResult& result, const PointCloud& cloud,
                                                               const std::filesystem::path& dir);

// Refuses an --image-size whose maps could not fit (worst case: a square UV box) before anything is
// read or allocated: invalid_argument naming the size, the bytes needed and the limit.
Result<void> check_image_size(int image_size, std::uint64_t memory_limit_bytes);

// Control points: one per line, "x y z" or "name x y z", separated by spaces, tabs or commas; a header
// line and lines starting with # are skipped.
Result<std::vector<ControlPoint>> read_control_points(const std::filesystem::path& file);

// Length-based agreement of detected traces with reference traces: a reference sample (every sample_m)
// within tolerance_m of a detected trace counts towards recall, a detected sample within tolerance_m of
// a reference trace towards precision.
struct TraceAgreement {
  double reference_length_m = 0.0;
  double reference_matched_m = 0.0;
  double detected_length_m = 0.0;
  double detected_matched_m = 0.0;
  [[nodiscard]] double recall() const { return reference_length_m > 0 ? reference_matched_m / reference_length_m : 0.0; }
  [[nodiscard]] double precision() const { return detected_length_m > 0 ? detected_matched_m / detected_length_m : 0.0; }
};
TraceAgreement compare_traces(const std::vector<std::vector<Eigen::Vector3d>>& detected,
                              const std::vector<std::vector<Eigen::Vector3d>>& reference, double tolerance_m,
                              double sample_m = 0.005);

// Polylines from a trace CSV (traces.csv, or a simulator's truth-traces.csv): `trace_id,seq,x,y,z,KIND`
// with any name for the sixth column; rows of one trace in seq order. Labels are the sixth column.
Result<Polylines> read_trace_csv(const std::filesystem::path& file);

// The agreement of `traces` with a reference file, per reference kind and overall, as report.json
// holds it ("truth": ...). Kinds ridge and valley are also summed as "crease".
nlohmann::json score_against(const std::vector<Trace>& traces, const Polylines& reference, double tolerance_m);

// A SectorConsumer for live scans: collects the sectors, runs extract_traces() in finish() and writes
// the outputs into the run's folder.
class TraceExtractor final : public SectorConsumer {
 public:
  explicit TraceExtractor(TraceParams params) : params_(std::move(params)) {}
  Result<void> consume(const PointSector& sector) override;
  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override;
  [[nodiscard]] std::size_t points() const noexcept { return cloud_.size(); }

 private:
  TraceParams params_;
  PointCloud cloud_;
};

}  // namespace lithoscan::processing::traces
