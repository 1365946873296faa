// SPDX-License-Identifier: GPL-3.0-or-later
// Control-point files and the comparison of traces with reference traces (recall / precision by length).
#include <charconv>
#include <cmath>
#include <sstream>
#include <map>
#include <unordered_map>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::processing::traces {

Result<std::vector<ControlPoint>> read_control_points(const std::filesystem::path& file) {
  auto text = read_file(file);
  if (!text) return fail(text.error());
  std::vector<ControlPoint> out;
  std::istringstream in(*text);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    for (auto& c : line)
      if (c == ',' || c == ';' || c == '\t' || c == '\r') c = ' ';
    std::istringstream ls(line);
    std::vector<std::string> tok;
    for (std::string t; ls >> t;) tok.push_back(t);
    if (tok.empty() || tok[0][0] == '#') continue;
    auto number_of = [](const std::string& s, double& v) {
      const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
      return r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(v);
    };
    double v[3];
    const bool named = tok.size() == 4;
    if (tok.size() != 3 && tok.size() != 4) {
      return fail(Errc::parse_error, "{}:{}: expected 'x y z' or 'name x y z', got {} fields", file.string(), number, tok.size());
    }
    const std::size_t off = named ? 1 : 0;
    bool ok = true;
    for (int k = 0; k < 3; ++k) ok = ok && number_of(tok[off + static_cast<std::size_t>(k)], v[k]);
    if (!ok) {
      if (out.empty() && number == 1) continue;  // a header
      return fail(Errc::parse_error, "{}:{}: '{}' is not three numbers", file.string(), number, line);
    }
    out.push_back({named ? tok[0] : fmt::format("P{}", out.size() + 1), Eigen::Vector3d(v[0], v[1], v[2])});
  }
  if (out.empty()) return fail(Errc::parse_error, "{}: no control points", file.string());
  return out;
}

TraceAgreement compare_traces(const std::vector<std::vector<Eigen::Vector3d>>& detected,
                              const std::vector<std::vector<Eigen::Vector3d>>& reference, double tolerance_m, double sample_m) {
  struct Samples {
    std::vector<Eigen::Vector3d> points;
    std::vector<double> weight;  // length each sample stands for
  };
  auto sample = [&](const std::vector<std::vector<Eigen::Vector3d>>& lines) {
    Samples s;
    for (const auto& l : lines) {
      for (std::size_t i = 1; i < l.size(); ++i) {
        const Eigen::Vector3d d = l[i] - l[i - 1];
        const double len = d.norm();
        const int n = std::max(1, static_cast<int>(std::ceil(len / sample_m)));
        for (int k = 0; k < n; ++k) {
          s.points.push_back(l[i - 1] + d * ((k + 0.5) / n));
          s.weight.push_back(len / n);
        }
      }
    }
    return s;
  };
  const Samples det = sample(detected), ref = sample(reference);
  auto key = [&](const Eigen::Vector3d& p, int dx, int dy, int dz) {
    const auto x = static_cast<std::int64_t>(std::floor(p.x() / tolerance_m)) + dx;
    const auto y = static_cast<std::int64_t>(std::floor(p.y() / tolerance_m)) + dy;
    const auto z = static_cast<std::int64_t>(std::floor(p.z() / tolerance_m)) + dz;
    return static_cast<std::uint64_t>(x * 73856093) ^ static_cast<std::uint64_t>(y * 19349663) ^ static_cast<std::uint64_t>(z * 83492791);
  };
  auto matched = [&](const Samples& query, const Samples& target) {
    std::unordered_multimap<std::uint64_t, std::size_t> grid;
    grid.reserve(target.points.size());
    for (std::size_t i = 0; i < target.points.size(); ++i) grid.emplace(key(target.points[i], 0, 0, 0), i);
    double total = 0;
    const double t2 = tolerance_m * tolerance_m;
    for (std::size_t i = 0; i < query.points.size(); ++i) {
      bool hit = false;
      for (int dx = -1; dx <= 1 && !hit; ++dx)
        for (int dy = -1; dy <= 1 && !hit; ++dy)
          for (int dz = -1; dz <= 1 && !hit; ++dz) {
            auto [a, b] = grid.equal_range(key(query.points[i], dx, dy, dz));
            for (auto it = a; it != b; ++it) {
              if ((target.points[it->second] - query.points[i]).squaredNorm() <= t2) {
                hit = true;
                break;
              }
            }
          }
      if (hit) total += query.weight[i];
    }
    return total;
  };
  TraceAgreement a;
  for (double w : ref.weight) a.reference_length_m += w;
  for (double w : det.weight) a.detected_length_m += w;
  a.reference_matched_m = matched(ref, det);
  a.detected_matched_m = matched(det, ref);
  return a;
}

