// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <cmath>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "lithoscan/processing/runner/step_options.hpp"

namespace lithoscan::processing {

void TracesOptions::add_to(CLI::App& app) {
  app_ = &app;
  app.add_option("--image-size", image_size, "Pixels along the longer side of the unwrapped maps")->capture_default_str();
  app.add_option("--rgf-sigma-s", sigma_s, "Rolling guidance filter: spatial sigma (pixels)")->capture_default_str();
  app.add_option("--rgf-sigma-r", sigma_r, "Rolling guidance filter: range sigma (image values in 0..1)")->capture_default_str();
  app.add_option("--rgf-iterations", iterations, "Rolling guidance filter: iterations, the Gaussian first")->capture_default_str();
  app.add_option("--canny-low", canny_low, "Texture map Canny low threshold (Sobel magnitude of the eq. 1 grey)")->capture_default_str();
  app.add_option("--canny-high", canny_high, "Texture map Canny high threshold (default: 2 x low)");
  app.add_option("--normal-low", normal_low, "Normal map Canny low threshold (eqs. 4-6 angle gradient, degrees)")->capture_default_str();
  app.add_option("--normal-high", normal_high, "Normal map Canny high threshold (default: 2 x low)");
  app.add_option("--scales", scales, "MSEdge pyramid levels as factors of the full size")->delimiter(',')->capture_default_str();
  app.add_option("--min-trace-length", min_length, "Drop chains shorter than this in 3D (m)")->capture_default_str();
  app.add_option("--overlap", overlap, "Drop a texture chain when more than this share of it lies next to normal chains")->capture_default_str();
  app.add_option("--fusion-radius", fusion_radius, "What 'next to' means in the fusion (pixels)")->capture_default_str();
  app.add_option("--border", border, "Ignore edges this close to the edge of the map (pixels)")->capture_default_str();
  app.add_option("--control", control, "Control points (x y z or name x y z per line): eq. 8 accuracy in report.json");
  app.add_option("--unwrap", unwrap, "auto (planar when near-planar, else LSCM), planar or lscm")->capture_default_str();
  app.add_option("--max-edge", max_edge, "Longest triangle edge of the cloud triangulation (m; 0 = 6 x the median edge)")->capture_default_str();
  app.add_flag("--geometry-only", geometry_only, "Use the normal map only, even when the input has colour");
  app.add_flag("--smooth-normals", smooth_normals, "Normal map from interpolated vertex normals instead of each face's normal");
}

Result<traces::TraceParams> TracesOptions::params() const {
  traces::TraceParams p;
  auto positive = [](double v, const char* flag) -> Result<void> {
    if (!(v > 0) || !std::isfinite(v)) return fail(Errc::invalid_argument, "{} {} must be a positive number", flag, v);
    return {};
  };
  LITHOSCAN_TRY(positive(sigma_s, "--rgf-sigma-s"));
  LITHOSCAN_TRY(positive(sigma_r, "--rgf-sigma-r"));
  LITHOSCAN_TRY(positive(canny_low, "--canny-low"));
  LITHOSCAN_TRY(positive(normal_low, "--normal-low"));
  if (iterations < 1 || iterations > 100) return fail(Errc::invalid_argument, "--rgf-iterations {} is out of range (1 to 100)", iterations);
  if (sigma_s > 100) return fail(Errc::invalid_argument, "--rgf-sigma-s {} is out of range (at most 100 pixels)", sigma_s);
  if (!(overlap >= 0 && overlap <= 1)) return fail(Errc::invalid_argument, "--overlap {} is out of range (0 to 1)", overlap);
  if (!(min_length >= 0)) return fail(Errc::invalid_argument, "--min-trace-length {} must not be negative", min_length);
  if (fusion_radius < 0 || fusion_radius > 50) return fail(Errc::invalid_argument, "--fusion-radius {} is out of range (0 to 50)", fusion_radius);
  if (border < 0 || border > 1000) return fail(Errc::invalid_argument, "--border {} is out of range (0 to 1000)", border);
  if (scales.empty()) return fail(Errc::invalid_argument, "--scales needs at least one scale");
  for (double s : scales) {
    if (!(s > 0 && s <= 1)) return fail(Errc::invalid_argument, "--scales: {} is not in (0, 1]", s);
  }
  const double chigh = app_ != nullptr && app_->count("--canny-high") ? canny_high : 2 * canny_low;
  const double nhigh = app_ != nullptr && app_->count("--normal-high") ? normal_high : 2 * normal_low;
  if (chigh < canny_low) return fail(Errc::invalid_argument, "--canny-high {} is below --canny-low {}", chigh, canny_low);
  if (nhigh < normal_low) return fail(Errc::invalid_argument, "--normal-high {} is below --normal-low {}", nhigh, normal_low);
  if (unwrap == "auto") p.unwrap.method = traces::UnwrapMethod::automatic;
  else if (unwrap == "planar") p.unwrap.method = traces::UnwrapMethod::planar;
  else if (unwrap == "lscm") p.unwrap.method = traces::UnwrapMethod::lscm;
  else return fail(Errc::invalid_argument, "--unwrap {}: expected auto, planar or lscm", unwrap);
  p.raster.image_size = image_size;
  p.rgf.sigma_s = sigma_s;
  p.rgf.sigma_r = sigma_r;
  p.rgf.iterations = iterations;
  p.texture_edges.low = canny_low;
  p.texture_edges.high = chigh;
  p.normal_edges.low = normal_low;
  p.normal_edges.high = nhigh;
  p.texture_edges.scales = p.normal_edges.scales = scales;
  p.texture_edges.border_px = p.normal_edges.border_px = border;
  p.min_trace_length_m = min_length;
  p.overlap = overlap;
  p.fusion_radius_px = fusion_radius;
  p.geometry_only = geometry_only;
  p.raster.flat_normals = !smooth_normals;
  p.triangulation.max_edge_m = max_edge;
  if (!control.empty()) {
    auto cps = traces::read_control_points(control);
    if (!cps) return fail(cps.error());
    p.control_points = std::move(*cps);
  }
  return p;
}

}  // namespace lithoscan::processing
