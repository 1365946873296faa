// SPDX-License-Identifier: GPL-3.0-or-later
// The parts of the tunnel outputs that the whole-cloud run (TunnelConsumer::finish) and the chainage
// tiler's merge (tiler.cpp) both write, so that both write them the same way. Private to processing/tunnel.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"

namespace lithoscan::processing::tunnel::report_parts {

nlohmann::json face_quality_json(const mesh::Quality& q);
// "the cloud does not lie along the design's axis: ..." with the counts of the model filter.
Error not_on_design(const ModelFilterCounts& c, double threshold, double length);
std::vector<std::string> deviation_ply_comments(const ColourRamp& ramp);
std::vector<std::string> mesh_ply_comments(const TunnelParams& prm);
SurfaceParams surface_params(const TunnelParams& prm);
// Vertex colours: the mean of the `neighbours` nearest rendered points (kd-tree).
void colour_mesh_vertices(TriangleMesh& mesh, const PointCloud& rendered, int neighbours, unsigned workers);
// surface.to_json() with the manifold check and the face quality of surface.mesh.
nlohmann::json mesh_checks_json(const SurfaceResult& surface);
// The report's "deviation" block (null when dev is empty).
nlohmann::json deviation_stats_json(const std::vector<float>& dev, double allowable);

struct ReportInputs {
  const TunnelDesign* design = nullptr;
  const TunnelParams* params = nullptr;
  const ModelFilterCounts* counts = nullptr;
  std::uint64_t consumed = 0, sectors = 0, deviation_points = 0, voxel_kept = 0;
  ColourRamp ramp;
  const nlohmann::json* stats = nullptr;
  const std::vector<SectionRow>* rows = nullptr;
  const DeviationMap* map = nullptr;
  std::uint64_t map_from_mesh = 0;
  const nlohmann::json* mesh_json = nullptr;  // null json: no mesh
};
// report.json without truth, timings and files.
nlohmann::json report_json(const ReportInputs& in);
// Adds the timings and the file list to `report`, writes DIR/report.json, appends it to result.files
// and moves the report into result.report.
Result<void> write_report(const std::filesystem::path& out, nlohmann::json report, nlohmann::json timings, Outputs& result);

}  // namespace lithoscan::processing::tunnel::report_parts
