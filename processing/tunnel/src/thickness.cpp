// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/tunnel/thickness.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/core/version.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/processing/tunnel/sections.hpp"
#include "lithoscan/processing/tunnel/tunnel.hpp"
#include "report_parts.hpp"

namespace lithoscan::processing::tunnel {
namespace {

using ThicknessClock = std::chrono::steady_clock;
constexpr float kNoThickness = std::numeric_limits<float>::quiet_NaN();
constexpr int kFitRings = 3;  // the fit window grows to at most 3x the fit radius

// Per (s, u) cell of the design surface: points and points below the minimum, for the areas of the sections.
class LiningCells {
 public:
  LiningCells(const TunnelDesign& design, double cell_m, double step_m)
      : cell_(cell_m), step_(step_m), length_(design.length()) {
    ns_ = std::max(1, static_cast<int>(std::ceil(length_ / cell_)));
    nu_ = std::max(1, static_cast<int>(std::ceil(design.profile.surface_length() / cell_)));
    steps_ = std::max(1, static_cast<int>(std::ceil(length_ / step_ - 1e-9)));
    count_.assign(static_cast<std::size_t>(ns_) * static_cast<std::size_t>(nu_), 0);
    below_.assign(count_.size(), 0);
  }
  void add(double s, double u, double t, double minimum) noexcept {
    const int i = static_cast<int>(std::floor(s / cell_)), j = static_cast<int>(std::floor(u / cell_));
    if (i < 0 || j < 0 || i >= ns_ || j >= nu_ || !std::isfinite(t)) return;
    const std::size_t c = static_cast<std::size_t>(i) * static_cast<std::size_t>(nu_) + static_cast<std::size_t>(j);
    ++count_[c];
    below_[c] += t < minimum ? 1 : 0;
  }
  struct StepArea {
    double covered_m2 = 0.0, below_m2 = 0.0, surface_m2 = 0.0;
  };
  // Per chainage step: the area of the cells with data (a cell without data whose 8 neighbours hold at
  // least 3 measured cells takes their mean: scan lines far from the station are sparser than the
  // cells) and the part of it below the minimum: each cell's area times the fraction of its points
  // below (a cell across the edge of a thin patch counts in part, not all or nothing).
  [[nodiscard]] std::vector<StepArea> areas() const {
    std::vector<StepArea> out(static_cast<std::size_t>(steps_));
    const auto nu = static_cast<std::size_t>(nu_);
    auto mean_at = [&](int i, int j, double& v) {
      if (i < 0 || i >= ns_ || j < 0 || j >= nu_) return false;
      const std::size_t c = static_cast<std::size_t>(i) * nu + static_cast<std::size_t>(j);
      if (count_[c] == 0) return false;
      v = static_cast<double>(below_[c]) / count_[c];
      return true;
    };
    for (int i = 0; i < ns_; ++i) {
      const double row_len = std::min((i + 1) * cell_, length_) - i * cell_;
      const int k = std::clamp(static_cast<int>(std::floor((i + 0.5) * cell_ / step_)), 0, steps_ - 1);
      auto& st = out[static_cast<std::size_t>(k)];
      st.surface_m2 += row_len * cell_ * nu_;
      for (int j = 0; j < nu_; ++j) {
        double v = 0.0;
        bool have = mean_at(i, j, v);
        if (!have) {
          double sum = 0.0, w = 0.0;
          int found = 0;
          for (int di = -1; di <= 1; ++di) {
            for (int dj = -1; dj <= 1; ++dj) {
              if ((di != 0 || dj != 0) && mean_at(i + di, j + dj, w)) {
                sum += w;
                ++found;
              }
            }
          }
          if (found >= 3) {
            v = sum / found;
            have = true;
          }
        }
        if (!have) continue;
        st.covered_m2 += row_len * cell_;
        st.below_m2 += row_len * cell_ * v;
      }
    }
    return out;
  }
  [[nodiscard]] int steps() const noexcept { return steps_; }

