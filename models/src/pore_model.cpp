// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/models/pore_model.hpp"

#include <numbers>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <numeric>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

namespace lithoscan {
namespace {


struct DisjointSet {
  std::vector<std::int32_t> parent;
  explicit DisjointSet(std::size_t n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  std::int32_t find(std::int32_t i) {
    while (parent[static_cast<std::size_t>(i)] != i) {
      parent[static_cast<std::size_t>(i)] = parent[static_cast<std::size_t>(parent[static_cast<std::size_t>(i)])];
      i = parent[static_cast<std::size_t>(i)];
    }
    return i;
  }
  void unite(std::int32_t a, std::int32_t b) {
    a = find(a);
    b = find(b);
    if (a != b) parent[static_cast<std::size_t>(std::max(a, b))] = std::min(a, b);
  }
};

bool boxes_overlap(const std::array<Eigen::Vector3d, 2>& a, const std::array<Eigen::Vector3d, 2>& b) {
  for (int i = 0; i < 3; ++i) {
    if (a[1][i] < b[0][i] || b[1][i] < a[0][i]) return false;
  }
  return true;
}

// Two ellipsoids overlap iff a surface point of one lies inside the other or one holds the other's
// centre; the surface is sampled on a 24 x 48 angle grid (enough for the shapes the phantom makes).
bool ellipsoids_overlap(const Ellipsoid& a, const Ellipsoid& b) {
  if (a.contains(b.center) || b.contains(a.center)) return true;
  for (int i = 0; i <= 24; ++i) {
    const double theta = std::numbers::pi * i / 24.0;
    for (int j = 0; j < 48; ++j) {
      const double phi = 2.0 * std::numbers::pi * j / 48.0;
      if (b.contains(a.surface_point(theta, phi)) || a.contains(b.surface_point(theta, phi))) return true;
    }
  }
  return false;
}

bool inside_extent(const Eigen::Vector3d& p, const std::array<double, 3>& extent) {
  for (int i = 0; i < 3; ++i) {
    if (p[i] < 0.0 || p[i] > extent[static_cast<std::size_t>(i)]) return false;
  }
  return true;
}

}  // namespace

double Ellipsoid::implicit(const Eigen::Vector3d& p) const noexcept {
  const Eigen::Vector3d q = axes.transpose() * (p - center);
  return (q.array() / semi_axes.array()).square().sum() - 1.0;
}

double Ellipsoid::signed_distance(const Eigen::Vector3d& p) const noexcept {
  const Eigen::Vector3d q = axes.transpose() * (p - center);
  const double k0 = (q.array() / semi_axes.array()).matrix().norm();
  const double k1 = (q.array() / semi_axes.array().square()).matrix().norm();
  if (k1 <= 0.0) return -semi_axes.minCoeff();
  return k0 * (k0 - 1.0) / k1;
}

Eigen::Vector3d Ellipsoid::gradient_direction(const Eigen::Vector3d& p) const noexcept {
  const Eigen::Vector3d q = axes.transpose() * (p - center);
  const Eigen::Vector3d g = axes * (q.array() / semi_axes.array().square()).matrix();
  const double n = g.norm();
  return n > 0 ? Eigen::Vector3d(g / n) : Eigen::Vector3d::UnitZ();
}

std::array<Eigen::Vector3d, 2> Ellipsoid::bounds() const noexcept {
  Eigen::Vector3d half;
  for (int j = 0; j < 3; ++j) {
    half[j] = std::sqrt(std::pow(axes(j, 0) * semi_axes[0], 2) + std::pow(axes(j, 1) * semi_axes[1], 2) +
                        std::pow(axes(j, 2) * semi_axes[2], 2));
  }
  return {center - half, center + half};
}

double Ellipsoid::volume() const noexcept { return 4.0 / 3.0 * std::numbers::pi * semi_axes.prod(); }

Eigen::Vector3d Ellipsoid::surface_point(double theta, double phi) const noexcept {
  const Eigen::Vector3d local(semi_axes[0] * std::sin(theta) * std::cos(phi),
                              semi_axes[1] * std::sin(theta) * std::sin(phi), semi_axes[2] * std::cos(theta));
  return center + axes * local;
}

void PoreModel::build_index(double padding_um) {
  const Eigen::Vector3d pad = Eigen::Vector3d::Constant(std::max(0.0, padding_um));
  padding_ = std::max(0.0, padding_um);
  all_.resize(ellipsoids.size());
  std::iota(all_.begin(), all_.end(), 0);
  bins_.clear();
  bin_size_ = 0.0;
  if (ellipsoids.empty()) return;
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300);
  Eigen::Vector3d hi = Eigen::Vector3d::Constant(-1e300);
  std::vector<double> sizes;
  for (const auto& e : ellipsoids) {
    auto b = e.bounds();
    b[0] -= pad;
    b[1] += pad;
    lo = lo.cwiseMin(b[0]);
    hi = hi.cwiseMax(b[1]);
    sizes.push_back((b[1] - b[0]).maxCoeff());
  }
  std::nth_element(sizes.begin(), sizes.begin() + static_cast<std::ptrdiff_t>(sizes.size() / 2), sizes.end());
  // Bins a quarter of the median box: a query then meets few ellipsoids that are far from it, at the
  // cost of listing each ellipsoid in a few dozen bins.
  bin_size_ = std::max(sizes[sizes.size() / 2] / 4.0, 1e-3);
  // Keep the grid to at most ~2M bins.
  const Eigen::Vector3d span = hi - lo;
  while ((span / bin_size_).array().ceil().prod() > 4.0e6) bin_size_ *= 1.25;
  bin_origin_ = lo;
  for (int i = 0; i < 3; ++i) bin_count_[static_cast<std::size_t>(i)] = std::max(1, static_cast<int>(std::ceil(span[i] / bin_size_)));
  bins_.assign(static_cast<std::size_t>(bin_count_[0]) * bin_count_[1] * bin_count_[2], {});
  for (std::size_t k = 0; k < ellipsoids.size(); ++k) {
    auto b = ellipsoids[k].bounds();
    b[0] -= pad;
    b[1] += pad;
    std::array<int, 3> i0{}, i1{};
    for (int i = 0; i < 3; ++i) {
      i0[static_cast<std::size_t>(i)] = std::clamp(static_cast<int>(std::floor((b[0][i] - lo[i]) / bin_size_)), 0, bin_count_[static_cast<std::size_t>(i)] - 1);
      i1[static_cast<std::size_t>(i)] = std::clamp(static_cast<int>(std::floor((b[1][i] - lo[i]) / bin_size_)), 0, bin_count_[static_cast<std::size_t>(i)] - 1);
    }
    for (int z = i0[2]; z <= i1[2]; ++z)
      for (int y = i0[1]; y <= i1[1]; ++y)
        for (int x = i0[0]; x <= i1[0]; ++x)
          bins_[(static_cast<std::size_t>(z) * bin_count_[1] + y) * bin_count_[0] + x].push_back(static_cast<std::int32_t>(k));
  }
}

const std::vector<std::int32_t>& PoreModel::candidates(const Eigen::Vector3d& p) const noexcept {
  if (bin_size_ <= 0.0 || bins_.empty()) return all_.size() == ellipsoids.size() ? all_ : empty_;
  std::array<int, 3> idx{};
  for (int i = 0; i < 3; ++i) {
    const int v = static_cast<int>(std::floor((p[i] - bin_origin_[i]) / bin_size_));
    if (v < 0 || v >= bin_count_[static_cast<std::size_t>(i)]) return empty_;
    idx[static_cast<std::size_t>(i)] = v;
  }
  return bins_[(static_cast<std::size_t>(idx[2]) * bin_count_[1] + idx[1]) * bin_count_[0] + idx[0]];
}

bool PoreModel::contains(const Eigen::Vector3d& p) const noexcept {
  if (all_.size() != ellipsoids.size()) {
    return std::any_of(ellipsoids.begin(), ellipsoids.end(), [&](const Ellipsoid& e) { return e.contains(p); });
  }
  for (auto k : candidates(p)) {
    if (ellipsoids[static_cast<std::size_t>(k)].contains(p)) return true;
  }
  return false;
}

double PoreModel::signed_distance(const Eigen::Vector3d& p) const noexcept {
  double d = 1e300;
  for (const auto& e : ellipsoids) d = std::min(d, e.signed_distance(p));
  return d;
}

void PoreModel::label_components(double spacing_um) {
  build_index();
  const std::size_t n = ellipsoids.size();
  DisjointSet sets(n);
  std::vector<std::array<Eigen::Vector3d, 2>> boxes;
  boxes.reserve(n);
  for (const auto& e : ellipsoids) boxes.push_back(e.bounds());
  // Candidate pairs come from the index bins that each box covers (not all n^2 pairs).
  std::vector<std::size_t> seen(n, static_cast<std::size_t>(-1));
  for (std::size_t i = 0; i < n; ++i) {
    std::array<int, 3> i0{}, i1{};
    for (int a = 0; a < 3; ++a) {
      const auto ua = static_cast<std::size_t>(a);
      i0[ua] = std::clamp(static_cast<int>(std::floor((boxes[i][0][a] - bin_origin_[a]) / bin_size_)), 0, bin_count_[ua] - 1);
      i1[ua] = std::clamp(static_cast<int>(std::floor((boxes[i][1][a] - bin_origin_[a]) / bin_size_)), 0, bin_count_[ua] - 1);
    }
    for (int z = i0[2]; z <= i1[2]; ++z)
      for (int y = i0[1]; y <= i1[1]; ++y)
        for (int x = i0[0]; x <= i1[0]; ++x) {
          for (auto jj : bins_[(static_cast<std::size_t>(z) * bin_count_[1] + y) * bin_count_[0] + x]) {
            const auto j = static_cast<std::size_t>(jj);
            if (j <= i || seen[j] == i) continue;
            seen[j] = i;
            if (boxes_overlap(boxes[i], boxes[j]) && ellipsoids_overlap(ellipsoids[i], ellipsoids[j])) {
              sets.unite(static_cast<std::int32_t>(i), static_cast<std::int32_t>(j));
            }
          }
        }
  }
  // Renumber roots 0..n-1 in order of first appearance.
  std::vector<std::int32_t> id_of_root(n, -1);
  std::vector<std::vector<std::size_t>> members;
  components.clear();
  for (std::size_t i = 0; i < n; ++i) {
    const auto root = static_cast<std::size_t>(sets.find(static_cast<std::int32_t>(i)));
    if (id_of_root[root] < 0) {
      id_of_root[root] = static_cast<std::int32_t>(components.size());
      components.push_back(PoreComponent{id_of_root[root], 0.0, 0.0});
      members.emplace_back();
    }
    ellipsoids[i].component = id_of_root[root];
    members[static_cast<std::size_t>(id_of_root[root])].push_back(i);
  }
  // Volumes inside the imaged volume: exact for a lone ellipsoid that lies wholly inside it, otherwise
  // by counting points of a grid over the clipped box (at most ~64k points a component, and never
  // coarser than needed: spacing_um is the finest).
  for (auto& comp : components) {
    const auto& list = members[static_cast<std::size_t>(comp.id)];
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300), hi = Eigen::Vector3d::Constant(-1e300);
    for (auto i : list) {
      lo = lo.cwiseMin(boxes[i][0]);
      hi = hi.cwiseMax(boxes[i][1]);
    }
    bool inside = true;
    for (int i = 0; i < 3; ++i) {
      const double e = extent_um[static_cast<std::size_t>(i)];
      inside = inside && lo[i] >= 0.0 && hi[i] <= e;
      lo[i] = std::max(lo[i], 0.0);
      hi[i] = std::min(hi[i], e);
    }
    if (list.size() == 1 && inside) {
      comp.volume_um3 = ellipsoids[list.front()].volume();
    } else {
      const Eigen::Vector3d span = (hi - lo).cwiseMax(0.0);
      const double h = std::max({spacing_um, 1e-3, std::cbrt(span.prod() / 65536.0)});
      std::uint64_t count = 0;
      for (double z = lo[2] + h / 2; z < hi[2]; z += h)
        for (double y = lo[1] + h / 2; y < hi[1]; y += h)
          for (double x = lo[0] + h / 2; x < hi[0]; x += h) {
            const Eigen::Vector3d p(x, y, z);
            for (auto i : list) {
              if (ellipsoids[i].contains(p)) {
                ++count;
                break;
              }
            }
          }
      comp.volume_um3 = static_cast<double>(count) * h * h * h;
    }
    comp.equivalent_radius_um = std::cbrt(3.0 * comp.volume_um3 / (4.0 * std::numbers::pi));
  }
}

