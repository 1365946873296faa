// SPDX-License-Identifier: GPL-3.0-or-later
// The whole analysis: surface, facets, sets, spacing, traces and persistence, block size, report.json.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "lithoscan/core/log.hpp"
#include "lithoscan/processing/mesh.hpp"
#include "lithoscan/processing/mesh/kdtree.hpp"
#include "lithoscan/processing/sets/sets.hpp"
#include "lithoscan/processing/sets/stereonet.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::processing::sets {
namespace {


class Stopwatch {
 public:
  explicit Stopwatch(std::vector<std::pair<std::string, double>>& timings) : timings_(timings) {}
  void lap(const char* stage) {
    const auto now = std::chrono::steady_clock::now();
    timings_.emplace_back(stage, std::chrono::duration<double>(now - t_).count());
    t_ = now;
  }

 private:
  std::vector<std::pair<std::string, double>>& timings_;
  std::chrono::steady_clock::time_point t_ = std::chrono::steady_clock::now();
};

Result<void> check_params(const SetsParams& p) {
  if (!(p.trace_max_angle_deg > 0 && p.trace_max_angle_deg <= 90)) {
    return fail(Errc::invalid_argument, "trace angle {} deg is out of range (0 to 90)", p.trace_max_angle_deg);
  }
  if (!(p.censor_distance_m >= 0)) return fail(Errc::invalid_argument, "censoring distance {} m must not be negative", p.censor_distance_m);
  if (p.spacing_bins < 1 || p.spacing_bins > 1000) return fail(Errc::invalid_argument, "spacing bins {} is out of range (1 to 1000)", p.spacing_bins);
  return {};
}

double spacing_join(const SetsParams& p) { return p.spacing_join_m; }

nlohmann::json orientation_json(const Eigen::Vector3d& n) {
  const auto o = orientation_of(n);
  return {{"dip_deg", o.dip_deg}, {"dip_direction_deg", o.dip_direction_deg}, {"normal", {n.x(), n.y(), n.z()}}};
}

Result<SetsResult> run(traces::WorkMesh mesh, const SetsParams& params, const Polylines* traces_in, std::size_t points, std::string kind,
                       std::vector<std::pair<std::string, double>> timings) {
  SetsResult r;
  r.mesh = std::move(mesh);
  r.input_points = points;
  r.input_kind = std::move(kind);
  r.timings_s = std::move(timings);
  Stopwatch sw(r.timings_s);
  auto facets = extract_facets(r.mesh, params.facets);
  if (!facets) return fail(facets.error());
  // Collinear (or nearly) points triangulate into slivers without area: no normal can be computed.
  Eigen::AlignedBox3d box;
  for (const auto& v : r.mesh.vertices) box.extend(v);
  const double diagonal = box.isEmpty() ? 0.0 : box.diagonal().norm();
  if (!(facets->surface_area_m2 > 1e-6 * diagonal * diagonal)) {
    return fail(Errc::invalid_argument, "the points are (nearly) collinear: their triangles have no area ({:.3g} m2 over {:.3g} m), no normal can be computed",
                facets->surface_area_m2, diagonal);
  }
  r.facets = std::move(*facets);
  sw.lap("facets");
  LITHOSCAN_TRY(analyse_facets(r, params, traces_in));
  return r;
}

}  // namespace

Result<SetsResult> extract_sets(const PointCloud& cloud, const SetsParams& params, const Polylines* traces) {
  LITHOSCAN_TRY(check_params(params));
  std::vector<std::pair<std::string, double>> timings;
  Stopwatch sw(timings);
  auto mesh = traces::triangulate_cloud(cloud, params.facets.triangulation);
  if (!mesh) return fail(mesh.error());
  sw.lap("triangulation");
  return run(std::move(*mesh), params, traces, cloud.size(), "cloud", std::move(timings));
}

Result<SetsResult> extract_sets(const TriangleMesh& input, const SetsParams& params, const Polylines* traces) {
  LITHOSCAN_TRY(check_params(params));
  std::vector<std::pair<std::string, double>> timings;
  Stopwatch sw(timings);
  auto mesh = traces::work_mesh_from(input);
  if (!mesh) return fail(mesh.error());
  sw.lap("mesh");
  return run(std::move(*mesh), params, traces, input.vertices.size(), "mesh", std::move(timings));
}