 private:
  double cell_, step_, length_;
  int ns_ = 0, nu_ = 0, steps_ = 0;
  std::vector<std::uint32_t> count_, below_;
};

struct BeforeSample {
  float s, u, d;
};

// The sums a least-squares plane d = a + b x + c y needs, x and y about a reference point.
struct CellMoments {
  double n = 0, x = 0, y = 0, xx = 0, yy = 0, xy = 0, d = 0, dx = 0, dy = 0;
  void add(double px, double py, double pd) noexcept {
    n += 1;
    x += px;
    y += py;
    xx += px * px;
    yy += py * py;
    xy += px * py;
    d += pd;
    dx += pd * px;
    dy += pd * py;
  }
  // Adds `o` (about its reference) as seen from a reference `ox`, `oy` away: x -> x + ox.
  void add_shifted(const CellMoments& o, double ox, double oy) noexcept {
    n += o.n;
    x += o.x + o.n * ox;
    y += o.y + o.n * oy;
    xx += o.xx + 2 * ox * o.x + o.n * ox * ox;
    yy += o.yy + 2 * oy * o.y + o.n * oy * oy;
    xy += o.xy + ox * o.y + oy * o.x + o.n * ox * oy;
    d += o.d;
    dx += o.dx + ox * o.d;
    dy += o.dy + oy * o.d;
  }
  // The plane's value at the reference (Cramer's rule); the mean when the points lie on a line.
  [[nodiscard]] double plane_at_reference(double window2) const noexcept {
    const double det = n * (xx * yy - xy * xy) - x * (x * yy - xy * y) + y * (x * xy - xx * y);
    const double scale = n * (n * window2 / 4) * (n * window2 / 4);
    if (std::fabs(det) <= 1e-6 * scale) return d / n;
    return (d * (xx * yy - xy * xy) - x * (dx * yy - xy * dy) + y * (dx * xy - xx * dy)) / det;
  }
};

}  // namespace

Result<void> validate(const ThicknessParams& p) {
  auto in_range = [](double v, const char* option, double lo, double hi) -> Result<void> {
    if (!(v >= lo && v <= hi)) return fail(Errc::invalid_argument, "{} must be between {:g} and {:g} (got {:g})", option, lo, hi, v);
    return {};
  };
  LITHOSCAN_TRY(in_range(p.min_thickness_m, "--min-thickness", 0.0, 5.0));
  LITHOSCAN_TRY(in_range(p.max_thickness_m, "--max-thickness", 0.001, 10.0));
  if (p.min_thickness_m >= p.max_thickness_m) return fail(Errc::invalid_argument, "--min-thickness must be below --max-thickness");
  LITHOSCAN_TRY(in_range(p.outside_tolerance_m, "--outside-tolerance", 0.0, 1.0));
  LITHOSCAN_TRY(in_range(p.fit_radius_m, "--fit-radius", 0.005, 5.0));
  if (p.min_fit_points < 3 || p.min_fit_points > 1000) return fail(Errc::invalid_argument, "--min-fit-points must be between 3 and 1000");
  if (p.allowable_error_m) LITHOSCAN_TRY(in_range(*p.allowable_error_m, "--allowable-error", 1e-4, 10.0));
  LITHOSCAN_TRY(in_range(p.filter_factor, "--filter-factor", 0.01, 100.0));
  LITHOSCAN_TRY(in_range(p.section_step_m, "--section-step", 0.01, 10000.0));
  LITHOSCAN_TRY(in_range(p.cell_m, "--cell", 0.005, 10.0));
  if (p.map_pixel_m < 0.0) return fail(Errc::invalid_argument, "--map-pixel must not be negative");
  LITHOSCAN_TRY(in_range(p.map_pixel_deg, "--map-pixel-deg", 0.001, 10.0));
  return {};
}

struct ThicknessConsumer::State {
  TunnelDesign design;
  ThicknessParams params;
  double before_threshold = 0.0, after_threshold = 0.0;
  // BEFORE on a grid of fit_radius / 2 cells in (s, u): per cell the moments of its points (after the
  // per-cell outlier cut) about the cell's centre.
  double cell = 0.05, period = 0.0;
  int ns = 0, nu = 0;
  std::vector<CellMoments> moments;
  std::uint64_t before_outliers = 0;
  ModelFilterCounts before_counts;
  double before_s_min = 0, before_s_max = 0;
  // AFTER.
  std::vector<Eigen::Vector3d> pts;
  std::vector<LocatedPoint> loc;  // deviation = AFTER's deviation
  std::vector<float> thickness;
  std::vector<std::uint64_t> index;
  std::uint64_t consumed = 0, on_design = 0, no_support = 0, beyond_max = 0, outside_before = 0, sectors = 0;
  double after_s_min = 1e300, after_s_max = -1e300;
  double locate_s = 0.0, fit_s = 0.0, index_s = 0.0;
  std::vector<LocatedPoint> located;
  std::vector<FilterReason> reasons;
  std::vector<float> scratch;
};

ThicknessConsumer::ThicknessConsumer() = default;
ThicknessConsumer::~ThicknessConsumer() = default;

Result<std::unique_ptr<ThicknessConsumer>> ThicknessConsumer::create(TunnelDesign design, ThicknessParams params,
                                                                    std::span<const Eigen::Vector3d> before) {
  LITHOSCAN_TRY(validate(params));
  std::unique_ptr<ThicknessConsumer> c(new ThicknessConsumer());
  c->state_ = std::make_unique<State>();
  auto& st = *c->state_;
  st.design = std::move(design);
  st.params = std::move(params);
  st.before_threshold = st.params.before_threshold(st.design);
  st.after_threshold = st.before_threshold + st.params.max_thickness_m;
  const auto t0 = ThicknessClock::now();
  std::vector<LocatedPoint> loc;
  std::vector<FilterReason> why;
  st.before_counts = model_filter(st.design, before, st.before_threshold, loc, why, st.params.workers);
  if (st.before_counts.kept == 0 ||
      static_cast<double>(st.before_counts.kept) < st.params.min_overlap_fraction * static_cast<double>(st.before_counts.input)) {
    return fail(Errc::invalid_argument,
                "BEFORE does not lie along the design's axis: {} of {} points are within {:.3f} m of the design surface between chainage 0 "
                "and {:.2f} m; check the design, the cloud's coordinate frame (--control) and the order BEFORE AFTER",
                st.before_counts.kept, st.before_counts.input, st.before_threshold, st.design.length());
  }
  st.cell = 0.5 * st.params.fit_radius_m;
  const double ulen = st.design.profile.design().length();
  st.period = st.design.profile.periodic() ? st.design.profile.surface_length() : 0.0;
  st.ns = std::max(1, static_cast<int>(std::ceil(st.design.length() / st.cell)) + 1);
  st.nu = std::max(1, static_cast<int>(std::ceil(ulen / st.cell)) + 1);
  const std::size_t cells = static_cast<std::size_t>(st.ns) * static_cast<std::size_t>(st.nu);
  if (cells > (std::size_t{1} << 30)) {
    return fail(Errc::invalid_argument, "--fit-radius {:g}: {} grid cells over a {:.0f} m design; use a larger radius", st.params.fit_radius_m, cells,
                st.design.length());
  }
  auto cell_of = [&](const LocatedPoint& p) -> std::int64_t {
    const int i = static_cast<int>(std::floor(static_cast<double>(p.s) / st.cell));
    const int j = static_cast<int>(std::floor(static_cast<double>(p.u) / st.cell));
    if (i < 0 || j < 0 || i >= st.ns || j >= st.nu) return -1;
    return static_cast<std::int64_t>(i) * st.nu + j;
  };
  // BEFORE's points by cell (a counting sort).
  std::vector<std::uint32_t> first(cells + 1, 0);
  st.before_s_min = 1e300;
  st.before_s_max = -1e300;
  for (std::size_t k = 0; k < loc.size(); ++k) {
    if (why[k] != FilterReason::kept) continue;
    const auto c2 = cell_of(loc[k]);
    if (c2 < 0) continue;
    ++first[static_cast<std::size_t>(c2) + 1];
    st.before_s_min = std::min(st.before_s_min, static_cast<double>(loc[k].s));
    st.before_s_max = std::max(st.before_s_max, static_cast<double>(loc[k].s));
  }
  for (std::size_t k = 0; k < cells; ++k) first[k + 1] += first[k];
  std::vector<BeforeSample> samples(first[cells]);
  {
    std::vector<std::uint32_t> fill(first.begin(), first.end() - 1);
    for (std::size_t k = 0; k < loc.size(); ++k) {
      if (why[k] != FilterReason::kept) continue;
      const auto c2 = cell_of(loc[k]);
      if (c2 < 0) continue;
      samples[fill[static_cast<std::size_t>(c2)]++] = BeforeSample{loc[k].s, loc[k].u, loc[k].deviation};
    }
  }
  loc = {};
  why = {};
  // Per cell: drop the points farther from the cell's median deviation than 3 x its robust spread
  // (1.4826 MAD, at least 1 cm): clutter in front of the wall, the rim of an opening. Then the moments
  // of the rest about the cell's centre.
  st.moments.assign(cells, CellMoments{});
  std::vector<std::uint64_t> dropped(cells, 0);
  constexpr std::size_t kRows = 64;
  parallel_for(
      0, (static_cast<std::size_t>(st.ns) + kRows - 1) / kRows,
      [&](std::size_t block) {
        std::vector<float> ds, dev;
        const std::size_t i_end = std::min(static_cast<std::size_t>(st.ns), (block + 1) * kRows);
        for (std::size_t i = block * kRows; i < i_end; ++i) {
          for (std::size_t j = 0; j < static_cast<std::size_t>(st.nu); ++j) {
            const std::size_t c2 = i * static_cast<std::size_t>(st.nu) + j;
            const std::uint32_t b0 = first[c2], b1 = first[c2 + 1];
            if (b0 == b1) continue;
            double limit = 1e300, median = 0.0;
            if (b1 - b0 >= 3) {
              ds.clear();
              for (std::uint32_t k = b0; k < b1; ++k) ds.push_back(samples[k].d);
              auto mid = ds.begin() + static_cast<std::ptrdiff_t>(ds.size() / 2);
              std::nth_element(ds.begin(), mid, ds.end());
              median = static_cast<double>(*mid);
              dev.clear();
              for (float v : ds) dev.push_back(static_cast<float>(std::fabs(static_cast<double>(v) - median)));
              auto mid2 = dev.begin() + static_cast<std::ptrdiff_t>(dev.size() / 2);
              std::nth_element(dev.begin(), mid2, dev.end());
              limit = std::max(0.01, 3.0 * 1.4826 * static_cast<double>(*mid2));
            }
            const double sc = (static_cast<double>(i) + 0.5) * st.cell, uc = (static_cast<double>(j) + 0.5) * st.cell;
            auto& m = st.moments[c2];
            for (std::uint32_t k = b0; k < b1; ++k) {
              const auto& b = samples[k];
              if (std::fabs(static_cast<double>(b.d) - median) > limit) {
                ++dropped[c2];
                continue;
              }
              m.add(static_cast<double>(b.s) - sc, static_cast<double>(b.u) - uc, static_cast<double>(b.d));
            }
          }
        }
      },
      st.params.workers == 0 ? default_worker_count() : st.params.workers);
  for (auto d : dropped) st.before_outliers += d;
  st.index_s = seconds_since(t0);
  return c;
}

float ThicknessConsumer::thickness_at(float s_f, float u_f, float deviation) const noexcept {
  const auto& st = *state_;
  const double s = static_cast<double>(s_f), u = static_cast<double>(u_f);
  const int i = static_cast<int>(std::floor(s / st.cell)), j = static_cast<int>(std::floor(u / st.cell));
  // The window of (2R + 1) x (2R + 1) cells around the point's cell, R = 1 (the fit radius) growing to
  // 2 kFitRings - 1 until it holds min_fit_points: the cells' moments summed about the point itself.
  const int max_ring = 2 * kFitRings - 1;
  CellMoments m;
  int done = -1;  // rings summed so far
  for (int ring = 1; ring <= max_ring; ++ring) {
    for (int ii = i - ring; ii <= i + ring; ++ii) {
      if (ii < 0 || ii >= st.ns) continue;
      for (int jj0 = j - ring; jj0 <= j + ring; ++jj0) {
        if (std::max(std::abs(ii - i), std::abs(jj0 - j)) <= done) continue;  // inner rings: already in
        int jj = jj0;
        if (st.period > 0.0) {
          jj = ((jj % st.nu) + st.nu) % st.nu;
        } else if (jj < 0 || jj >= st.nu) {
          continue;
        }
        const auto& c = st.moments[static_cast<std::size_t>(ii) * static_cast<std::size_t>(st.nu) + static_cast<std::size_t>(jj)];
        if (c.n == 0) continue;
        const double ox = (ii + 0.5) * st.cell - s;
        double oy = (jj + 0.5) * st.cell - u;
        if (st.period > 0.0) oy -= st.period * std::round(oy / st.period);
        m.add_shifted(c, ox, oy);
      }
    }
    done = ring;
    if (m.n >= st.params.min_fit_points) break;
  }
  if (m.n < 3) return kNoThickness;
  const double w = (2 * done + 1) * st.cell;
  return static_cast<float>(m.plane_at_reference(w * w) - static_cast<double>(deviation));
}

Result<void> ThicknessConsumer::consume(const PointSector& sector) {
  auto& st = *state_;
  const auto t0 = ThicknessClock::now();
  const auto& cloud = sector.points;
  const std::size_t n = cloud.size();
  (void)model_filter(st.design, cloud.points, st.after_threshold, st.located, st.reasons, st.params.workers);
  st.locate_s += seconds_since(t0);
  const auto t1 = ThicknessClock::now();
  st.scratch.assign(n, kNoThickness);
  constexpr std::size_t kBlock = 4096;
  parallel_for(
      0, (n + kBlock - 1) / kBlock,
      [&](std::size_t b) {
        const std::size_t end = std::min(n, (b + 1) * kBlock);
        for (std::size_t k = b * kBlock; k < end; ++k) {
          if (st.reasons[k] != FilterReason::kept) continue;
          st.scratch[k] = thickness_at(st.located[k].s, st.located[k].u, st.located[k].deviation);
        }
      },
      st.params.workers == 0 ? default_worker_count() : st.params.workers);
  for (std::size_t k = 0; k < n; ++k) {
    const auto r = st.reasons[k];
    if (r == FilterReason::outside_span || r == FilterReason::open_bottom) continue;
    ++st.on_design;
    if (r != FilterReason::kept) {
      ++st.beyond_max;
      continue;
    }
    const float t = st.scratch[k];
    if (std::isnan(t)) {
      ++st.no_support;
      continue;
    }
    if (static_cast<double>(t) > st.params.max_thickness_m) {
      ++st.beyond_max;
      continue;
    }
    if (static_cast<double>(t) < -st.params.outside_tolerance_m) {
      ++st.outside_before;
      continue;
    }
    st.pts.push_back(cloud.points[k]);
    st.loc.push_back(st.located[k]);
    st.thickness.push_back(t);
    st.index.push_back(st.consumed + k);
    st.after_s_min = std::min(st.after_s_min, static_cast<double>(st.located[k].s));
    st.after_s_max = std::max(st.after_s_max, static_cast<double>(st.located[k].s));
  }
  st.fit_s += seconds_since(t1);
  st.consumed += n;
  ++st.sectors;
  return {};
}

Result<Outputs> ThicknessConsumer::finish(const std::filesystem::path& out, const ProgressCallback& progress) {
  auto& st = *state_;
  const auto& prm = st.params;
  auto tell = [&](const char* stage, std::string detail) {
    if (progress) progress(StageProgress{stage, 1.0, std::move(detail)});
  };
  if (st.consumed == 0) return fail(Errc::invalid_argument, "AFTER has no points");
  const std::size_t n = st.pts.size();
  if (st.on_design == 0 || static_cast<double>(st.on_design) < prm.min_overlap_fraction * static_cast<double>(st.consumed)) {
    return fail(Errc::invalid_argument,
                "AFTER does not lie along the design's axis: {} of {} points lie between chainage 0 and {:.2f} m on the design surface; check "
                "the design and the cloud's coordinate frame (--control)",
                st.on_design, st.consumed, st.design.length());
  }
  if (n == 0 || static_cast<double>(n) < prm.min_overlap_fraction * static_cast<double>(st.on_design)) {
    return fail(Errc::invalid_argument,
                "BEFORE and AFTER do not overlap: {} of {} AFTER points on the design have BEFORE points within {:.3f} m (in chainage and "
                "along the profile) and a thickness within the limits (up to {:.3f} m); BEFORE covers chainage {:.2f} to {:.2f} m{}",
                n, st.on_design, (2 * kFitRings - 0.5) * st.cell, prm.max_thickness_m, st.before_s_min + st.design.chainage_offset_m,
                st.before_s_max + st.design.chainage_offset_m,
                n > 0 ? fmt::format(", AFTER {:.2f} to {:.2f} m", st.after_s_min + st.design.chainage_offset_m, st.after_s_max + st.design.chainage_offset_m)
                      : std::string());
  }
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the folder: {}", out.string(), ec.message());
  Outputs result;
  nlohmann::json timings = {{"index_before_s", st.index_s}, {"locate_after_s", st.locate_s}, {"fit_s", st.fit_s}};
  auto t0 = ThicknessClock::now();

  // Colours: thickness - minimum in the deviation ramp (blue below the minimum, yellow to red above).
  const double lo = percentile(st.thickness, 1.0), hi = percentile(st.thickness, 99.0);
  const double m = prm.min_thickness_m;
  ColourRamp ramp{std::min(0.0, lo - m), std::max(1e-3, hi - m)};
  PointCloud cloud;
  cloud.unit = "m";
  cloud.points = st.pts;
  cloud.colors.resize(n);
  auto& th = cloud.scalars["thickness"];
  auto& ch = cloud.scalars["chainage_m"];
  auto& an = cloud.scalars["angle_deg"];
  th = st.thickness;
  ch.resize(n);
  an.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    cloud.colors[i] = ramp(static_cast<double>(st.thickness[i]) - m);
    ch[i] = static_cast<float>(static_cast<double>(st.loc[i].s) + st.design.chainage_offset_m);
    an[i] = st.loc[i].angle_deg;
  }
  std::vector<std::string> comments = {
      "lithoscan thickness: every AFTER point with a thickness; thickness = BEFORE's surface minus AFTER along the design normal (m)",
      fmt::format("colour ramp: blue below the minimum thickness {:.3f} m, yellow at it to red at {:.3f} m", m, m + ramp.max)};
  if (!prm.crs_wkt.empty()) comments.push_back("crs: " + prm.crs_wkt);
  {
    formats::PlyWriteOptions o;
    o.comments = comments;
    LITHOSCAN_TRY(formats::write_ply(out / "thickness.ply", cloud, o));
    result.files.push_back(out / "thickness.ply");
  }
  if (prm.write_las) {
    formats::LasWriteOptions o;
    o.comments = comments;
    o.crs_wkt = prm.crs_wkt;
    LITHOSCAN_TRY(formats::write_las(out / "thickness.las", cloud, o));
    result.files.push_back(out / "thickness.las");
  }
  if (prm.write_e57) {
    formats::E57WriteOptions o;
    o.name = "thickness";
    o.coordinate_metadata = prm.crs_wkt;
    LITHOSCAN_TRY(formats::write_e57(out / "thickness.e57", cloud, o));
    result.files.push_back(out / "thickness.e57");
  }
  timings["write_points_s"] = seconds_since(t0);
  tell("thickness", fmt::format("{} points", n));

