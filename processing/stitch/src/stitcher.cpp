// SPDX-License-Identifier: GPL-3.0-or-later
// The incremental Stitcher: links to the neighbours as tiles arrive, the global least-squares fit with
// rejection of bad links, and the fusion by linear blending, one output slice at a time.
#include <Eigen/Dense>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fmt/format.h>

#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/stitch.hpp"

namespace lithoscan::processing::stitch {
namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

std::array<double, 3> dims_of(const ImageStack& s) {
  return {static_cast<double>(s.width()), static_cast<double>(s.height()), static_cast<double>(s.depth())};
}

// The weight of linear blending: rises linearly from a tile's border over `ramp` voxels, 1 inside.
double ramp(std::size_t i, std::size_t n, double width) {
  const double d = static_cast<double>(std::min(i, n - 1 - i)) + 1.0;
  return width <= 1.0 ? 1.0 : std::min(1.0, d / width);
}

double norm3(const Vec3& v) { return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

}  // namespace

struct Stitcher::State {
  StitchOptions options;
  std::vector<Tile> tiles;
  std::vector<Link> links;
  double register_seconds = 0;
};

Stitcher::Stitcher(StitchOptions options) : s_(std::make_unique<State>()) { s_->options = options; }
Stitcher::~Stitcher() = default;
std::size_t Stitcher::size() const noexcept { return s_->tiles.size(); }
const std::vector<Link>& Stitcher::links() const noexcept { return s_->links; }
const Tile& Stitcher::tile(std::size_t i) const { return s_->tiles.at(i); }

Result<std::size_t> Stitcher::add_tile(std::string name, ImageStack stack, Vec3 nominal) {
  if (stack.depth() == 0 || stack.width() == 0 || stack.height() == 0) {
    return std::unexpected(Error{Errc::invalid_argument, fmt::format("{}: the tile is empty", name)});
  }
  if (!s_->tiles.empty()) {
    const ImageStack& first = s_->tiles.front().stack;
    const VoxelSize a = first.voxel_size(), b = stack.voxel_size();
    auto differs = [](double p, double q) { return std::abs(p - q) > 1e-6 * std::max(std::abs(p), std::abs(q)); };
    if (differs(a.x_um, b.x_um) || differs(a.y_um, b.y_um) || differs(a.z_um, b.z_um)) {
      return std::unexpected(Error{Errc::invalid_argument,
                                   fmt::format("{}: voxel size {} x {} x {} um differs from {}'s {} x {} x {} um", name, b.x_um,
                                               b.y_um, b.z_um, s_->tiles.front().name, a.x_um, a.y_um, a.z_um)});
    }
    if (first.pixel_type() != stack.pixel_type()) {
      return std::unexpected(Error{Errc::invalid_argument, fmt::format("{}: pixel type {} differs from {}'s {}", name,
                                                                       pixel_type_name(stack.pixel_type()), s_->tiles.front().name,
                                                                       pixel_type_name(first.pixel_type()))});
    }
  }
  const auto started = Clock::now();
  const std::size_t index = s_->tiles.size();
  Tile t;
  t.name = std::move(name);
  t.stack = std::move(stack);
  t.nominal = nominal;
  t.refined = nominal;
  s_->tiles.push_back(std::move(t));
  const Tile& nb = s_->tiles.back();
  const auto db = dims_of(nb.stack);
  // Neighbours: nominal boxes overlapping by at least min_overlap in x and y, over at least a tenth
  // of the smaller tile's xy area (so corner-only contacts of a grid are not registered), and in z.
  std::vector<Link> fresh;
  struct Window {
    std::array<std::size_t, 3> oa, ob, size;
  };
  std::vector<Window> windows;
  for (std::size_t j = 0; j < index; ++j) {
    const Tile& ta = s_->tiles[j];
    const auto da = dims_of(ta.stack);
    Vec3 lo{}, hi{};
    bool ok = true;
    for (std::size_t k = 0; k < 3; ++k) {
      lo[k] = std::max(ta.nominal[k], nb.nominal[k]);
      hi[k] = std::min(ta.nominal[k] + da[k], nb.nominal[k] + db[k]);
      if (hi[k] - lo[k] < (k < 2 ? static_cast<double>(s_->options.min_overlap) : 1.0)) ok = false;
    }
    if (!ok) continue;
    const double area = (hi[0] - lo[0]) * (hi[1] - lo[1]);
    if (area < 0.1 * std::min(da[0] * da[1], db[0] * db[1])) continue;
    Window w;
    for (std::size_t k = 0; k < 3; ++k) {
      const double oa = std::round(lo[k] - ta.nominal[k]), ob = std::round(lo[k] - nb.nominal[k]);
      const double len = std::floor(hi[k] - lo[k]);
      w.oa[k] = static_cast<std::size_t>(std::max(0.0, oa));
      w.ob[k] = static_cast<std::size_t>(std::max(0.0, ob));
      std::size_t n = static_cast<std::size_t>(std::max(1.0, len));
      n = std::min({n, static_cast<std::size_t>(da[k]) - w.oa[k], static_cast<std::size_t>(db[k]) - w.ob[k]});
      w.size[k] = n;
    }
    Link l;
    l.a = j;
    l.b = index;
    for (std::size_t k = 0; k < 3; ++k) l.nominal[k] = nb.nominal[k] - ta.nominal[k];
    fresh.push_back(l);
    windows.push_back(w);
  }
  // The pairs of this tile in parallel (each is one 3D phase correlation).
  parallel_for(0, fresh.size(), [&](std::size_t i) {
    const Window& w = windows[i];
    const Volume va = crop(s_->tiles[fresh[i].a].stack, w.oa, w.size);
    const Volume vb = crop(nb.stack, w.ob, w.size);
    ShiftEstimate e = phase_correlate(va, vb, s_->options.correlation);
    // b(x) = a(x + s) in the windows: p_b - p_a = (oa - ob) + s; relative to the nominal difference.
    for (std::size_t k = 0; k < 3; ++k) {
      const double q = static_cast<double>(w.oa[k]) - static_cast<double>(w.ob[k]);
      e.shift[k] = q + e.shift[k] - fresh[i].nominal[k];
    }
    fresh[i].estimate = e;
  });
  for (auto& l : fresh) s_->links.push_back(std::move(l));
  s_->register_seconds += seconds_since(started);
  return index;
}

StitchResult fit_positions(const std::vector<Vec3>& nominal, std::vector<Link> links, const StitchOptions& o) {
  StitchResult r;
  const auto started = Clock::now();
  const std::size_t n = nominal.size();
  r.refined = nominal;
  for (auto& l : links) {
    l.used = true;
    l.dropped.clear();
    if (!l.estimate.textured) {
      l.used = false;
      l.dropped = fmt::format("no texture in the overlap (correlation {:.3f})", l.estimate.ncc);
    } else if (!(l.estimate.ncc >= o.min_correlation)) {
      l.used = false;
      l.dropped = fmt::format("correlation {:.3f} < {}", l.estimate.ncc, o.min_correlation);
    }
  }
  auto solve = [&] {
    if (n <= 1) return;
    // Unknowns: tiles 1..n-1 (tile 0 is the anchor). Normal equations of
    //   sum_links w (p_b - p_a - d_ab)^2 + lambda sum_i (p_i - nominal_i)^2, per axis.
    const Eigen::Index m = static_cast<Eigen::Index>(n - 1);
    Eigen::MatrixXd A = Eigen::MatrixXd::Identity(m, m) * o.nominal_weight;
    Eigen::MatrixXd rhs(m, 3);
    for (Eigen::Index i = 0; i < m; ++i) {
      for (int k = 0; k < 3; ++k) rhs(i, k) = o.nominal_weight * nominal[static_cast<std::size_t>(i) + 1][static_cast<std::size_t>(k)];
    }
    for (const auto& l : links) {
      if (!l.used) continue;
      const double w = std::clamp(l.estimate.ncc, 0.05, 1.0);
      Vec3 d;
      for (std::size_t k = 0; k < 3; ++k) d[k] = l.nominal[k] + l.estimate.shift[k];
      const Eigen::Index ia = static_cast<Eigen::Index>(l.a) - 1, ib = static_cast<Eigen::Index>(l.b) - 1;
      // p_b - p_a = d: rows for a and b; the anchor's known position moves to the right-hand side.
      if (ia >= 0) A(ia, ia) += w;
      if (ib >= 0) A(ib, ib) += w;
      if (ia >= 0 && ib >= 0) {
        A(ia, ib) -= w;
        A(ib, ia) -= w;
      }
      for (int k = 0; k < 3; ++k) {
        const double dk = d[static_cast<std::size_t>(k)];
        if (ib >= 0) rhs(ib, k) += w * (dk + (ia < 0 ? nominal[0][static_cast<std::size_t>(k)] : 0.0));
        if (ia >= 0) rhs(ia, k) -= w * (dk - (ib < 0 ? nominal[0][static_cast<std::size_t>(k)] : 0.0));
      }
    }
    const Eigen::MatrixXd x = A.ldlt().solve(rhs);
    r.refined[0] = nominal[0];
    for (Eigen::Index i = 0; i < m; ++i) {
      for (int k = 0; k < 3; ++k) r.refined[static_cast<std::size_t>(i) + 1][static_cast<std::size_t>(k)] = x(i, k);
    }
  };
  auto residuals = [&] {
    for (auto& l : links) {
      for (std::size_t k = 0; k < 3; ++k) {
        l.residual[k] = (r.refined[l.b][k] - r.refined[l.a][k]) - (l.nominal[k] + l.estimate.shift[k]);
      }
    }
  };
  // Iterative rejection: refit without the worst link while its residual is too large.
  for (;;) {
    solve();
    residuals();
    Link* worst = nullptr;
    for (auto& l : links) {
      if (l.used && norm3(l.residual) > o.max_residual && (!worst || norm3(l.residual) > norm3(worst->residual))) worst = &l;
    }
    if (!worst) break;
    worst->used = false;
    worst->dropped = fmt::format("residual {:.2f} > {} after the global fit", norm3(worst->residual), o.max_residual);
  }
  double ss = 0;
  std::size_t used = 0;
  for (const auto& l : links) {
    if (l.used) {
      const double e = norm3(l.residual);
      ss += e * e;
      ++used;
      r.max_residual = std::max(r.max_residual, e);
    } else {
      ++r.dropped;
    }
  }
  r.rms_residual = used ? std::sqrt(ss / static_cast<double>(used)) : 0.0;
  r.links = std::move(links);
  r.fit_seconds = seconds_since(started);
  return r;
}

StitchResult Stitcher::fit() {
  std::vector<Vec3> nominal;
  nominal.reserve(s_->tiles.size());
  for (const auto& t : s_->tiles) nominal.push_back(t.nominal);
  StitchResult r = fit_positions(nominal, s_->links, s_->options);
  for (std::size_t i = 0; i < s_->tiles.size(); ++i) s_->tiles[i].refined = r.refined[i];
  r.register_seconds = s_->register_seconds;
  return r;
}

Result<void> fuse(const std::vector<const ImageStack*>& tiles, const std::vector<Vec3>& positions, const StitchOptions& o,
                  std::array<std::int64_t, 3>& origin, std::array<std::size_t, 3>& size, const FusedSink& sink) {
  if (tiles.empty() || tiles.size() != positions.size()) {
    return std::unexpected(Error{Errc::invalid_argument, "stitch: nothing to fuse"});
  }
  const std::size_t n = tiles.size();
  std::vector<std::array<std::int64_t, 3>> at(n);
  std::array<std::int64_t, 3> lo{INT64_MAX, INT64_MAX, INT64_MAX}, hi{INT64_MIN, INT64_MIN, INT64_MIN};
  for (std::size_t i = 0; i < n; ++i) {
    const std::array<std::int64_t, 3> d{tiles[i]->width(), tiles[i]->height(), static_cast<std::int64_t>(tiles[i]->depth())};
    for (std::size_t k = 0; k < 3; ++k) {
      at[i][k] = static_cast<std::int64_t>(std::llround(positions[i][k]));
      lo[k] = std::min(lo[k], at[i][k]);
      hi[k] = std::max(hi[k], at[i][k] + d[k]);
    }
  }
  origin = lo;
  for (std::size_t k = 0; k < 3; ++k) size[k] = static_cast<std::size_t>(hi[k] - lo[k]);
  const std::size_t W = size[0], H = size[1];
  if (sink.begin) {
    if (auto b = sink.begin(origin, size); !b) return b;
  }
  // The x and y ramps of each tile (tiles of one size share them in practice; they are small).
  std::vector<std::vector<float>> rx(n), ry(n);
  for (std::size_t i = 0; i < n; ++i) {
    rx[i].resize(tiles[i]->width());
    ry[i].resize(tiles[i]->height());
    for (std::size_t x = 0; x < rx[i].size(); ++x) rx[i][x] = static_cast<float>(ramp(x, rx[i].size(), o.blend));
    for (std::size_t y = 0; y < ry[i].size(); ++y) ry[i][y] = static_cast<float>(ramp(y, ry[i].size(), o.blend));
  }
  const PixelType type = tiles[0]->pixel_type();
  const double max_value = type == PixelType::u16 ? 65535.0 : 255.0;
  for (std::size_t z = 0; z < size[2]; ++z) {
    const std::int64_t gz = lo[2] + static_cast<std::int64_t>(z);
    Frame out = Frame::allocate(static_cast<std::uint32_t>(W), static_cast<std::uint32_t>(H), type);
    out.z_index = static_cast<std::int32_t>(z);
    out.pixel_size_x_um = tiles[0]->voxel_size().x_um;
    out.pixel_size_y_um = tiles[0]->voxel_size().y_um;
    out.z_um = static_cast<double>(gz) * tiles[0]->voxel_size().z_um;
    out.significant_bits = tiles[0]->slice(0).significant_bits;
    std::vector<std::size_t> active;
    std::vector<float> wz(n, 0.0f);
    for (std::size_t i = 0; i < n; ++i) {
      const std::int64_t tz = gz - at[i][2];
      if (tz >= 0 && tz < static_cast<std::int64_t>(tiles[i]->depth())) {
        active.push_back(i);
        wz[i] = static_cast<float>(ramp(static_cast<std::size_t>(tz), tiles[i]->depth(), o.blend_z));
      }
    }
    parallel_for(0, H, [&](std::size_t y) {
      std::vector<float> acc(W, 0.0f), wsum(W, 0.0f);
      const std::int64_t gy = lo[1] + static_cast<std::int64_t>(y);
      for (std::size_t i : active) {
        const std::int64_t ty = gy - at[i][1];
        if (ty < 0 || ty >= static_cast<std::int64_t>(tiles[i]->height())) continue;
        const Frame& f = tiles[i]->slice(static_cast<std::size_t>(gz - at[i][2]));
        const std::size_t x0 = static_cast<std::size_t>(at[i][0] - lo[0]);
        const std::size_t tw = f.width();
        const float wyz = ry[i][static_cast<std::size_t>(ty)] * wz[i];
        const float* r = rx[i].data();
        float* a = acc.data() + x0;
        float* s = wsum.data() + x0;
        const std::size_t row = static_cast<std::size_t>(ty) * tw;
        if (type == PixelType::u16) {
          const std::uint16_t* p = f.pixels16().data() + row;
          for (std::size_t x = 0; x < tw; ++x) {
            const float w = r[x] * wyz;
            a[x] += w * static_cast<float>(p[x]);
            s[x] += w;
          }
        } else {
          const std::uint8_t* p = f.pixels8().data() + row;
          for (std::size_t x = 0; x < tw; ++x) {
            const float w = r[x] * wyz;
            a[x] += w * static_cast<float>(p[x]);
            s[x] += w;
          }
        }
      }
      if (type == PixelType::u16) {
        std::uint16_t* q = out.mutable_pixels16().data() + y * W;
        for (std::size_t x = 0; x < W; ++x) {
          q[x] = wsum[x] > 0 ? static_cast<std::uint16_t>(std::clamp(std::round(acc[x] / wsum[x]), 0.0f, static_cast<float>(max_value))) : 0;
        }
      } else {
        std::uint8_t* q = out.mutable_pixels8().data() + y * W;
        for (std::size_t x = 0; x < W; ++x) {
          q[x] = wsum[x] > 0 ? static_cast<std::uint8_t>(std::clamp(std::round(acc[x] / wsum[x]), 0.0f, static_cast<float>(max_value))) : 0;
        }
      }
    });
    if (auto r = sink.slice(out, z); !r) return r;
  }
  return {};
}

Result<StitchResult> Stitcher::finish(const FusedSink& sink) {
  StitchResult r = fit();
  std::vector<const ImageStack*> stacks;
  for (const auto& t : s_->tiles) stacks.push_back(&t.stack);
  if (auto f = fuse(stacks, r.refined, s_->options, r.origin, r.size, sink); !f) return std::unexpected(f.error());
  return r;
}

}  // namespace lithoscan::processing::stitch