Result<void> analyse_facets(SetsResult& r, const SetsParams& params, const Polylines* traces_in) {
  Stopwatch sw(r.timings_s);
  std::vector<Pole> poles;
  poles.reserve(r.facets.facets.size());
  for (const auto& f : r.facets.facets) poles.push_back({f.normal, f.area_m2});
  auto clusters = cluster_poles(poles, params.clustering);
  if (!clusters) return fail(clusters.error());
  r.clustering = std::move(*clusters);
  for (std::size_t i = 0; i < r.facets.facets.size(); ++i) r.facets.facets[i].set = r.clustering.assignment[i];
  sw.lap("clustering");

  r.sets.clear();
  for (std::size_t k = 0; k < r.clustering.means.size(); ++k) {
    SetSummary s;
    s.id = static_cast<int>(k) + 1;
    s.colour = set_colour(static_cast<int>(k));
    std::vector<Pole> mine;
    std::vector<Eigen::Vector3d> centroids, normals_k;
    for (const auto& f : r.facets.facets) {
      if (f.set != static_cast<int>(k)) continue;
      mine.push_back({f.normal, f.area_m2});
      centroids.push_back(f.centroid);
      normals_k.push_back(f.normal);
      s.area_m2 += f.area_m2;
    }
    s.facets = mine.size();
    s.fisher = fisher_stats(mine);
    s.orientation = orientation_of(s.fisher.mean);
    s.spacing = normal_spacing(centroids, normals_k, s.fisher.mean, spacing_join(params), params.spacing_bins);
    r.sets.push_back(std::move(s));
  }
  sw.lap("spacing");

  // Traces: given in input coordinates.
  r.traces.clear();
  r.trace_sets.clear();
  if (traces_in != nullptr) {
    r.traces = traces_in->lines;
    const double censor = params.censor_distance_m > 0 ? params.censor_distance_m : 3.0 * r.mesh.median_edge_m;
    r.trace_sets = assign_traces(r.traces, r, params.trace_max_angle_deg, censor);
    for (const auto& t : r.trace_sets) {
      if (t.set < 0) continue;
      auto& p = r.sets[static_cast<std::size_t>(t.set)].persistence;
      ++p.traces;
      p.total_length_m += t.length_m;
      p.max_length_m = std::max(p.max_length_m, t.length_m);
      if (t.censored_ends == 1) ++p.censored_one;
      if (t.censored_ends == 2) ++p.censored_both;
    }
    for (auto& s : r.sets) {
      auto& p = s.persistence;
      if (p.traces == 0) continue;
      p.mean_length_m = p.total_length_m / static_cast<double>(p.traces);
      double sum = 0.0;
      std::size_t n = 0;
      for (const auto& t : r.trace_sets) {
        if (t.set == s.id - 1 && t.censored_ends == 0) {
          sum += t.length_m;
          ++n;
        }
      }
      p.mean_uncensored_m = n > 0 ? sum / static_cast<double>(n) : 0.0;
    }
    sw.lap("traces");
  }

  std::vector<double> spacing;
  std::vector<Eigen::Vector3d> normals;
  for (const auto& s : r.sets) {
    spacing.push_back(s.spacing.mean_m);
    normals.push_back(s.fisher.mean);
  }
  r.block = block_size(spacing, normals);

  if (r.facets.facets.empty()) {
    r.status = fmt::format("no set found: no planar facet of at least {} m2 (flatness {} m, angle {} deg)", params.facets.min_area_m2,
                           params.facets.max_distance_m, params.facets.max_angle_deg);
  } else if (r.sets.empty()) {
    r.status = fmt::format("no set found: no cluster of poles holds {:.0f} % of the facet area", 100.0 * params.clustering.min_share);
  } else {
    r.status = "ok";
  }

  // report.json
  auto& j = r.report;
  j = nlohmann::json::object();
  j["unit"] = "m";
  j["status"] = r.status;
  j["convention"] = "x east, y north, z up; dip 0-90 deg, dip direction 0-360 deg clockwise from north; poles on the lower hemisphere";
  j["input"] = {{"kind", r.input_kind}, {"points", r.input_points}};
  j["surface"] = {{"vertices", r.mesh.vertices.size()},
                  {"triangles", r.mesh.faces.size()},
                  {"area_m2", r.facets.surface_area_m2},
                  {"median_edge_m", r.mesh.median_edge_m},
                  {"origin", {r.mesh.frame.origin.x(), r.mesh.frame.origin.y(), r.mesh.frame.origin.z()}},
                  {"face", orientation_json(r.mesh.frame.normal)}};
  const auto& fp = params.facets;
  const auto& cp = params.clustering;
  j["parameters"] = {{"normal_rings", r.facets.normal_rings}, {"normal_scale_m", fp.normal_scale_m},     {"facet_angle_deg", fp.max_angle_deg}, {"flatness_m", fp.max_distance_m},
                     {"min_facet_area_m2", fp.min_area_m2}, {"min_triangles", fp.min_triangles},  {"sets", cp.sets},
                     {"bandwidth_deg", cp.bandwidth_deg},   {"merge_deg", cp.merge_deg},           {"min_share", cp.min_share},
                     {"set_angle_deg", cp.max_angle_deg},   {"trace_angle_deg", params.trace_max_angle_deg},
                     {"spacing_join_m", spacing_join(params)}};
  double assigned = 0.0;
  for (const auto& f : r.facets.facets)
    if (f.set >= 0) assigned += f.area_m2;
  j["facets"] = {{"count", r.facets.facets.size()},
                 {"area_m2", r.facets.facet_area_m2},
                 {"share_of_surface", r.facets.surface_area_m2 > 0 ? r.facets.facet_area_m2 / r.facets.surface_area_m2 : 0.0},
                 {"assigned_area_m2", assigned},
                 {"regions_too_small", r.facets.regions_too_small}};
  auto& peaks = j["density_peaks"] = nlohmann::json::array();
  for (std::size_t i = 0; i < r.clustering.peaks.size(); ++i) {
    auto o = orientation_json(r.clustering.peaks[i]);
    o["density"] = r.clustering.peak_density[i];
    peaks.push_back(o);
  }
  auto& sets_j = j["sets"] = nlohmann::json::array();
  for (const auto& s : r.sets) {
    nlohmann::json e = orientation_json(s.fisher.mean);
    e["set_id"] = s.id;
    e["colour"] = {s.colour[0], s.colour[1], s.colour[2]};
    e["facets"] = s.facets;
    e["area_m2"] = s.area_m2;
    e["fisher"] = {{"k", s.fisher.k}, {"weighted_k", s.fisher.weighted_k}, {"resultant", s.fisher.resultant}, {"alpha95_deg", s.fisher.alpha95_deg}};
    e["spacing"] = {{"planes", s.spacing.planes},   {"mean_m", s.spacing.mean_m},
                    {"median_m", s.spacing.median_m}, {"values_m", s.spacing.values_m},
                    {"histogram_edges_m", s.spacing.histogram_edges_m}, {"histogram", s.spacing.histogram},
                    {"method", "DSE normal spacing, full persistence: offsets of the facets' centroids along the mean normal, sorted; "
                               "each facet is a plane (facets within spacing_join_m of each other's planes are one when it is set)"}};
    if (traces_in != nullptr) {
      const auto& p = s.persistence;
      e["persistence"] = {{"traces", p.traces},
                          {"total_length_m", p.total_length_m},
                          {"mean_length_m", p.mean_length_m},
                          {"max_length_m", p.max_length_m},
                          {"censored_one_end", p.censored_one},
                          {"censored_both_ends", p.censored_both},
                          {"mean_uncensored_length_m", p.mean_uncensored_m},
                          {"note", "a censored trace ends at the edge of the scanned face: its length is a lower bound"}};
    }
    sets_j.push_back(e);
  }
  j["block_size"] = {{"jv_per_m3", r.block.jv_per_m3}, {"vb_m3", r.block.vb_m3}, {"method", r.block.method}};
  if (r.block.method == "beta Jv^-3") {
    j["block_size"]["beta"] = r.block.beta;
    j["block_size"]["note"] = fmt::format("fewer than three sets: Vb = beta Jv^-3 with beta = {:g} (Palmstrom's common value)", r.block.beta);
  } else if (r.block.method == "three sets") {
    j["block_size"]["sets_used"] = {r.block.sets_used[0] + 1, r.block.sets_used[1] + 1, r.block.sets_used[2] + 1};
    j["block_size"]["note"] = "Vb = S1 S2 S3 / (sin g12 sin g23 sin g31), the three sets of smallest spacing";
  }
  if (traces_in != nullptr) {
    std::size_t assigned_traces = 0;
    for (const auto& t : r.trace_sets) assigned_traces += t.set >= 0 ? 1 : 0;
    j["traces"] = {{"given", r.traces.size()}, {"assigned", assigned_traces}, {"max_angle_deg", params.trace_max_angle_deg}};
  }
  auto& t = j["timings_s"] = nlohmann::json::object();
  for (const auto& [k, v] : r.timings_s) t[k] = v;
  return {};
}