  // Sections and areas.
  t0 = ThicknessClock::now();
  LiningCells cells(st.design, prm.cell_m, prm.section_step_m);
  struct StepStats {
    std::uint64_t points = 0;
    double sum = 0, min = 1e300, max = -1e300;
  };
  std::vector<StepStats> steps(static_cast<std::size_t>(cells.steps()));
  for (std::size_t i = 0; i < n; ++i) {
    const double s = static_cast<double>(st.loc[i].s), t = static_cast<double>(st.thickness[i]);
    cells.add(s, static_cast<double>(st.loc[i].u), t, m);
    auto& k = steps[static_cast<std::size_t>(std::clamp(static_cast<int>(std::floor(s / prm.section_step_m)), 0, cells.steps() - 1))];
    ++k.points;
    k.sum += t;
    k.min = std::min(k.min, t);
    k.max = std::max(k.max, t);
  }
  const auto areas = cells.areas();
  std::string csv = "chainage_start_m,chainage_end_m,points,min_thickness_m,mean_thickness_m,max_thickness_m,surface_m2,covered_m2,coverage_pct,"
                    "area_below_min_m2,below_min_pct\n";
  double covered_total = 0, below_total = 0, surface_total = 0;
  nlohmann::json worst = nullptr;
  for (int k = 0; k < cells.steps(); ++k) {
    const auto& a = areas[static_cast<std::size_t>(k)];
    const auto& p = steps[static_cast<std::size_t>(k)];
    const double c0 = k * prm.section_step_m + st.design.chainage_offset_m;
    const double c1 = std::min((k + 1) * prm.section_step_m, st.design.length()) + st.design.chainage_offset_m;
    covered_total += a.covered_m2;
    below_total += a.below_m2;
    surface_total += a.surface_m2;
    const auto num = [&](double v) { return p.points ? fmt::format("{:.4f}", v) : std::string(); };
    csv += fmt::format("{:.3f},{:.3f},{},{},{},{},{:.3f},{:.3f},{:.2f},{:.4f},{:.2f}\n", c0, c1, p.points, num(p.min), num(p.points ? p.sum / p.points : 0.0),
                       num(p.max), a.surface_m2, a.covered_m2, a.surface_m2 > 0 ? 100.0 * a.covered_m2 / a.surface_m2 : 0.0, a.below_m2,
                       a.covered_m2 > 0 ? 100.0 * a.below_m2 / a.covered_m2 : 0.0);
    if (p.points && (worst.is_null() || p.min < worst["min_thickness_m"].get<double>())) {
      worst = {{"chainage_start_m", c0}, {"chainage_end_m", c1}, {"min_thickness_m", p.min}};
    }
  }
  LITHOSCAN_TRY(write_file_atomic(out / "sections.csv", csv));
  result.files.push_back(out / "sections.csv");
  timings["sections_s"] = seconds_since(t0);