std::vector<PoreModel::SurfaceSample> PoreModel::sample_surface(double spacing_um) const {
  std::vector<SurfaceSample> out;
  const double h = std::max(spacing_um, 1e-3);
  for (std::size_t k = 0; k < ellipsoids.size(); ++k) {
    const Ellipsoid& e = ellipsoids[k];
    const double r = e.semi_axes.maxCoeff();
    const int rings = std::max(4, static_cast<int>(std::ceil(std::numbers::pi * r / h)));
    for (int i = 0; i <= rings; ++i) {
      const double theta = std::numbers::pi * i / rings;
      const int around = std::max(1, static_cast<int>(std::ceil(2.0 * std::numbers::pi * r * std::sin(theta) / h)));
      for (int j = 0; j < around; ++j) {
        const double phi = 2.0 * std::numbers::pi * (j + 0.5 * (i % 2)) / around;
        const Eigen::Vector3d p = e.surface_point(theta, phi);
        if (!inside_extent(p, extent_um)) continue;
        bool covered = false;
        const auto& cand = all_.size() == ellipsoids.size() ? candidates(p) : all_;
        if (all_.size() == ellipsoids.size()) {
          for (auto o : cand) {
            if (static_cast<std::size_t>(o) != k && ellipsoids[static_cast<std::size_t>(o)].implicit(p) < 0.0) {
              covered = true;
              break;
            }
          }
        } else {
          for (std::size_t o = 0; o < ellipsoids.size() && !covered; ++o) covered = o != k && ellipsoids[o].implicit(p) < 0.0;
        }
        if (!covered) out.push_back({p, e.gradient_direction(p), e.component});
      }
    }
  }
  return out;
}

