// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/sections.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/canvas.hpp"

namespace lithoscan::processing::tunnel {

// ---------------------------------------------------------------------------------------------------
// Sections

SectionGrid::SectionGrid(const TunnelDesign& design, double step_m, double cell_m)
    : design_(&design), step_(step_m > 0 ? step_m : 1.0), cell_(cell_m > 0 ? cell_m : 0.1) {
  const double length = design.length();
  ns_ = std::max(1, static_cast<int>(std::ceil(length / cell_)));
  nu_ = std::max(1, static_cast<int>(std::ceil(design.profile.surface_length() / cell_)));
  steps_ = std::max(1, static_cast<int>(std::ceil(length / step_ - 1e-9)));
  sum_.assign(static_cast<std::size_t>(ns_) * static_cast<std::size_t>(nu_), 0.0);
  count_.assign(sum_.size(), 0);
  step_stats_.assign(static_cast<std::size_t>(steps_), Step{});
}

void SectionGrid::add(const LocatedPoint& p) noexcept {
  const double s = static_cast<double>(p.s), u = static_cast<double>(p.u), d = static_cast<double>(p.deviation);
  const int k = std::clamp(static_cast<int>(std::floor(s / step_)), 0, steps_ - 1);
  auto& st = step_stats_[static_cast<std::size_t>(k)];
  ++st.points;
  st.sum += d;
  st.max = std::max(st.max, d);
  st.min = std::min(st.min, d);
  const int i = static_cast<int>(std::floor(s / cell_)), j = static_cast<int>(std::floor(u / cell_));
  if (i < 0 || j < 0 || i >= ns_ || j >= nu_) return;
  const std::size_t c = static_cast<std::size_t>(i) * static_cast<std::size_t>(nu_) + static_cast<std::size_t>(j);
  sum_[c] += d;
  ++count_[c];
}

std::vector<SectionRow> SectionGrid::rows(double gap_fill_m) const {
  const auto& curve = design_->profile.design();
  const double length = design_->length();
  // Curvature of the profile at each u cell (1/R on arcs: area between curves is d (1 + d / 2R) per unit length).
  std::vector<double> kappa(static_cast<std::size_t>(nu_));
  for (int j = 0; j < nu_; ++j) kappa[static_cast<std::size_t>(j)] = curve.nearest(curve.at((j + 0.5) * cell_).first).curvature;
  const int max_gap = static_cast<int>(std::floor(gap_fill_m / cell_));
  std::vector<SectionRow> rows(static_cast<std::size_t>(steps_));
  std::vector<double> mean(static_cast<std::size_t>(nu_));
  std::vector<std::uint8_t> have(static_cast<std::size_t>(nu_));
  std::vector<std::uint64_t> covered(static_cast<std::size_t>(steps_), 0), cells(static_cast<std::size_t>(steps_), 0);
  for (int i = 0; i < ns_; ++i) {
    const double sc = (i + 0.5) * cell_;
    const int k = std::clamp(static_cast<int>(std::floor(sc / step_)), 0, steps_ - 1);
    const double row_len = std::min((i + 1) * cell_, length) - i * cell_;
    for (int j = 0; j < nu_; ++j) {
      const std::size_t c = static_cast<std::size_t>(i) * static_cast<std::size_t>(nu_) + static_cast<std::size_t>(j);
      have[static_cast<std::size_t>(j)] = count_[c] > 0;
      mean[static_cast<std::size_t>(j)] = count_[c] > 0 ? sum_[c] / count_[c] : 0.0;
      covered[static_cast<std::size_t>(k)] += have[static_cast<std::size_t>(j)];
    }
    cells[static_cast<std::size_t>(k)] += static_cast<std::uint64_t>(nu_);
    // Interpolate short gaps along the profile between two measured cells.
    int last = -1;
    for (int j = 0; j < nu_; ++j) {
      if (!have[static_cast<std::size_t>(j)]) continue;
      if (last >= 0 && j - last > 1 && j - last - 1 <= max_gap) {
        for (int g = last + 1; g < j; ++g) {
          const double t = static_cast<double>(g - last) / (j - last);
          mean[static_cast<std::size_t>(g)] = (1 - t) * mean[static_cast<std::size_t>(last)] + t * mean[static_cast<std::size_t>(j)];
          have[static_cast<std::size_t>(g)] = 1;
        }
      }
      last = j;
    }
    double over = 0, under = 0;
    for (int j = 0; j < nu_; ++j) {
      if (!have[static_cast<std::size_t>(j)]) continue;
      const double m = mean[static_cast<std::size_t>(j)];
      const double a = m * cell_ * (1.0 + kappa[static_cast<std::size_t>(j)] * m / 2.0);
      if (m > 0) over += a;
      else under -= a;
    }
    rows[static_cast<std::size_t>(k)].overbreak_volume_m3 += over * row_len;
    rows[static_cast<std::size_t>(k)].underbreak_volume_m3 += under * row_len;
  }
  for (int k = 0; k < steps_; ++k) {
    auto& r = rows[static_cast<std::size_t>(k)];
    const auto& st = step_stats_[static_cast<std::size_t>(k)];
    const double s0 = k * step_, s1 = std::min((k + 1) * step_, length);
    r.chainage_start_m = s0 + design_->chainage_offset_m;
    r.chainage_end_m = s1 + design_->chainage_offset_m;
    r.points = st.points;
    r.coverage_pct = cells[static_cast<std::size_t>(k)] ? 100.0 * static_cast<double>(covered[static_cast<std::size_t>(k)]) /
                                                              static_cast<double>(cells[static_cast<std::size_t>(k)])
                                                        : 0.0;
    if (st.points > 0) {
      r.max_overbreak_m = std::max(0.0, st.max);
      r.max_underbreak_m = std::max(0.0, -st.min);
      r.mean_deviation_m = st.sum / static_cast<double>(st.points);
    }
    const double len = s1 - s0;
    r.overbreak_area_m2 = len > 0 ? r.overbreak_volume_m3 / len : 0.0;
    r.underbreak_area_m2 = len > 0 ? r.underbreak_volume_m3 / len : 0.0;
  }
  return rows;
}

Result<void> write_sections_csv(const std::filesystem::path& file, const std::vector<SectionRow>& rows) {
  std::string csv =
      "# lithoscan tunnel sections; unit: m (areas m2, volumes m3); deviation positive = over-excavation (outside the design)\n"
      "chainage_start_m,chainage_end_m,points,coverage_pct,max_overbreak_m,max_underbreak_m,mean_deviation_m,"
      "overbreak_area_m2,underbreak_area_m2,overbreak_volume_m3,underbreak_volume_m3\n";
  for (const auto& r : rows) {
    csv += fmt::format("{:.3f},{:.3f},{},{:.1f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f}\n", r.chainage_start_m, r.chainage_end_m,
                       r.points, r.coverage_pct, r.max_overbreak_m, r.max_underbreak_m, r.mean_deviation_m, r.overbreak_area_m2,
                       r.underbreak_area_m2, r.overbreak_volume_m3, r.underbreak_volume_m3);
  }
  return write_file_atomic(file, csv);
}

// ---------------------------------------------------------------------------------------------------
// The map

using formats::Canvas;
using formats::nice_step;

DeviationMap::DeviationMap(const TunnelDesign& design, double pixel_m, double pixel_deg) : design_(&design) {
  const double length = design.length();
  ds_ = pixel_m > 0 ? pixel_m : std::max(0.05, length / 3000.0);
  da_ = pixel_deg > 0 ? pixel_deg : 0.25;
  const auto& curve = design.profile.design();
  a0_ = 1e300, a1_ = -1e300;
  const double surface = design.profile.surface_length();
  for (int i = 0; i <= 2000; ++i) {
    const double a = profile_angle_deg(curve.at(surface * i / 2000.0).first);
    a0_ = std::min(a0_, a);
    a1_ = std::max(a1_, a);
  }
  nx_ = std::max(1, static_cast<int>(std::ceil(length / ds_)));
  na_ = std::max(1, static_cast<int>(std::ceil((a1_ - a0_) / da_)));
  sum_.assign(static_cast<std::size_t>(nx_) * static_cast<std::size_t>(na_), 0.0f);
  count_.assign(sum_.size(), 0);
}

void DeviationMap::add(const LocatedPoint& p) noexcept {
  const int x = static_cast<int>(std::floor(static_cast<double>(p.s) / ds_));
  const int r = static_cast<int>(std::floor((a1_ - static_cast<double>(p.angle_deg)) / da_));
  if (x < 0 || r < 0 || x >= nx_ || r >= na_) return;
  const std::size_t c = static_cast<std::size_t>(r) * static_cast<std::size_t>(nx_) + static_cast<std::size_t>(x);
  sum_[c] += p.deviation;
  ++count_[c];
}

std::uint64_t DeviationMap::fill_from_mesh(const TriangleMesh& mesh, std::span<const float> vdev) {
  from_mesh_.assign(sum_.size(), std::numeric_limits<float>::quiet_NaN());
  if (vdev.size() != mesh.vertices.size()) return 0;
  // Map coordinates of every vertex: column (chainage) and row (angle).
  std::vector<Eigen::Vector2d> px(mesh.vertices.size());
  for (std::size_t v = 0; v < mesh.vertices.size(); ++v) {
    const auto d = design_->locate(mesh.vertices[v]);
    px[v] = Eigen::Vector2d(d.s / ds_, (a1_ - d.angle_deg) / da_);
  }
  std::uint64_t set = 0;
  for (const auto& f : mesh.faces) {
    const Eigen::Vector2d& a = px[f[0]];
    const Eigen::Vector2d& b = px[f[1]];
    const Eigen::Vector2d& c = px[f[2]];
    const Eigen::Vector2d lo = a.cwiseMin(b).cwiseMin(c), hi = a.cwiseMax(b).cwiseMax(c);
    if ((hi - lo).maxCoeff() > 90.0 / da_) continue;  // across the seam of a closed profile
    const double det = (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
    if (std::fabs(det) < 1e-12) continue;
    for (int r = std::max(0, static_cast<int>(std::floor(lo.y()))); r <= std::min(na_ - 1, static_cast<int>(std::floor(hi.y()))); ++r) {
      for (int x = std::max(0, static_cast<int>(std::floor(lo.x()))); x <= std::min(nx_ - 1, static_cast<int>(std::floor(hi.x()))); ++x) {
        const std::size_t cell = static_cast<std::size_t>(r) * static_cast<std::size_t>(nx_) + static_cast<std::size_t>(x);
        if (count_[cell] > 0 || !std::isnan(from_mesh_[cell])) continue;
        const Eigen::Vector2d p(x + 0.5, r + 0.5);
        const double w1 = ((p - a).x() * (c - a).y() - (p - a).y() * (c - a).x()) / det;
        const double w2 = ((b - a).x() * (p - a).y() - (b - a).y() * (p - a).x()) / det;
        const double w0 = 1.0 - w1 - w2;
        if (w0 < -1e-9 || w1 < -1e-9 || w2 < -1e-9) continue;
        from_mesh_[cell] = static_cast<float>(w0 * static_cast<double>(vdev[f[0]]) + w1 * static_cast<double>(vdev[f[1]]) +
                                              w2 * static_cast<double>(vdev[f[2]]));
        ++set;
      }
    }
  }
  return set;
}

std::string DeviationMap::state() const {
  std::string out;
  const std::int32_t dims[2] = {nx_, na_};
  out.append(reinterpret_cast<const char*>(dims), sizeof dims);
  out.append(reinterpret_cast<const char*>(sum_.data()), sum_.size() * sizeof(float));
  out.append(reinterpret_cast<const char*>(count_.data()), count_.size() * sizeof(std::uint32_t));
  return out;
}

Result<void> DeviationMap::restore(std::string_view bytes) {
  std::int32_t dims[2] = {0, 0};
  const std::size_t cells = sum_.size();
  if (bytes.size() != sizeof dims + cells * (sizeof(float) + sizeof(std::uint32_t))) {
    return fail(Errc::invalid_argument, "the saved deviation map has {} bytes, not those of this design's map", bytes.size());
  }
  std::memcpy(dims, bytes.data(), sizeof dims);
  if (dims[0] != nx_ || dims[1] != na_) {
    return fail(Errc::invalid_argument, "the saved deviation map is {} x {} pixels, this design's {} x {}", dims[0], dims[1], nx_, na_);
  }
  std::memcpy(sum_.data(), bytes.data() + sizeof dims, cells * sizeof(float));
  std::memcpy(count_.data(), bytes.data() + sizeof dims + cells * sizeof(float), cells * sizeof(std::uint32_t));
  from_mesh_.clear();
  return {};
}

std::uint64_t DeviationMap::covered() const noexcept {
  return static_cast<std::uint64_t>(std::count_if(count_.begin(), count_.end(), [](std::uint32_t c) { return c > 0; }));
}

Result<std::string> DeviationMap::render_png(const ColourRamp& ramp, const std::string& title, const MapLegend& legend) const {
  // Mean per pixel; lone empty pixels take the mean of their measured neighbours.
  std::vector<float> mean(sum_.size(), std::numeric_limits<float>::quiet_NaN());
  for (std::size_t c = 0; c < sum_.size(); ++c) {
    if (count_[c]) mean[c] = sum_[c] / static_cast<float>(count_[c]);
    else if (!from_mesh_.empty()) mean[c] = from_mesh_[c];
  }
  // Scan lines far from the station are sparser than the pixels: close gaps of up to three pixels by
  // repeated averaging of measured neighbours (cells with fewer than three never get filled).
  std::vector<float> filled = mean;
  for (int pass = 0; pass < 3; ++pass) {
    std::vector<float> next = filled;
    for (int r = 0; r < na_; ++r) {
      for (int x = 0; x < nx_; ++x) {
        const std::size_t c = static_cast<std::size_t>(r) * static_cast<std::size_t>(nx_) + static_cast<std::size_t>(x);
        if (!std::isnan(filled[c])) continue;
        float sum = 0;
        int k = 0;
        for (int dr = -1; dr <= 1; ++dr) {
          for (int dx = -1; dx <= 1; ++dx) {
            const int rr = r + dr, xx = x + dx;
            if (rr < 0 || xx < 0 || rr >= na_ || xx >= nx_) continue;
            const float v = filled[static_cast<std::size_t>(rr) * static_cast<std::size_t>(nx_) + static_cast<std::size_t>(xx)];
            if (!std::isnan(v)) {
              sum += v;
              ++k;
            }
          }
        }
        if (k >= 3) next[c] = sum / static_cast<float>(k);
      }
    }
    filled.swap(next);
  }
  const int left = 90, right = 190, top = 44, bottom = 60;
  Canvas cv(left + nx_ + right, top + na_ + bottom);
  cv.text(left, 12, title, 2);
  for (int r = 0; r < na_; ++r) {
    for (int x = 0; x < nx_; ++x) {
      const float v = filled[static_cast<std::size_t>(r) * static_cast<std::size_t>(nx_) + static_cast<std::size_t>(x)];
      cv.set(left + x, top + r, std::isnan(v) ? Rgb{222, 222, 222} : ramp(static_cast<double>(v)));
    }
  }
  const Rgb ink{20, 20, 20};
  cv.rect(left - 1, top - 1, left + nx_ + 1, top, ink);
  cv.rect(left - 1, top + na_, left + nx_ + 1, top + na_ + 1, ink);
  cv.rect(left - 1, top, left, top + na_, ink);
  cv.rect(left + nx_, top, left + nx_ + 1, top + na_, ink);
  // Chainage axis.
  const double length = design_->length();
  const double off = design_->chainage_offset_m;
  const double step = nice_step(length, std::max(2, nx_ / 90));
  for (double c = std::ceil(off / step) * step; c <= off + length + 1e-9; c += step) {
    const int x = left + static_cast<int>(std::lround((c - off) / ds_));
    cv.rect(x, top + na_, x + 1, top + na_ + 6, ink);
    const std::string label = fmt::format("{:g}", c + 0.0);
    cv.text(x - Canvas::text_width(label, 1) / 2, top + na_ + 9, label, 1);
  }
  cv.text(left + nx_ / 2 - Canvas::text_width("CHAINAGE (M)", 2) / 2, top + na_ + 26, "CHAINAGE (M)", 2);
  // Angle axis (90 = crown).
  for (double a = std::ceil(a0_ / 45.0) * 45.0; a <= a1_ + 1e-9; a += 45.0) {
    const int y = top + static_cast<int>(std::lround((a1_ - a) / da_));
    cv.rect(left - 6, y, left, y + 1, ink);
    const std::string label = fmt::format("{:g}", a + 0.0);  // no "-0"
    cv.text(left - 9 - Canvas::text_width(label, 1), y - 3, label, 1);
  }
  cv.text(6, top + na_ / 2 - 24, "ANGLE", 1);
  cv.text(6, top + na_ / 2 - 12, "(DEG)", 1);
  cv.text(6, top + na_ / 2 + 2, "90 =", 1);
  cv.text(6, top + na_ / 2 + 12, "CROWN", 1);
  // Scale bar: the ramp from its minimum (bottom) to its maximum (top).
  const int bx = left + nx_ + 30, bw = 22;
  const int bh = std::max(120, std::min(na_, 400)), by = top + (na_ - bh) / 2;
  const double lo = std::min(ramp.min, 0.0), hi = std::max(ramp.max, 0.0);
  const double span = hi - lo > 0 ? hi - lo : 1.0;
  for (int y = 0; y < bh; ++y) {
    const double v = hi - span * (y + 0.5) / bh;
    cv.rect(bx, by + y, bx + bw, by + y + 1, ramp(v));
  }
  cv.rect(bx - 1, by - 1, bx + bw + 1, by, ink);
  cv.rect(bx - 1, by + bh, bx + bw + 1, by + bh + 1, ink);
  auto tick = [&](double v) {
    const int y = by + static_cast<int>(std::lround((hi - v) / span * bh));
    cv.rect(bx + bw, y, bx + bw + 5, y + 1, ink);
    cv.text(bx + bw + 8, y - 3, legend.signed_labels ? fmt::format("{:+.3f}", v + legend.offset) : fmt::format("{:.3f}", v + legend.offset), 1);
  };
  tick(hi);
  tick(lo);
  if (lo < 0 && hi > 0) tick(0.0);
  if (hi > 0) tick(hi / 2);
  if (lo < 0) tick(lo / 2);
  cv.text(bx - 6, by - 30, legend.quantity, 1);
  cv.text(bx - 6, by - 18, legend.unit, 1);
  cv.text(bx - 6, by + bh + 10, legend.above, 1);
  cv.text(bx - 6, by + bh + 20, legend.below, 1);
  return cv.encode();
}

}  // namespace lithoscan::processing::tunnel