  // The map: the deviation map's grid and rendering, fed thickness - minimum.
  t0 = ThicknessClock::now();
  DeviationMap map(st.design, prm.map_pixel_m, prm.map_pixel_deg);
  for (std::size_t i = 0; i < n; ++i) {
    LocatedPoint p = st.loc[i];
    p.deviation = static_cast<float>(static_cast<double>(st.thickness[i]) - m);
    map.add(p);
  }
  MapLegend legend;
  legend.quantity = "THICKNESS";
  legend.above = m > 0 ? fmt::format(">= {:.3f} M", m) : std::string("> 0");
  legend.below = m > 0 ? fmt::format("< {:.3f} M MIN", m) : std::string("< 0");
  legend.offset = m;
  legend.signed_labels = false;
  auto png = map.render_png(ramp, fmt::format("LINING THICKNESS{}{}", st.design.name.empty() ? "" : ": " + st.design.name,
                                              m > 0 ? fmt::format(" (MINIMUM {:.3f} M)", m) : std::string()),
                            legend);
  if (!png) return fail(png.error());
  LITHOSCAN_TRY(write_file_atomic(out / "thickness-map.png", *png));
  result.files.push_back(out / "thickness-map.png");
  timings["map_s"] = seconds_since(t0);

  // Statistics.
  double sum = 0, sum2 = 0, tmin = 1e300, tmax = -1e300;
  std::uint64_t below_points = 0;
  for (float f : st.thickness) {
    const double t = static_cast<double>(f);
    sum += t;
    sum2 += t * t;
    tmin = std::min(tmin, t);
    tmax = std::max(tmax, t);
    below_points += t < m ? 1 : 0;
  }
  nlohmann::json report;
  report["format"] = "lithoscan-thickness-report";
  report["version"] = 1;
  report["unit"] = "m";
  report["software"] = {{"name", kProjectName}, {"version", kVersion}};
  report["input"] = prm.input.is_null() ? nlohmann::json::object() : prm.input;
  report["design"] = {{"source", st.design.source}, {"name", st.design.name}, {"length_m", st.design.length()},
                      {"chainage_at_start_m", st.design.chainage_offset_m}, {"surface_length_m", st.design.profile.surface_length()}};
  report["parameters"] = {{"min_thickness_m", m},
                          {"max_thickness_m", prm.max_thickness_m},
                          {"outside_tolerance_m", prm.outside_tolerance_m},
                          {"fit_radius_m", prm.fit_radius_m},
                          {"fit_window_max_m", (2 * kFitRings - 1 + 0.5) * prm.fit_radius_m},
                          {"min_fit_points", prm.min_fit_points},
                          {"before_filter_threshold_m", st.before_threshold},
                          {"after_filter_threshold_m", st.after_threshold},
                          {"section_step_m", prm.section_step_m},
                          {"cell_m", prm.cell_m},
                          {"method", "per AFTER point: deviation of a least-squares plane through the BEFORE points in a window of cells around "
                                     "the same (chainage, developed length), outliers of each cell dropped, minus the AFTER point's "
                                     "deviation, both along the design normal"}};
  report["counts"] = {{"before_input", st.before_counts.input},
                      {"before_on_design", st.before_counts.kept},
                      {"before_outliers_dropped", st.before_outliers},
                      {"after_input", st.consumed},
                      {"after_on_design", st.on_design},
                      {"after_without_before_support", st.no_support},
                      {"after_beyond_max_thickness", st.beyond_max},
                      {"after_outside_before", st.outside_before},
                      {"thickness_points", n}};
  report["thickness"] = {{"points", n},
                         {"min_m", tmin},
                         {"max_m", tmax},
                         {"mean_m", sum / static_cast<double>(n)},
                         {"rms_m", std::sqrt(sum2 / static_cast<double>(n))},
                         {"p01_m", lo},
                         {"p50_m", percentile(st.thickness, 50.0)},
                         {"p99_m", hi},
                         {"points_below_min", below_points}};
  report["areas_m2"] = {{"design_surface", surface_total}, {"covered", covered_total}, {"below_min", below_total},
                        {"below_min_pct_of_covered", covered_total > 0 ? 100.0 * below_total / covered_total : 0.0}};
  report["thinnest_section"] = worst;
  report["colour_limits_m"] = {{"min", m + ramp.min}, {"max", m + ramp.max}};
  report["map"] = {{"width_px", map.width()}, {"height_px", map.height()}, {"covered_px", map.covered()}};
  report["crs"] = prm.crs_wkt.empty() ? nlohmann::json(nullptr) : nlohmann::json{{"given", prm.crs_spec}, {"wkt", prm.crs_wkt}};
  if (!prm.georef.is_null()) report["georeference"] = prm.georef;