double PoreModel::porosity(double spacing_um) const {
  const double h = std::max(spacing_um, 1e-3);
  std::uint64_t inside = 0, total = 0;
  for (double z = h / 2; z < extent_um[2]; z += h)
    for (double y = h / 2; y < extent_um[1]; y += h)
      for (double x = h / 2; x < extent_um[0]; x += h) {
        ++total;
        if (contains({x, y, z})) ++inside;
      }
  return total == 0 ? 0.0 : static_cast<double>(inside) / static_cast<double>(total);
}

Result<void> PoreModel::save_json(const std::filesystem::path& file) const {
  nlohmann::json j;
  j["format"] = "lithoscan-pore-truth";
  j["version"] = 1;
  j["unit"] = "um";
  j["frame"] = "stack: x = column * PhysicalSizeX, y = row * PhysicalSizeY, z = slice * PhysicalSizeZ, origin at voxel (0,0,0) centre";
  j["extent_um"] = extent_um;
  j["description"] = description;
  auto& list = j["ellipsoids"];
  list = nlohmann::json::array();
  for (const auto& e : ellipsoids) {
    nlohmann::json o;
    o["kind"] = e.kind == PoreKind::pore ? "pore" : "fracture";
    o["center"] = {e.center.x(), e.center.y(), e.center.z()};
    o["semi_axes"] = {e.semi_axes.x(), e.semi_axes.y(), e.semi_axes.z()};
    o["axes"] = {{e.axes(0, 0), e.axes(1, 0), e.axes(2, 0)},
                 {e.axes(0, 1), e.axes(1, 1), e.axes(2, 1)},
                 {e.axes(0, 2), e.axes(1, 2), e.axes(2, 2)}};
    o["component"] = e.component;
    list.push_back(o);
  }
  auto& comps = j["components"];
  comps = nlohmann::json::array();
  for (const auto& c : components) {
    comps.push_back({{"id", c.id}, {"volume_um3", c.volume_um3}, {"equivalent_radius_um", c.equivalent_radius_um}});
  }
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  if (!out) return fail(Errc::io_error, "{}: cannot create the ground-truth file", file.string());
  out << j.dump(1) << '\n';
  out.flush();
  if (!out) return fail(Errc::io_error, "{}: write failed", file.string());
  return {};
}

