// SPDX-License-Identifier: GPL-3.0-or-later
// The tunnel scene: the cavity is {p : cavity_function(p) < 0}, the intersection of "inside the design
// shape offset by the over/under-break field", "above the floor" and "before the face", united with the
// niches. Rays march through it (big steps far from every surface, Lipschitz-bounded steps near them,
// then bisection), and are tested analytically against the clutter objects.
#include "lithoscan/simulators/laser_scanner/tunnel_scene.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/parallel.hpp"

namespace lithoscan::sim {
namespace {

constexpr double kPi = std::numbers::pi;

// A few cosine modes: a smooth, periodic-free random field for the floor and the face.
struct Waves {
  struct Mode {
    double ka, kb, phase, amplitude;
  };
  std::vector<Mode> modes;
  [[nodiscard]] double operator()(double a, double b) const noexcept {
    double v = 0.0;
    for (const auto& m : modes) v += m.amplitude * std::cos(m.ka * a + m.kb * b + m.phase);
    return v;
  }
};

Waves make_waves(std::mt19937_64& rng, int count, double rms, double lambda_min, double lambda_max) {
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  Waves w;
  double sum2 = 0.0;
  for (int i = 0; i < count; ++i) {
    const double lambda = lambda_min * std::pow(lambda_max / lambda_min, uni(rng));
    const double dir = uni(rng) * kPi;
    const double k = 2.0 * kPi / lambda;
    w.modes.push_back({k * std::cos(dir), k * std::sin(dir), uni(rng) * 2 * kPi, lambda});
    sum2 += lambda * lambda / 2.0;
  }
  const double c = sum2 > 0 ? rms / std::sqrt(sum2) : 0.0;
  for (auto& m : w.modes) m.amplitude *= c;
  return w;
}

Result<std::array<double, 2>> range_pair(const ConfigNode& parent, std::string_view key, std::array<double, 2> fallback) {
  auto c = parent.optional_child(key);
  if (!c) return fallback;
  auto v = c->as_list<double>();
  if (!v) return fail(v.error());
  if (v->size() != 2 || (*v)[0] < 0 || (*v)[0] > (*v)[1]) {
    return fail(c->error(Errc::invalid_argument, "expected [min, max] with 0 <= min <= max"));
  }
  return std::array<double, 2>{(*v)[0], (*v)[1]};
}

Result<void> read_number(const ConfigNode& parent, std::string_view key, double& target, double lo, double hi) {
  auto c = parent.optional_child(key);
  if (!c) return {};
  auto v = c->as<double>();
  if (!v) return fail(v.error());
  if (*v < lo || *v > hi) return fail(c->error(Errc::invalid_argument, fmt::format("{} is out of range ({} to {})", *v, lo, hi)));
  target = *v;
  return {};
}

Result<void> read_count(const ConfigNode& parent, std::string_view key, int& target, int hi) {
  auto c = parent.optional_child(key);
  if (!c) return {};
  auto v = c->as<int>();
  if (!v) return fail(v.error());
  if (*v < 0 || *v > hi) return fail(c->error(Errc::invalid_argument, fmt::format("{} is out of range (0 to {})", *v, hi)));
  target = *v;
  return {};
}

}  // namespace

bool is_clutter(std::int32_t label) noexcept {
  return label == kFloor || label == kScaffolding || label == kPerson || label == kVehicle || label == kStray || label == kFace;
}

Result<TunnelSceneParams> parse_tunnel_scene(const ConfigNode& node, std::uint64_t seed) {
  TunnelSceneParams p;
  p.seed = seed;
  LITHOSCAN_TRY(node.check_keys({"type", "design", "design_file", "excavation", "clutter", "openings", "floor_roughness_m",
                                 "face_offset_m", "face_roughness_m", "extend_start_m", "lining"}));
  if (auto inline_design = node.optional_child("design")) {
    auto d = parse_tunnel_design(*inline_design);
    if (!d) return fail(d.error());
    p.design = std::move(*d);
  } else if (auto file = node.optional_child("design_file")) {
    auto name = file->as<std::string>();
    if (!name) return fail(name.error());
    std::filesystem::path path(*name);
    if (path.is_relative()) path = std::filesystem::path(node.source()).parent_path() / path;
    auto d = load_tunnel_design(path);
    if (!d) return fail(d.error());
    p.design = std::move(*d);
  } else {
    return fail(node.error(Errc::parse_error, "a tunnel scene needs 'design' (a design map) or 'design_file'"));
  }
  if (auto e = node.optional_child("excavation")) {
    LITHOSCAN_TRY(e->check_keys({"smooth_rms_m", "smooth_wavelength_m", "blocks_per_100m2", "block_size_m", "block_depth_m",
                                 "block_edge_m", "max_abs_m", "mean_m"}));
    auto& x = p.excavation;
    LITHOSCAN_TRY(read_number(*e, "smooth_rms_m", x.smooth_rms_m, 0.0, 1.0));
    LITHOSCAN_TRY(read_number(*e, "smooth_wavelength_m", x.smooth_wavelength_m, 0.1, 100.0));
    LITHOSCAN_TRY(read_number(*e, "blocks_per_100m2", x.blocks_per_100m2, 0.0, 100.0));
    LITHOSCAN_TRY(read_number(*e, "block_edge_m", x.block_edge_m, 0.005, 1.0));
    LITHOSCAN_TRY(read_number(*e, "max_abs_m", x.max_abs_m, 0.001, 2.0));
    LITHOSCAN_TRY(read_number(*e, "mean_m", x.mean_m, -1.0, 1.0));
    auto size = range_pair(*e, "block_size_m", x.block_size_m);
    if (!size) return fail(size.error());
    x.block_size_m = *size;
    auto depth = range_pair(*e, "block_depth_m", x.block_depth_m);
    if (!depth) return fail(depth.error());
    x.block_depth_m = *depth;
  }
  if (auto c = node.optional_child("clutter")) {
    LITHOSCAN_TRY(c->check_keys({"scaffolding", "people", "vehicles", "stray_fraction"}));
    LITHOSCAN_TRY(read_count(*c, "scaffolding", p.clutter.scaffolding, 50));
    LITHOSCAN_TRY(read_count(*c, "people", p.clutter.people, 200));
    LITHOSCAN_TRY(read_count(*c, "vehicles", p.clutter.vehicles, 20));
    LITHOSCAN_TRY(read_number(*c, "stray_fraction", p.clutter.stray_fraction, 0.0, 0.5));
  }
  if (auto list = node.optional_child("openings")) {
    auto items = list->elements();
    if (!items) return fail(items.error());
    for (const auto& item : *items) {
      LITHOSCAN_TRY(item.check_keys({"chainage_m", "angle_deg", "width_m", "height_m", "depth_m"}));
      OpeningParams o;
      LITHOSCAN_TRY(read_number(item, "chainage_m", o.chainage_m, -1e9, 1e9));
      LITHOSCAN_TRY(read_number(item, "angle_deg", o.angle_deg, -90.0, 270.0));
      LITHOSCAN_TRY(read_number(item, "width_m", o.width_m, 0.1, 50.0));
      LITHOSCAN_TRY(read_number(item, "height_m", o.height_m, 0.1, 50.0));
      LITHOSCAN_TRY(read_number(item, "depth_m", o.depth_m, 0.3, 50.0));
      p.openings.push_back(o);
    }
  }
  if (auto l = node.optional_child("lining")) {
    LITHOSCAN_TRY(l->check_keys({"thickness_m", "wavelength_m", "thin_patches"}));
    LiningParams lining;
    auto range = range_pair(*l, "thickness_m", lining.thickness_m);
    if (!range) return fail(range.error());
    if ((*range)[1] > 1.0) return fail(l->child("thickness_m")->error(Errc::invalid_argument, "a lining thicker than 1 m is not a lining"));
    lining.thickness_m = *range;
    LITHOSCAN_TRY(read_number(*l, "wavelength_m", lining.wavelength_m, 0.2, 100.0));
    if (auto list = l->optional_child("thin_patches")) {
      auto items = list->elements();
      if (!items) return fail(items.error());
      for (const auto& item : *items) {
        LITHOSCAN_TRY(item.check_keys({"chainage_m", "angle_deg", "length_m", "width_m", "thickness_m"}));
        LiningPatch patch;
        LITHOSCAN_TRY(read_number(item, "chainage_m", patch.chainage_m, -1e9, 1e9));
        LITHOSCAN_TRY(read_number(item, "angle_deg", patch.angle_deg, -90.0, 270.0));
        LITHOSCAN_TRY(read_number(item, "length_m", patch.length_m, 0.05, 100.0));
        LITHOSCAN_TRY(read_number(item, "width_m", patch.width_m, 0.05, 100.0));
        LITHOSCAN_TRY(read_number(item, "thickness_m", patch.thickness_m, 0.0, 1.0));
        lining.thin_patches.push_back(patch);
      }
    }
    p.lining = std::move(lining);
  }
  LITHOSCAN_TRY(read_number(node, "floor_roughness_m", p.floor_roughness_m, 0.0, 0.5));
  LITHOSCAN_TRY(read_number(node, "face_offset_m", p.face_offset_m, 0.3, 100.0));
  LITHOSCAN_TRY(read_number(node, "face_roughness_m", p.face_roughness_m, 0.0, 0.25));
  LITHOSCAN_TRY(read_number(node, "extend_start_m", p.extend_start_m, 0.0, 100.0));
  return p;
}

// ---------------------------------------------------------------------------------------------------

TunnelScene::TunnelScene(TunnelSceneParams params) : params_(std::move(params)) {
  const auto& prof = params_.design.profile;
  has_floor_ = prof.open_bottom() && prof.bottom_y().has_value();
  shape_ = has_floor_ ? &prof.closed() : &prof.design();
  floor_y_ = has_floor_ ? *prof.bottom_y() : shape_->min_y();
  s_min_ = -params_.extend_start_m;
  s_face_ = params_.design.length() + params_.face_offset_m;
  shape_length_ = shape_->length();
  bake_field();
  {
    std::mt19937_64 rng(params_.seed ^ 0xFACEULL);
    for (const auto& m : make_waves(rng, 6, params_.face_roughness_m / 2.0, 0.8, 4.0).modes) {
      face_modes_.push_back({m.ka, m.kb, m.phase, m.amplitude});
      face_amplitude_ += std::fabs(m.amplitude);
    }
  }
  for (const auto& o : params_.openings) openings_.push_back({o, u_at_angle(o.angle_deg)});
  place_clutter();
}

double TunnelScene::u_at_angle(double angle_deg) const noexcept {
  // The developed length on the shape whose point has this angle.
  double best = 1e9, best_u = 0.0;
  for (int i = 0; i < 4000; ++i) {
    const double u = shape_length_ * i / 4000.0;
    const double diff = std::fabs(profile_angle_deg(shape_->at(u).first) - angle_deg);
    if (diff < best) {
      best = diff;
      best_u = u;
    }
  }
  return best_u;
}

// The lining's thickness on the field's grid: a smooth field of cosine modes (whole periods around the
// profile) scaled into [thickness_m[0], thickness_m[1]], then the thin patches with a 2 cm ramp.
void TunnelScene::bake_lining(std::vector<double>& acc) const {
  const auto& ln = *params_.lining;
  std::mt19937_64 rng(params_.seed ^ 0x5407C4E7EULL);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  struct Mode {
    double ks, ku, phase, amplitude;
  };
  std::vector<Mode> modes;
  double bound = 0.0;
  for (int i = 0; i < 8; ++i) {
    const double lambda = ln.wavelength_m * std::pow(2.0, 2.0 * uni(rng) - 1.0);
    const double dir = uni(rng) * kPi;
    const double k = 2 * kPi / lambda;
    const double m = std::round(k * std::sin(dir) * shape_length_ / (2 * kPi));
    modes.push_back({k * std::cos(dir), 2 * kPi * m / shape_length_, uni(rng) * 2 * kPi, lambda});
    bound += lambda;
  }
  const double lo = ln.thickness_m[0], hi = ln.thickness_m[1];
  const auto nu = static_cast<std::size_t>(field_nu_);
  acc.assign(static_cast<std::size_t>(field_ns_) * nu, 0.0);
  parallel_for(0, static_cast<std::size_t>(field_ns_), [&](std::size_t i) {
    const double s = field_s0_ + static_cast<double>(i) * field_ds_;
    for (std::size_t j = 0; j < nu; ++j) {
      const double u = static_cast<double>(j) * field_du_;
      double w = 0.0;
      for (const auto& mo : modes) w += mo.amplitude * std::cos(mo.ks * s + mo.ku * u + mo.phase);
      acc[i * nu + j] = lo + (hi - lo) * (0.5 + 0.5 * w / bound);
    }
  });
  constexpr double kEdge = 0.02;
  for (const auto& patch : ln.thin_patches) {
    const double uc = u_at_angle(patch.angle_deg);
    const int i0 = std::max(0, static_cast<int>(std::floor((patch.chainage_m - 0.5 * patch.length_m - field_s0_) / field_ds_)));
    const int i1 = std::min(field_ns_ - 1, static_cast<int>(std::ceil((patch.chainage_m + 0.5 * patch.length_m - field_s0_) / field_ds_)));
    const int j0 = static_cast<int>(std::floor((uc - 0.5 * patch.width_m) / field_du_));
    const int j1 = static_cast<int>(std::ceil((uc + 0.5 * patch.width_m) / field_du_));
    for (int i = i0; i <= i1; ++i) {
      const double ds = field_s0_ + i * field_ds_ - patch.chainage_m;
      for (int j = j0; j <= j1; ++j) {
        const double du = j * field_du_ - uc;
        const double inside = std::min(0.5 * patch.length_m - std::fabs(ds), 0.5 * patch.width_m - std::fabs(du));
        if (inside <= 0.0) continue;
        const int jw = ((j % field_nu_) + field_nu_) % field_nu_;
        double& t = acc[static_cast<std::size_t>(i) * nu + static_cast<std::size_t>(jw)];
        t += (std::min(t, patch.thickness_m) - t) * std::min(1.0, inside / kEdge);
      }
    }
  }
}

void TunnelScene::bake_field() {
  const auto& ex = params_.excavation;
  std::mt19937_64 rng(params_.seed * 0x9E3779B97F4A7C15ULL + 17);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  const double s0 = s_min_ - 1.0;
  const double s1 = s_face_ + 1.0;
  const double area = (s1 - s0) * shape_length_;
  const double cell = std::max(0.02, std::sqrt(area / 8.0e6));
  field_s0_ = s0;
  field_ns_ = static_cast<int>(std::ceil((s1 - s0) / cell)) + 1;
  field_nu_ = std::max(8, static_cast<int>(std::ceil(shape_length_ / cell)));
  field_ds_ = (s1 - s0) / (field_ns_ - 1);
  field_du_ = shape_length_ / field_nu_;
  const auto ns = static_cast<std::size_t>(field_ns_);
  const auto nu = static_cast<std::size_t>(field_nu_);
  std::vector<double> acc(ns * nu, ex.mean_m);

  // Smooth part: cosine modes in (s, u); u-wavenumbers are whole periods of the closed profile.
  struct Mode {
    double ks, ku, phase, amplitude;
  };
  std::vector<Mode> modes;
  double sum2 = 0.0;
  for (int i = 0; i < 24; ++i) {
    const double lambda = ex.smooth_wavelength_m * std::pow(2.0, 2.0 * uni(rng) - 1.0);
    const double dir = uni(rng) * kPi;
    const double k = 2 * kPi / lambda;
    const double m = std::round(k * std::sin(dir) * shape_length_ / (2 * kPi));
    modes.push_back({k * std::cos(dir), 2 * kPi * m / shape_length_, uni(rng) * 2 * kPi, lambda});
    sum2 += lambda * lambda / 2.0;
  }
  const double c = sum2 > 0 ? ex.smooth_rms_m / std::sqrt(sum2) : 0.0;
  std::vector<double> cs(ns), ss(ns), cu(nu), su(nu);
  for (const auto& mo : modes) {
    const double a = mo.amplitude * c;
    for (std::size_t i = 0; i < ns; ++i) {
      const double s = s0 + static_cast<double>(i) * field_ds_;
      cs[i] = std::cos(mo.ks * s + mo.phase);
      ss[i] = std::sin(mo.ks * s + mo.phase);
    }
    for (std::size_t j = 0; j < nu; ++j) {
      const double u = static_cast<double>(j) * field_du_;
      cu[j] = std::cos(mo.ku * u);
      su[j] = std::sin(mo.ku * u);
    }
    parallel_for(0, ns, [&](std::size_t i) {
      double* row = acc.data() + i * nu;
      for (std::size_t j = 0; j < nu; ++j) row[j] += a * (cs[i] * cu[j] - ss[i] * su[j]);
    });
  }

  // Blocky part: rotated rectangles of constant depth with a short ramp at their edges.
  const int blocks = static_cast<int>(std::lround(ex.blocks_per_100m2 * area / 100.0));
  for (int b = 0; b < blocks; ++b) {
    const double sc = s0 + uni(rng) * (s1 - s0);
    const double uc = uni(rng) * shape_length_;
    const double la = ex.block_size_m[0] + uni(rng) * (ex.block_size_m[1] - ex.block_size_m[0]);
    const double lb = ex.block_size_m[0] + uni(rng) * (ex.block_size_m[1] - ex.block_size_m[0]);
    const double rot = uni(rng) * kPi;
    double depth = ex.block_depth_m[0] + uni(rng) * (ex.block_depth_m[1] - ex.block_depth_m[0]);
    if (uni(rng) < 1.0 / 3.0) depth = -depth;  // under-break: rock left standing
    const double cr = std::cos(rot), sr = std::sin(rot);
    const double reach = 0.5 * std::hypot(la, lb) + ex.block_edge_m;
    const int i0 = std::max(0, static_cast<int>(std::floor((sc - reach - s0) / field_ds_)));
    const int i1 = std::min(field_ns_ - 1, static_cast<int>(std::ceil((sc + reach - s0) / field_ds_)));
    const int j0 = static_cast<int>(std::floor((uc - reach) / field_du_));
    const int j1 = static_cast<int>(std::ceil((uc + reach) / field_du_));
    for (int i = i0; i <= i1; ++i) {
      const double ds = s0 + i * field_ds_ - sc;
      for (int j = j0; j <= j1; ++j) {
        const double du = j * field_du_ - uc;
        const double ls = cr * ds + sr * du;
        const double lu = -sr * ds + cr * du;
        const double inside = std::min(0.5 * la - std::fabs(ls), 0.5 * lb - std::fabs(lu));
        if (inside <= 0.0) continue;
        const int jw = ((j % field_nu_) + field_nu_) % field_nu_;
        acc[static_cast<std::size_t>(i) * nu + static_cast<std::size_t>(jw)] += depth * std::min(1.0, inside / ex.block_edge_m);
      }
    }
  }

  field_.resize(ns * nu);
  std::vector<double> lining;
  if (params_.lining) {
    bake_lining(lining);
    thickness_.assign(lining.begin(), lining.end());
  }
  double bound = 0.0;
  for (std::size_t k = 0; k < acc.size(); ++k) {
    // The lined wall: the excavated wall moved inwards by the lining's thickness.
    const double v = ex.max_abs_m * std::tanh(acc[k] / ex.max_abs_m) - (lining.empty() ? 0.0 : lining[k]);
    field_[k] = static_cast<float>(v);
    bound = std::max(bound, std::fabs(v));
  }
  field_bound_ = bound;
  // Slope bounds of the baked field (per metre) for the marching step: global and per 1 m tile.
  tiles_s_ = static_cast<int>(std::ceil((s1 - s0) / 1.0)) + 1;
  tiles_u_ = std::max(1, static_cast<int>(std::ceil(shape_length_ / 1.0)));
  std::vector<float> tiles(static_cast<std::size_t>(tiles_s_) * static_cast<std::size_t>(tiles_u_), 0.0f);
  auto tile_of = [&](std::size_t i, std::size_t j) {
    const int ts = std::min(tiles_s_ - 1, static_cast<int>(static_cast<double>(i) * field_ds_));
    const int tu = std::min(tiles_u_ - 1, static_cast<int>(static_cast<double>(j) * field_du_ * tiles_u_ / shape_length_));
    return static_cast<std::size_t>(ts) * static_cast<std::size_t>(tiles_u_) + static_cast<std::size_t>(tu);
  };
  double slope = 0.0;
  for (std::size_t i = 0; i + 1 < ns; ++i) {
    for (std::size_t j = 0; j < nu; ++j) {
      const double f = static_cast<double>(field_[i * nu + j]);
      const double g = std::max(std::fabs(static_cast<double>(field_[(i + 1) * nu + j]) - f) / field_ds_,
                                std::fabs(static_cast<double>(field_[i * nu + (j + 1) % nu]) - f) / field_du_);
      slope = std::max(slope, g);
      auto& t = tiles[tile_of(i, j)];
      t = std::max(t, static_cast<float>(g));
    }
  }
  tile_slope_.assign(tiles.size(), 0.0f);
  for (int a = 0; a < tiles_s_; ++a) {
    for (int b = 0; b < tiles_u_; ++b) {
      float m = 0.0f;
      for (int da = -1; da <= 1; ++da) {
        const int aa = a + da;
        if (aa < 0 || aa >= tiles_s_) continue;
        for (int db = -1; db <= 1; ++db) {
          const int bb = ((b + db) % tiles_u_ + tiles_u_) % tiles_u_;
          m = std::max(m, tiles[static_cast<std::size_t>(aa) * static_cast<std::size_t>(tiles_u_) + static_cast<std::size_t>(bb)]);
        }
      }
      tile_slope_[static_cast<std::size_t>(a) * static_cast<std::size_t>(tiles_u_) + static_cast<std::size_t>(b)] = m;
    }
  }
  const double reach = std::max({std::fabs(shape_->min_x()), std::fabs(shape_->max_x()), std::fabs(shape_->min_y()),
                                 std::fabs(shape_->max_y())});
  axis_lipschitz_ = params_.design.axis.lipschitz(reach + 1.0);
  lipschitz_ = 1.1 * (1.0 + slope) * axis_lipschitz_;

  // Floor roughness on an (s, x) grid.
  if (has_floor_) {
    std::mt19937_64 frng(params_.seed ^ 0xF1008ULL);
    const Waves w = make_waves(frng, 10, params_.floor_roughness_m / 2.0, 0.3, 4.0);
    for (const auto& m : w.modes) floor_amplitude_ += std::fabs(m.amplitude);
    floor_x0_ = shape_->min_x() - 0.5;
    floor_dx_ = 0.05;
    floor_nx_ = static_cast<int>(std::ceil((shape_->max_x() + 0.5 - floor_x0_) / floor_dx_)) + 1;
    floor_ns_ = static_cast<int>(std::ceil((s1 - s0) / floor_dx_)) + 1;
    floor_.resize(static_cast<std::size_t>(floor_ns_) * static_cast<std::size_t>(floor_nx_));
    for (int i = 0; i < floor_ns_; ++i) {
      for (int j = 0; j < floor_nx_; ++j) {
        floor_[static_cast<std::size_t>(i) * static_cast<std::size_t>(floor_nx_) + static_cast<std::size_t>(j)] =
            static_cast<float>(w(s0 + i * floor_dx_, floor_x0_ + j * floor_dx_));
      }
    }
  }
  log::get("sim.laser_scanner")
      ->debug("tunnel scene: field {}x{} cells of {:.3f} m, |deviation| <= {:.3f} m, {} blocks, step Lipschitz {:.2f}", field_ns_,
              field_nu_, field_ds_, field_bound_, blocks, lipschitz_);
}

// Bilinear interpolation on a baked (s, u) grid of the field's layout, u periodic.
double TunnelScene::grid_at(const std::vector<float>& grid, double s, double u) const noexcept {
  double fi = (s - field_s0_) / field_ds_;
  fi = std::clamp(fi, 0.0, static_cast<double>(field_ns_ - 1) - 1e-9);
  double fj = u / field_du_;
  fj -= field_nu_ * std::floor(fj / field_nu_);
  const int i = static_cast<int>(fi);
  const int j = std::min(static_cast<int>(fj), field_nu_ - 1);
  const double a = fi - i, b = fj - j;
  const auto nu = static_cast<std::size_t>(field_nu_);
  const std::size_t r0 = static_cast<std::size_t>(i) * nu, r1 = r0 + nu;
  const std::size_t j0 = static_cast<std::size_t>(j), j1 = static_cast<std::size_t>((j + 1) % field_nu_);
  const auto f = [&](std::size_t k) { return static_cast<double>(grid[k]); };
  return (1 - a) * ((1 - b) * f(r0 + j0) + b * f(r0 + j1)) + a * ((1 - b) * f(r1 + j0) + b * f(r1 + j1));
}

double TunnelScene::excavation(double s, double u) const noexcept { return grid_at(field_, s, u); }

double TunnelScene::lining_thickness(double s, double u) const noexcept {
  return thickness_.empty() ? 0.0 : grid_at(thickness_, s, u);
}

double TunnelScene::floor_height(double s, double x) const noexcept {
  if (floor_.empty()) return floor_y_;
  const double fi = std::clamp((s - field_s0_) / floor_dx_, 0.0, floor_ns_ - 1.001);
  const double fj = std::clamp((x - floor_x0_) / floor_dx_, 0.0, floor_nx_ - 1.001);
  const int i = static_cast<int>(fi), j = static_cast<int>(fj);
  const double a = fi - i, b = fj - j;
  const auto nx = static_cast<std::size_t>(floor_nx_);
  const std::size_t r0 = static_cast<std::size_t>(i) * nx + static_cast<std::size_t>(j), r1 = r0 + nx;
  const auto f = [&](std::size_t k) { return static_cast<double>(floor_[k]); };
  return floor_y_ + (1 - a) * ((1 - b) * f(r0) + b * f(r0 + 1)) + a * ((1 - b) * f(r1) + b * f(r1 + 1));
}

double TunnelScene::opening_function(double s, double u, double sdf, double length) const noexcept {
  double best = std::numeric_limits<double>::max();
  for (const auto& o : openings_) {
    double du = u - o.u_center;
    du -= length * std::round(du / length);
    const double f = std::max({std::fabs(s - o.p.chainage_m) - 0.5 * o.p.width_m, std::fabs(du) - 0.5 * o.p.height_m,
                               sdf - o.p.depth_m, -sdf - 1.0});
    best = std::min(best, f);
  }
  return best;
}

double TunnelScene::cavity_function(const Eigen::Vector3d& p, std::int32_t* label, double* lipschitz) const noexcept {
  const auto loc = params_.design.axis.local(p);
  const ProfileHit hit = shape_->nearest({loc.x, loc.y});
  if (lipschitz) {
    // The other terms (floor, face, openings) have slopes under 1.5.
    const int ts = std::clamp(static_cast<int>(std::floor(loc.s - field_s0_)), 0, tiles_s_ - 1);
    double uu = hit.u - shape_length_ * std::floor(hit.u / shape_length_);
    const int tu = std::clamp(static_cast<int>(uu * tiles_u_ / shape_length_), 0, tiles_u_ - 1);
    const double g = static_cast<double>(tile_slope_[static_cast<std::size_t>(ts) * static_cast<std::size_t>(tiles_u_) + static_cast<std::size_t>(tu)]);
    *lipschitz = 1.1 * std::max(1.5, 1.0 + g) * axis_lipschitz_;
  }
  double f = hit.distance - excavation(loc.s, hit.u);
  std::int32_t lab = kWall;
  if (has_floor_) {
    const double g = floor_height(loc.s, loc.x) - loc.y;
    if (g > f) {
      f = g;
      lab = kFloor;
    }
  }
  if (loc.s > s_face_ - face_amplitude_ - 0.5) {
    double rough = 0.0;
    for (const auto& m : face_modes_) rough += m[3] * std::cos(m[0] * loc.x + m[1] * loc.y + m[2]);
    const double g = loc.s - (s_face_ + rough);
    if (g > f) {
      f = g;
      lab = kFace;
    }
  }
  if (!openings_.empty() && f > -0.5) {
    const double g = opening_function(loc.s, hit.u, hit.distance, shape_length_);
    if (g < f) {
      f = g;
      lab = kOpening;
    }
  }
  if (label) *label = lab;
  return f;
}

double TunnelScene::wall_offset(const Eigen::Vector3d& p) const noexcept {
  const auto loc = params_.design.axis.local(p);
  const ProfileHit hit = shape_->nearest({loc.x, loc.y});
  return hit.distance - excavation(loc.s, hit.u);
}

Eigen::Vector3d TunnelScene::station_at(double s, double height_m) const noexcept {
  return params_.design.axis.point(s, 0.0, floor_y_ + height_m);
}

std::optional<RayHit> TunnelScene::cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                                        double max_range_m) const {
  // 1. Clutter objects (analytic).
  double t_obj = max_range_m;
  const SceneObject* obj = nullptr;
  Eigen::Vector3d obj_normal = -direction;
  for (const auto& o : objects_) {
    const Eigen::Vector3d w = origin - o.bound_center;
    const double b = w.dot(direction);
    const double c = w.squaredNorm() - o.bound_radius * o.bound_radius;
    if (c > 0.0 && (b > 0.0 || b * b - c < 0.0)) continue;
    for (const auto& part : o.parts) {
      double t = 0;
      Eigen::Vector3d n;
      if (part.intersect(origin, direction, t_obj, t, n)) {
        t_obj = t;
        obj = &o;
        obj_normal = n;
      }
    }
  }

  // 2. The cavity boundary, marching up to the object (or the range).
  const auto& axis = params_.design.axis;
  const double axis_l = axis.lipschitz(5.0);
  std::int32_t label = kWall;
  double f_prev = cavity_function(origin, &label);
  if (f_prev >= 0.0) return std::nullopt;  // the station is in rock
  double t_prev = 0.0;
  double t = 0.0;
  bool near = false;
  bool found = false;
  const double margin = 0.05;
  const double floor_top = floor_y_ + floor_amplitude_;
  const double face_front = s_face_ - face_amplitude_;
  while (t < t_obj) {
    const Eigen::Vector3d p = origin + t * direction;
    double step = 0.0;
    const auto loc = axis.local(p);
    if (loc.s < s_min_ - 0.5 && direction.dot(axis.frame(loc.s).t) < 0.0) break;  // left through the open end
    if (!near) {
      const double wall = shape_->distance_lower_bound({loc.x, loc.y}) - field_bound_;
      const double fl = has_floor_ ? loc.y - floor_top : std::numeric_limits<double>::max();
      const double fa = face_front - loc.s;
      const double clearance = std::min({wall, fl, fa});
      if (clearance > margin) step = clearance / axis_l;
      else near = true;
    }
    if (near) {
      double lip = lipschitz_;
      const double f = cavity_function(p, &label, &lip);
      if (f >= 0.0) {
        found = true;
        break;
      }
      t_prev = t;
      f_prev = f;
      step = std::clamp(-f / lip, 0.002 + 0.0005 * t, 0.9);
    }
    t += step;
  }
  RayHit hit;
  if (found) {
    double lo = t_prev, hi = t;
    for (int i = 0; i < 40 && hi - lo > 1e-7; ++i) {
      const double mid = 0.5 * (lo + hi);
      if (cavity_function(origin + mid * direction, nullptr) >= 0.0) hi = mid;
      else lo = mid;
    }
    const Eigen::Vector3d p = origin + hi * direction;
    (void)cavity_function(p, &label);  // the term that is active where the boundary was crossed
    hit.range_m = hi;
    const double h = 0.003;
    Eigen::Vector3d g;
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d e = Eigen::Vector3d::Zero();
      e[k] = h;
      g[k] = cavity_function(p + e, nullptr) - cavity_function(p - e, nullptr);
    }
    // The cavity function grows into the rock: the surface normal (towards the scanner) is -grad.
    hit.normal = g.norm() > 1e-12 ? Eigen::Vector3d(-g.normalized()) : Eigen::Vector3d(-direction);
    const DesignPoint dp = params_.design.locate(p);
    if (label == kWall && !dp.measurable()) label = kOutside;
    hit.label = label;
    hit.truth = dp.measurable() ? static_cast<float>(dp.deviation) : std::numeric_limits<float>::quiet_NaN();
    if (!thickness_.empty() && (label == kWall || label == kOutside)) {
      const auto lloc = params_.design.axis.local(p);
      hit.thickness = static_cast<float>(lining_thickness(lloc.s, shape_->nearest({lloc.x, lloc.y}).u));
    }
    const double shade = 0.85 + 0.3 * hash_uniform(static_cast<std::uint64_t>(std::floor(p.x() * 20)) * 73856093ULL ^
                                                   static_cast<std::uint64_t>(std::floor(p.y() * 20)) * 19349663ULL ^
                                                   static_cast<std::uint64_t>(std::floor(p.z() * 20)) * 83492791ULL);
    auto tint = [&](int r, int g2, int b) {
      return Rgb{static_cast<std::uint8_t>(std::clamp(r * shade, 0.0, 255.0)), static_cast<std::uint8_t>(std::clamp(g2 * shade, 0.0, 255.0)),
                 static_cast<std::uint8_t>(std::clamp(b * shade, 0.0, 255.0))};
    };
    switch (label) {
      case kFloor: hit.color = tint(90, 80, 70); hit.reflectance = 0.25f; break;
      case kFace: hit.color = tint(125, 115, 100); hit.reflectance = 0.45f; break;
      default: hit.color = tint(140, 130, 118); hit.reflectance = 0.40f; break;
    }
  } else if (obj != nullptr) {
    hit.range_m = t_obj;
    hit.normal = obj_normal;
    hit.label = obj->label;
    hit.color = obj->color;
    hit.reflectance = obj->reflectance;
    const DesignPoint dp = params_.design.locate(origin + t_obj * direction);
    hit.truth = dp.measurable() ? static_cast<float>(dp.deviation) : std::numeric_limits<float>::quiet_NaN();
  } else {
    return std::nullopt;
  }
  // 3. Stray returns: dust or mixed pixels in front of the surface.
  if (params_.clutter.stray_fraction > 0.0) {
    const std::uint64_t key = hash64(std::bit_cast<std::uint64_t>(direction.x()) ^ hash64(std::bit_cast<std::uint64_t>(direction.y())) ^
                                     hash64(std::bit_cast<std::uint64_t>(direction.z()) ^ std::bit_cast<std::uint64_t>(origin.x() + origin.y())));
    if (hash_uniform(key) < params_.clutter.stray_fraction) {
      hit.range_m *= 0.05 + 0.9 * hash_uniform(key ^ 0x5555ULL);
      hit.normal = -direction;
      hit.label = kStray;
      hit.color = Rgb{150, 150, 150};
      hit.reflectance = 0.12f;
      hit.thickness = std::numeric_limits<float>::quiet_NaN();
      const DesignPoint dp = params_.design.locate(origin + hit.range_m * direction);
      hit.truth = dp.measurable() ? static_cast<float>(dp.deviation) : std::numeric_limits<float>::quiet_NaN();
    }
  }
  return hit;
}