  if (!prm.truth_file.empty()) {
    t0 = ThicknessClock::now();
    auto truth = read_truth(prm.truth_file);
    if (!truth) return fail(truth.error());
    if (truth->label.size() != st.consumed || truth->thickness.size() != st.consumed) {
      return fail(Errc::invalid_argument, "--truth {}: {} points{}, AFTER {}: the truth must be the truth.ply of the AFTER scan (with a thickness)",
                  prm.truth_file.string(), truth->label.size(), truth->thickness.empty() ? " without a thickness" : "", st.consumed);
    }
    LiningCells true_cells(st.design, prm.cell_m, prm.section_step_m);
    double e1 = 0, e2 = 0, emax = 0;
    std::vector<float> abs_err;
    for (std::size_t i = 0; i < n; ++i) {
      const auto k = st.index[i];
      const float tt = truth->thickness[k];
      const auto lab = static_cast<std::size_t>(truth->label[k]);
      if (!std::isfinite(tt) || lab >= truth->label_names.size() || truth->label_names[lab] != "wall") continue;
      true_cells.add(static_cast<double>(st.loc[i].s), static_cast<double>(st.loc[i].u), static_cast<double>(tt), m);
      const double e = static_cast<double>(st.thickness[i]) - static_cast<double>(tt);
      e1 += e;
      e2 += e * e;
      emax = std::max(emax, std::fabs(e));
      abs_err.push_back(static_cast<float>(std::fabs(e)));
    }
    double true_below = 0;
    for (const auto& a : true_cells.areas()) true_below += a.below_m2;
    const double ne = static_cast<double>(abs_err.size());
    const double rms = ne > 0 ? std::sqrt(e2 / ne) : 0.0;
    nlohmann::json t = {{"file", prm.truth_file.string()},
                        {"points", abs_err.size()},
                        {"error_rms_m", rms},
                        {"error_mean_m", ne > 0 ? e1 / ne : 0.0},
                        {"error_p95_abs_m", percentile(abs_err, 95.0)},
                        {"error_max_abs_m", emax},
                        {"area_below_min_m2", true_below},
                        {"measured_area_below_min_m2", below_total}};
    if (truth->range_noise_m > 0) {
      t["range_noise_m"] = truth->range_noise_m;
      t["error_rms_over_range_noise"] = rms / truth->range_noise_m;
      t["targets"] = {{"rms_at_most_1_5_range_noise", rms <= 1.5 * truth->range_noise_m}};
    }
    report["truth"] = t;
    timings["truth_s"] = seconds_since(t0);
  }
  LITHOSCAN_TRY(report_parts::write_report(out, std::move(report), std::move(timings), result));
  log::get("tunnel")->debug("thickness: {} of {} AFTER points measured", n, st.consumed);
  return result;
}

}  // namespace lithoscan::processing::tunnel