std::vector<SetTrace> assign_traces(const std::vector<std::vector<Eigen::Vector3d>>& traces_in, const SetsResult& r, double max_angle_deg,
                                    double censor_distance_m) {
  std::vector<SetTrace> out;
  const auto& mesh = r.mesh;
  const Eigen::Vector3d origin = mesh.frame.origin;
  // Vertex -> set of a facet through it (for "what is under the trace").
  std::vector<int> vertex_set(mesh.vertices.size(), -1);
  for (std::size_t f = 0; f < mesh.faces.size(); ++f) {
    const auto id = r.facets.face_facet[f];
    if (id < 0) continue;
    const int s = r.facets.facets[static_cast<std::size_t>(id)].set;
    if (s < 0) continue;
    for (auto v : mesh.faces[f]) vertex_set[v] = s;
  }
  const mesh::KdTree tree(mesh.vertices);
  const mesh::Topology topo(mesh.vertices.size(), mesh.faces);
  std::vector<Eigen::Vector3d> border;
  for (std::size_t v = 0; v < mesh.vertices.size(); ++v)
    if (topo.on_boundary[v]) border.push_back(mesh.vertices[v]);
  const mesh::KdTree border_tree(border);
  for (std::size_t i = 0; i < traces_in.size(); ++i) {
    SetTrace st;
    st.trace = static_cast<int>(i);
    const auto& line = traces_in[i];
    for (std::size_t k = 1; k < line.size(); ++k) st.length_m += (line[k] - line[k - 1]).norm();
    if (line.size() < 2 || st.length_m <= 0) {
      out.push_back(st);
      continue;
    }
    // The trace's direction: its principal axis.
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const auto& p : line) mean += p - origin;
    mean /= static_cast<double>(line.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto& p : line) cov += (p - origin - mean) * (p - origin - mean).transpose();
    Eigen::Vector3d dir = line.back() - line.front();
    if (line.size() > 2) dir = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvectors().col(2);
    dir.normalize();
    // Sets under the trace (sampled along it).
    std::vector<char> under(r.sets.size(), 0);
    const int samples = 16;
    for (int k = 0; k <= samples; ++k) {
      const double at = st.length_m * k / samples;
      double walked = 0.0;
      Eigen::Vector3d p = line.back();
      for (std::size_t q = 1; q < line.size(); ++q) {
        const double seg = (line[q] - line[q - 1]).norm();
        if (walked + seg >= at && seg > 0) {
          p = line[q - 1] + (at - walked) / seg * (line[q] - line[q - 1]);
          break;
        }
        walked += seg;
      }
      std::uint32_t idx[4];
      const std::size_t n = tree.knn(p - origin, 4, idx, nullptr);
      for (std::size_t m = 0; m < n; ++m)
        if (vertex_set[idx[m]] >= 0) under[static_cast<std::size_t>(vertex_set[idx[m]])] = 1;
    }
    int best_other = -1, best_any = -1;
    double a_other = max_angle_deg, a_any = max_angle_deg;
    for (std::size_t s = 0; s < r.sets.size(); ++s) {
      const double a = std::asin(std::clamp(std::abs(dir.dot(r.sets[s].fisher.mean)), 0.0, 1.0)) / kDeg;
      if (a <= a_any) {
        a_any = a;
        best_any = static_cast<int>(s);
      }
      if (!under[s] && a <= a_other) {
        a_other = a;
        best_other = static_cast<int>(s);
      }
    }
    st.set = best_other >= 0 ? best_other : best_any;
    st.angle_to_plane_deg = st.set == best_other && best_other >= 0 ? a_other : a_any;
    if (border_tree.size() > 0) {
      for (const auto* end : {&line.front(), &line.back()}) {
        std::uint32_t idx = 0;
        float d2 = 0.0f;
        if (border_tree.knn(*end - origin, 1, &idx, &d2) == 1 && std::sqrt(static_cast<double>(d2)) <= censor_distance_m) ++st.censored_ends;
      }
    }
    out.push_back(st);
  }
  return out;
}

Result<void> SetsExtractor::consume(const PointSector& sector) {
  collect_sector(cloud_, sector);
  return {};
}

Result<Outputs> SetsExtractor::finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) {
  if (progress) progress({"sets", 0.0, fmt::format("{} points", cloud_.size())});
  // The traces step's output next to ours, when it ran before this step.
  std::optional<Polylines> traces;
  const auto traces_csv = out_dir.parent_path() / "traces" / "traces.csv";
  std::error_code ec;
  if (std::filesystem::exists(traces_csv, ec)) {
    auto t = traces::read_trace_csv(traces_csv);
    if (!t) return fail(t.error());
    traces = std::move(*t);
  }
  auto result = extract_sets(cloud_, params_, traces ? &*traces : nullptr);
  if (!result) return fail(result.error());
  if (traces) result->report["traces"]["file"] = traces_csv.string();
  auto files = write_set_outputs(*result, out_dir);
  if (!files) return fail(files.error());
  if (progress) progress({"sets", 1.0, result->status});
  return Outputs{std::move(*files), result->report};
}

}  // namespace lithoscan::processing::sets