std::vector<std::string> TunnelScene::label_names() const {
  return {"wall", "floor", "scaffolding", "person", "vehicle", "stray", "face", "outside", "opening"};
}

void TunnelScene::place_clutter() {
  const auto& design = params_.design;
  const auto& axis = design.axis;
  std::mt19937_64 rng(params_.seed ^ 0xC1177E2ULL);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  const double clearance = 1.5 * design.allowable_error_m + 0.4;
  const double length = design.length();
  const double base = has_floor_ ? floor_y_ : shape_->min_y() + 0.3;

  // Clear of the wall: every corner of the local box (s, x, y) keeps `clearance` (plus the largest
  // over/under-break) inside the excavated shape. Objects stand on the floor (an open bottom is not part
  // of the design); on a closed invert their feet are allowed to touch it.
  auto clear = [&](double x0, double x1, double y0, double y1) {
    const double margin = clearance + field_bound_;
    const double bottom = has_floor_ ? y0 : y0 + margin + 0.01;
    for (double x : {x0, x1, 0.5 * (x0 + x1)}) {
      for (double y : {bottom, y1}) {
        if (shape_->nearest({x, y}).distance > -margin) return false;
      }
    }
    return true;
  };
  auto frame_axes = [&](double s) {
    const auto f = axis.frame(s);
    Eigen::Matrix3d a;
    a.col(0) = f.t;
    a.col(1) = f.l;
    a.col(2) = f.v;
    return a;
  };
  auto finish = [](SceneObject& o) {
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300), hi = -lo;
    for (const auto& p : o.parts) {
      std::vector<Eigen::Vector3d> corners;
      if (p.kind == Primitive::Kind::box) {
        for (int k = 0; k < 8; ++k) {
          const Eigen::Vector3d sgn((k & 1) ? 1 : -1, (k & 2) ? 1 : -1, (k & 4) ? 1 : -1);
          corners.push_back(p.center + p.axes * sgn.cwiseProduct(p.half));
        }
      } else if (p.kind == Primitive::Kind::cylinder) {
        for (double h : {0.0, p.length}) {
          corners.push_back(p.center + h * p.axis + Eigen::Vector3d::Constant(p.radius));
          corners.push_back(p.center + h * p.axis - Eigen::Vector3d::Constant(p.radius));
        }
      } else {
        corners.push_back(p.center + Eigen::Vector3d::Constant(p.radius));
        corners.push_back(p.center - Eigen::Vector3d::Constant(p.radius));
      }
      for (const auto& c : corners) {
        lo = lo.cwiseMin(c);
        hi = hi.cwiseMax(c);
      }
    }
    o.bound_center = 0.5 * (lo + hi);
    o.bound_radius = 0.5 * (hi - lo).norm() + 1e-6;
  };
  auto box = [](const Eigen::Vector3d& c, const Eigen::Matrix3d& a, const Eigen::Vector3d& half) {
    Primitive p;
    p.kind = Primitive::Kind::box;
    p.center = c;
    p.axes = a;
    p.half = half;
    return p;
  };
  auto tube = [](const Eigen::Vector3d& from, const Eigen::Vector3d& to, double r) {
    Primitive p;
    p.kind = Primitive::Kind::cylinder;
    p.center = from;
    p.axis = (to - from).normalized();
    p.length = (to - from).norm();
    p.radius = r;
    return p;
  };
  // Chainage slots spread over the design, shuffled, so objects do not overlap.
  const int total = params_.clutter.scaffolding + params_.clutter.people + params_.clutter.vehicles;
  std::vector<double> slots;
  for (int i = 0; i < total; ++i) slots.push_back(length * (0.08 + 0.84 * (i + 0.5) / std::max(1, total)));
  std::shuffle(slots.begin(), slots.end(), rng);
  std::size_t next = 0;
  auto lateral_range = [&](double half_width, double top) {
    // Widest |x| at which a box of this half width and height stays clear.
    double limit = 0.0;
    for (double x = 0.0; x < 20.0; x += 0.05) {
      if (!clear(x - half_width, x + half_width, base, top) || !clear(-x - half_width, -x + half_width, base, top)) break;
      limit = x;
    }
    return limit;
  };

  for (int k = 0; k < params_.clutter.scaffolding && next < slots.size(); ++k) {
    const double s = slots[next++];
    const double w = 1.4, len = 2.5;
    double h = 3.0;
    while (h > 1.0 && lateral_range(0.5 * w, base + h) <= 0.0 && !clear(-0.5 * w, 0.5 * w, base, base + h)) h -= 0.25;
    if (!clear(-0.5 * w, 0.5 * w, base, base + h)) continue;
    const double xr = lateral_range(0.5 * w, base + h);
    const double xc = (2 * uni(rng) - 1) * xr;
    SceneObject o;
    o.kind = "scaffolding";
    o.label = kScaffolding;
    o.color = Rgb{230, 120, 30};
    o.reflectance = 0.6f;
    o.chainage_m = s;
    const auto a = frame_axes(s);
    const double r = 0.024;
    auto at = [&](double ds, double dx, double dy) { return axis.point(s + ds, xc + dx, base + dy); };
    for (double ds : {-0.5 * len, 0.5 * len}) {
      for (double dx : {-0.5 * w, 0.5 * w}) o.parts.push_back(tube(at(ds, dx, 0.0), at(ds, dx, h), r));
    }
    for (double dy = 1.0; dy <= h + 1e-9; dy += 1.0) {
      for (double dx : {-0.5 * w, 0.5 * w}) o.parts.push_back(tube(at(-0.5 * len, dx, dy), at(0.5 * len, dx, dy), r));
      for (double ds : {-0.5 * len, 0.5 * len}) o.parts.push_back(tube(at(ds, -0.5 * w, dy), at(ds, 0.5 * w, dy), r));
    }
    o.parts.push_back(box(at(0.0, 0.0, h - 0.02), a, Eigen::Vector3d(0.5 * len, 0.5 * w, 0.02)));
    o.parts.push_back(box(at(0.0, 0.0, std::floor(h / 2) - 0.02), a, Eigen::Vector3d(0.5 * len, 0.5 * w, 0.02)));
    finish(o);
    objects_.push_back(std::move(o));
  }
  for (int k = 0; k < params_.clutter.people && next < slots.size(); ++k) {
    const double s = slots[next++] + (uni(rng) - 0.5);
    const double xr = lateral_range(0.25, base + 1.8);
    if (xr <= 0.0 && !clear(-0.25, 0.25, base, base + 1.8)) continue;
    const double xc = (2 * uni(rng) - 1) * xr;
    SceneObject o;
    o.kind = "person";
    o.label = kPerson;
    o.color = Rgb{250, 200, 30};
    o.reflectance = 0.8f;
    o.chainage_m = s;
    const Eigen::Vector3d foot = axis.point(s, xc, base + 0.02);
    const Eigen::Vector3d v = axis.frame(s).v;
    o.parts.push_back(tube(foot, foot + 1.48 * v, 0.18));
    Primitive head;
    head.kind = Primitive::Kind::sphere;
    head.center = foot + 1.64 * v;
    head.radius = 0.11;
    o.parts.push_back(head);
    finish(o);
    objects_.push_back(std::move(o));
  }
  for (int k = 0; k < params_.clutter.vehicles && next < slots.size(); ++k) {
    const double s = slots[next++];
    const double w = 2.3, len = 6.0;
    double h = 2.8;
    while (h > 1.5 && !clear(-0.5 * w, 0.5 * w, base, base + h)) h -= 0.1;
    if (!clear(-0.5 * w, 0.5 * w, base, base + h)) continue;
    const double xr = lateral_range(0.5 * w, base + h);
    const double xc = (2 * uni(rng) - 1) * xr;
    SceneObject o;
    o.kind = "vehicle";
    o.label = kVehicle;
    o.color = Rgb{240, 200, 20};
    o.reflectance = 0.5f;
    o.chainage_m = s;
    const auto a = frame_axes(s);
    auto at = [&](double ds, double dx, double dy) { return axis.point(s + ds, xc + dx, base + dy); };
    const double wheel = 0.5;
    o.parts.push_back(box(at(0.0, 0.0, wheel + 0.5 * (h - wheel) * 0.6), a, Eigen::Vector3d(0.5 * len, 0.5 * w, 0.3 * (h - wheel))));
    o.parts.push_back(box(at(0.3 * len, 0.0, wheel + 0.6 * (h - wheel) + 0.2 * (h - wheel)), a,
                          Eigen::Vector3d(0.18 * len, 0.45 * w, 0.2 * (h - wheel))));
    for (double ds : {-0.35 * len, 0.35 * len}) {
      o.parts.push_back(tube(at(ds, -0.5 * w, wheel), at(ds, -0.5 * w + 0.4, wheel), wheel));
      o.parts.push_back(tube(at(ds, 0.5 * w - 0.4, wheel), at(ds, 0.5 * w, wheel), wheel));
    }
    finish(o);
    objects_.push_back(std::move(o));
  }
}