Result<Polylines> read_trace_csv(const std::filesystem::path& file) {
  auto text = read_file(file);
  if (!text) return fail(text.error());
  std::istringstream in(*text);
  std::string line;
  int number = 0;
  Polylines out;
  out.unit = "m";
  std::map<long long, std::size_t> index;  // trace_id -> line
  while (std::getline(in, line)) {
    ++number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;
    if (number == 1) {
      if (line.rfind("trace_id,seq,x,y,z,", 0) != 0) return fail(Errc::parse_error, "{}:1: expected the header trace_id,seq,x,y,z,<kind>", file.string());
      continue;
    }
    std::istringstream ls(line);
    std::vector<std::string> f;
    for (std::string c; std::getline(ls, c, ',');) f.push_back(c);
    if (f.size() != 6) return fail(Errc::parse_error, "{}:{}: expected 6 fields, got {}", file.string(), number, f.size());
    long long id = 0, seq = 0;
    double v[3];
    bool ok = std::from_chars(f[0].data(), f[0].data() + f[0].size(), id).ec == std::errc() &&
              std::from_chars(f[1].data(), f[1].data() + f[1].size(), seq).ec == std::errc();
    for (int k = 0; k < 3; ++k) ok = ok && std::from_chars(f[2 + static_cast<std::size_t>(k)].data(), f[2 + static_cast<std::size_t>(k)].data() + f[2 + static_cast<std::size_t>(k)].size(), v[k]).ec == std::errc();
    if (!ok) return fail(Errc::parse_error, "{}:{}: '{}' is not trace_id,seq,x,y,z,kind", file.string(), number, line);
    auto [it, fresh] = index.try_emplace(id, out.lines.size());
    if (fresh) {
      out.lines.emplace_back();
      out.labels.push_back(f[5]);
    }
    out.lines[it->second].emplace_back(v[0], v[1], v[2]);
  }
  if (out.lines.empty()) return fail(Errc::parse_error, "{}: no traces", file.string());
  return out;
}

nlohmann::json score_against(const std::vector<Trace>& traces, const Polylines& reference, double tolerance_m) {
  std::vector<std::vector<Eigen::Vector3d>> detected;
  for (const auto& t : traces) detected.push_back(t.points);
  std::map<std::string, std::vector<std::vector<Eigen::Vector3d>>> by_kind;
  for (std::size_t i = 0; i < reference.lines.size(); ++i) {
    const std::string kind = i < reference.labels.size() ? reference.labels[i] : "trace";
    by_kind[kind].push_back(reference.lines[i]);
    if (kind == "ridge" || kind == "valley") by_kind["crease"].push_back(reference.lines[i]);
  }
  nlohmann::json j;
  j["tolerance_m"] = tolerance_m;
  auto& kinds = j["recall"] = nlohmann::json::object();
  for (const auto& [kind, lines] : by_kind) {
    const auto a = compare_traces(detected, lines, tolerance_m);
    kinds[kind] = {{"recall", a.recall()}, {"reference_length_m", a.reference_length_m}};
  }
  const auto all = compare_traces(detected, reference.lines, tolerance_m);
  j["recall_all"] = all.recall();
  j["precision"] = all.precision();
  j["detected_length_m"] = all.detected_length_m;
  return j;
}

}  // namespace lithoscan::processing::traces