Result<PoreModel> PoreModel::load_json(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return fail(Errc::not_found, "{}: cannot open the ground-truth file", file.string());
  PoreModel m;
  try {
    const auto j = nlohmann::json::parse(in);
    if (j.value("format", std::string()) != "lithoscan-pore-truth") {
      return fail(Errc::parse_error, "{}: not a Lithoscan ground-truth file (format key missing or different)", file.string());
    }
    if (j.value("unit", std::string()) != "um") {
      return fail(Errc::parse_error, "{}: unit must be 'um'", file.string());
    }
    m.extent_um = j.at("extent_um").get<std::array<double, 3>>();
    m.description = j.value("description", std::string());
    for (const auto& o : j.at("ellipsoids")) {
      Ellipsoid e;
      const auto c = o.at("center").get<std::array<double, 3>>();
      const auto s = o.at("semi_axes").get<std::array<double, 3>>();
      const auto a = o.at("axes").get<std::array<std::array<double, 3>, 3>>();
      e.center = {c[0], c[1], c[2]};
      e.semi_axes = {s[0], s[1], s[2]};
      for (int col = 0; col < 3; ++col)
        for (int row = 0; row < 3; ++row) e.axes(row, col) = a[static_cast<std::size_t>(col)][static_cast<std::size_t>(row)];
      e.kind = o.value("kind", std::string("pore")) == "fracture" ? PoreKind::fracture : PoreKind::pore;
      e.component = o.value("component", -1);
      if (!(e.semi_axes.array() > 0).all()) {
        return fail(Errc::parse_error, "{}: ellipsoid {} has a non-positive semi-axis", file.string(), m.ellipsoids.size());
      }
      m.ellipsoids.push_back(e);
    }
    for (const auto& o : j.value("components", nlohmann::json::array())) {
      m.components.push_back({o.at("id").get<std::int32_t>(), o.at("volume_um3").get<double>(),
                              o.at("equivalent_radius_um").get<double>()});
    }
  } catch (const nlohmann::json::exception& e) {
    return fail(Errc::parse_error, "{}: {}", file.string(), e.what());
  }
  m.build_index();
  return m;
}

}  // namespace lithoscan