Result<std::vector<std::filesystem::path>> TunnelScene::export_truth(const std::filesystem::path& dir) const {
  std::vector<std::filesystem::path> files;
  const auto design_file = dir / "design.yaml";
  LITHOSCAN_TRY(write_file_atomic(design_file, "# The design the simulated tunnel was excavated from (lithoscan scan).\n" +
                                                   params_.design.to_yaml()));
  files.push_back(design_file);
  nlohmann::json j;
  j["format"] = "lithoscan-tunnel-scene";
  j["version"] = 1;
  j["unit"] = "m";
  j["seed"] = params_.seed;
  j["labels"] = label_names();
  j["clutter_labels"] = {"floor", "scaffolding", "person", "vehicle", "stray", "face"};
  const auto& ex = params_.excavation;
  j["excavation"] = {{"smooth_rms_m", ex.smooth_rms_m},       {"smooth_wavelength_m", ex.smooth_wavelength_m},
                     {"blocks_per_100m2", ex.blocks_per_100m2}, {"block_size_m", ex.block_size_m},
                     {"block_depth_m", ex.block_depth_m},     {"block_edge_m", ex.block_edge_m},
                     {"max_abs_m", ex.max_abs_m},             {"mean_m", ex.mean_m},
                     {"max_abs_realised_m", field_bound_}};
  j["face_chainage_m"] = s_face_;
  j["start_chainage_m"] = s_min_;
  j["floor_y_m"] = has_floor_ ? nlohmann::json(floor_y_) : nlohmann::json(nullptr);
  nlohmann::json objs = nlohmann::json::array();
  for (const auto& o : objects_) {
    objs.push_back({{"kind", o.kind},
                    {"label", o.label},
                    {"chainage_m", o.chainage_m},
                    {"center", {o.bound_center.x(), o.bound_center.y(), o.bound_center.z()}},
                    {"radius_m", o.bound_radius},
                    {"parts", o.parts.size()}});
  }
  j["objects"] = objs;
  nlohmann::json ops = nlohmann::json::array();
  for (const auto& o : openings_) {
    ops.push_back({{"chainage_m", o.p.chainage_m}, {"angle_deg", o.p.angle_deg}, {"width_m", o.p.width_m},
                   {"height_m", o.p.height_m}, {"depth_m", o.p.depth_m}});
  }
  j["openings"] = ops;
  if (const auto& ln = params_.lining) {
    nlohmann::json patches = nlohmann::json::array();
    double area = 0.0;
    for (const auto& pt : ln->thin_patches) {
      patches.push_back({{"chainage_m", pt.chainage_m}, {"angle_deg", pt.angle_deg}, {"length_m", pt.length_m},
                         {"width_m", pt.width_m}, {"thickness_m", pt.thickness_m}, {"area_m2", pt.length_m * pt.width_m}});
      area += pt.length_m * pt.width_m;
    }
    j["lining"] = {{"thickness_m", ln->thickness_m}, {"wavelength_m", ln->wavelength_m}, {"thin_patches", patches},
                   {"thin_patch_area_m2", area},
                   {"note", "thickness along the design normal: the excavated wall minus the lined wall; truth.ply's thickness per point"}};
  }
  const auto scene_file = dir / "scene.json";
  LITHOSCAN_TRY(write_file_atomic(scene_file, j.dump(2) + "\n"));
  files.push_back(scene_file);
  return files;
}

Result<std::unique_ptr<ScanScene>> make_tunnel_scene(const ConfigNode& node, std::uint64_t seed) {
  auto params = parse_tunnel_scene(node, seed);
  if (!params) return fail(params.error());
  return std::unique_ptr<ScanScene>(std::make_unique<TunnelScene>(std::move(*params)));
}

}  // namespace lithoscan::sim
