// SPDX-License-Identifier: GPL-3.0-or-later
// Pores vs matrix, slice by slice, for a z-stack whose brightness changes with depth (attenuation,
// bleaching) and across the field (vignetting), over a matrix whose own level changes from grain to grain.
// The segmenter turns each preprocessed slice into a field and an iso level: the pore surface is where
// the field crosses the level, so marching cubes can place it with sub-voxel interpolation.
//
// Method `adaptive` (the default) is a local two-level normalisation: with F(x, y) the level of pore
// interiors (a smooth quadratic surface fitted per slice to tile medians, carried over from slice to slice)
// and B(x, y) the level of the matrix around each pixel (a masked local mean), the field is the pore
// occupancy g = (I - B) / (F - B), 0 in matrix, 1 inside pores, and the surface is g = 0.5: the half-way
// level of a blurred edge, wherever the edge is and however bright. `threshold` uses a given value on
// the preprocessed intensity; `global_otsu` is one Otsu threshold over the whole stack (the baseline, which
// needs every slice first). Pores are bright (resin in fluorescence) unless `pores_bright` is false (CT).
//
// Threads: one Segmenter per stack; next() is called from one thread in slice order.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lithoscan/processing/image.hpp"

namespace lithoscan::processing::image {

enum class SegmentMethod : std::uint8_t { adaptive, threshold, global_otsu };

std::string_view segment_method_name(SegmentMethod m) noexcept;
Result<SegmentMethod> parse_segment_method(std::string_view name);

struct SegmentParams {
  SegmentMethod method = SegmentMethod::adaptive;
  double threshold = 0.0;    // method threshold: in preprocessed units (DN, or 0..255 after equalization)
  bool pores_bright = true;  // false: pores are the dark phase (micro-CT)
  double level = 0.5;        // adaptive: the occupancy of the surface (half-way between matrix and pore)
  int tiles = 16;            // adaptive: tiles per side for the pore-level fit
  int matrix_window = 0;     // adaptive: side of the local matrix window in px (0: 2 * (width / 32) + 1)
  double min_separation = 4.0;  // adaptive: (F - B) / sigma(matrix) below this = no pores in the slice
  double min_coherence = 0.4;   // adaptive: share of bright pixels with a bright neighbour below this = noise
  double carry = 0.5;        // adaptive: weight of the previous slice's pore-level fit (0 = none)
  double full_scale = 255.0; // largest preprocessed value (255 for 8-bit data or after equalization)
  // adaptive: deep slices are dim and noisy; where the occupancy's noise in the matrix (robust sigma) is above
  // max_noise, the field is smoothed in-plane so that noise does not turn into surfaces: `gaussian` (the
  // default), by the Gaussian that divides it by exactly noise / max_noise (at most by max_smoothing);
  // `box`, by a box of the smallest odd size that brings it down (up to max_smoothing px; a 3 px box
  // already divides white noise by 3, where 1.2 would do, and thin fractures vanish). BENCHMARKS.md
  // "A z window that widens with the noise" measures both.
  enum class Smoothing { box, gaussian };
  Smoothing smoothing = Smoothing::gaussian;
  double max_noise = 0.065;
  int max_smoothing = 9;
};

// The output of one slice: values and the iso level of the pore surface (inside = value > iso).
struct SegmentedSlice {
  FloatImage field;
  float iso = 0.5f;
  bool pores_found = true;   // adaptive: false when the slice showed no pore contrast (field all matrix)
  double pore_level = 0.0;   // adaptive: mean F over the slice (preprocessed units)
  double matrix_level = 0.0; // adaptive: mean B over the slice
};

class Segmenter {
 public:
  explicit Segmenter(SegmentParams params) : params_(params) {}

  // The field of the next slice. global_otsu cannot decide per slice: it returns the (sign-adjusted)
  // intensity with iso NaN; call set_global_threshold() once every slice is known.
  SegmentedSlice next(FloatImage slice);

  // global_otsu: the stack's threshold from the histogram accumulated by next() (sign-adjusted units).
  [[nodiscard]] double global_threshold() const;

  // Per-slice diagnostics for report.json (pore and matrix levels, slices without pores).
  [[nodiscard]] nlohmann::json summary() const;
  // The occupancy's noise in the matrix of the last slice (adaptive; before its in-plane smoothing).
  [[nodiscard]] double last_noise() const noexcept { return noise_levels_.empty() ? 0.0 : noise_levels_.back(); }

 private:
  SegmentedSlice adaptive(const FloatImage& slice);

  SegmentParams params_;
  std::optional<std::array<double, 6>> pore_fit_;   // previous slice's F(x, y) coefficients
  std::vector<double> pore_levels_, matrix_levels_, noise_levels_, coherence_;
  std::vector<double> smoothing_;
  std::uint32_t slices_ = 0, no_pore_slices_ = 0;
  // global_otsu: histogram of every value over [0, full_scale] (sign-adjusted).
  std::vector<double> hist_;
};

// Thin bright structures (micro-fractures a few micrometres wide, blurred by the PSF) never reach the pore
// level: their blurred occupancy peaks below 1, and below 0.5 the half-way surface vanishes. The boost
// rescales the occupancy by its local peak P (the maximum within `radius_xy` px and `radius_z` slices):
// g' = g / s(P), s = 1 where P >= full_peak (pores keep the half-way level), s = P where
// min_peak <= P <= thin_peak (the surface of a thin structure sits at half its maximum), blended in
// between, and back to 1 as P falls to 0 (noise in the matrix is not amplified). Only thin structures are
// boosted: with M the mean occupancy over the same window, the boost fades out as M / P rises from
// thin_share to plateau_share (a bright mineral grain is a plateau, a fracture is not).
// Streaming with a delay of radius_z slices: push() returns the slices that are complete, flush() the rest.
struct BoostParams {
  int radius_xy = 2;   // px
  int radius_z = 2;    // slices
  double min_peak = 0.3, thin_peak = 0.6, full_peak = 0.85;
  double thin_share = 0.35, plateau_share = 0.6;
};

class ThinStructureBoost {
 public:
  explicit ThinStructureBoost(BoostParams p) : p_(p) {}
  std::vector<FloatImage> push(FloatImage occupancy);
  std::vector<FloatImage> flush();
  [[nodiscard]] static double scale_of(double peak, const BoostParams& p);

 private:
  FloatImage finish_front();
  BoostParams p_;
  std::vector<FloatImage> fields_, maxed_, summed_;  // the window of slices, their in-plane maxima and sums
  std::size_t emitted_ = 0, pushed_ = 0;
};

}  // namespace lithoscan::processing::image
