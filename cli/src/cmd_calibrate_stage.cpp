// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan calibrate-stage --profile P [--out FILE]: measures the stage-to-image calibration of the
// profile's xy stage (issue 21, hal/stage_calibration.hpp). It images a field, moves the stage by a
// small pattern (+-step along x and y, the four diagonals, and back to the start), registers each
// image against the first by 2D phase correlation (processing/stitch's phase_correlate on one-slice
// volumes), fits the 2 x 2 matrix image_um = M * stage_um by least squares and reports its rotation,
// flip, scale and the residual of every move. Refused: images without texture, a correlation too weak
// to trust, a fit whose residuals exceed --max-residual-px. The result goes to the file the stage's
// `calibration:` key names (or --out); every tile plan then applies it. docs/user-guide.md.
#include <array>
#include <cmath>
#include <cstdio>
#include <optional>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "common.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/hal/stage_calibration.hpp"
#include "lithoscan/processing/stitch.hpp"

namespace lithoscan::cli {
namespace {

namespace fs = std::filesystem;

struct CalibrateStageOptions {
  InstrumentOptions instrument;
  std::string out;
  std::string objective;
  double zoom = 1.0;           // the widest field: the longest moves for the same shift in pixels
  std::uint32_t format = 256;
  std::string channel = "fluorescence";
  double z_um = 10.0;
  double step_um = 0;          // 0: a fifth of the field
  double max_residual_px = 0.5;
  double min_correlation = 0.4;
  bool json = false;
  bool dry_run = false;
};

// One image of the pattern: where the stage was told to go, where it reports it went, and what the
// phase correlation found against the first image.
struct CalibrationMove {
  std::array<double, 2> offset{0, 0};    // commanded, relative to the start
  std::array<double, 2> stage{0, 0};     // reported displacement, um
  std::array<double, 2> shift_px{0, 0};  // measured field displacement, pixels
  double ncc = 0, peak = 0;
  std::array<double, 2> residual_px{0, 0};
};

processing::stitch::Volume calibration_volume(const Frame& f) {
  processing::stitch::Volume v(f.width(), f.height(), 1);
  if (f.pixel_type() == PixelType::u8) {
    const auto p = f.pixels8();
    for (std::size_t i = 0; i < p.size(); ++i) v.v[i] = static_cast<float>(p[i]);
  } else {
    const auto p = f.pixels16();
    for (std::size_t i = 0; i < p.size(); ++i) v.v[i] = static_cast<float>(p[i]);
  }
  return v;
}

// The stage's entry in the profile file (for its `calibration:` key), when the profile is a file.
std::optional<ConfigNode> calibration_stage_entry(const std::string& profile, const std::string& stage) {
  if (profile.empty()) return std::nullopt;
  auto doc = load_config_file(profile);
  if (!doc) return std::nullopt;
  auto devices = doc->child("devices");
  if (!devices) return std::nullopt;
  auto entries = devices->elements();
  if (!entries) return std::nullopt;
  for (const auto& e : *entries) {
    if (e.get_or<std::string>("name", "").value_or("") == stage) return e;
  }
  return std::nullopt;
}

int run_calibrate_stage(const CalibrateStageOptions& o) {
  auto bad = [](std::string message) { return report(Error{Errc::invalid_argument, std::move(message)}); };
  auto inst = open_instrument(o.instrument);
  if (!inst) return report(inst.error());
  if (!inst->microscope) return bad(fmt::format("{}: the instrument is not a confocal microscope (no scan head)", inst->source));
  hal::ConfocalMicroscope& scope = *inst->microscope;
  hal::XyStage* stage = scope.stage();
  if (stage == nullptr) return bad(fmt::format("{}: the profile has no xy_stage device to calibrate", inst->source));

  // Where the result goes: --out, else the file the stage's `calibration:` key names.
  const auto entry = calibration_stage_entry(o.instrument.profile, stage->name());
  fs::path destination = o.out;
  if (destination.empty() && entry) {
    if (auto named = hal::profile_calibration_file(*entry)) destination = *named;
  }
  if (destination.empty() && !o.dry_run) {
    return bad(fmt::format("{}: the xy stage '{}' names no calibration file: add `calibration: stage-calibration.yaml` to its entry "
                           "in the profile (the file is then written there and read at every start), or give --out FILE",
                           o.instrument.profile.empty() ? std::string("the built-in profile") : o.instrument.profile, stage->name()));
  }

  hal::MicroscopeSettings settings;
  if (!o.objective.empty()) settings.objective = o.objective;
  settings.zoom = o.zoom;
  settings.format_x = settings.format_y = o.format;
  settings.channels = {o.channel};
  auto vs = scope.apply(settings, o.z_um, o.z_um, 1.0);
  if (!vs) return report(vs.error());
  const double px = vs->pixel_size_um, py = vs->pixel_size_y_um;
  const double field = std::min(px * o.format, py * o.format);
  const double step = o.step_um > 0 ? o.step_um : 0.2 * field;
  if (step > 0.3 * field) {
    return bad(fmt::format("--step-um {:g}: the field is {:.1f} um; a step of more than 0.3 of it leaves too little overlap to register",
                           step, field));
  }
  if (step / std::max(px, py) < 8.0) {
    return bad(fmt::format("--step-um {:g} is {:.1f} pixels ({:.3f} um each): give at least 8 pixels, or the angle is not resolved",
                           step, step / std::max(px, py), std::max(px, py)));
  }

  // The pattern around the start: +-x, +-y, the four diagonals, and back to the start.
  const auto start = stage->position_um();
  const std::array<std::array<double, 2>, 10> pattern{{{0, 0}, {1, 0}, {-1, 0}, {0, 1}, {0, -1}, {1, 1}, {-1, -1}, {1, -1}, {-1, 1}, {0, 0}}};
  for (const auto& p : pattern) {
    if (auto ok = stage->check_position(start.first + step * p[0], start.second + step * p[1]); !ok) {
      return bad(fmt::format("the pattern of +-{:g} um around the stage position ({:g}, {:g}) um leaves the travel: {}", step, start.first,
                             start.second, ok.error().message));
    }
  }
  processing::stitch::CorrelationOptions co;
  co.max_shift = {0.45 * o.format, 0.45 * o.format, 0};
  std::optional<processing::stitch::Volume> reference;
  std::vector<CalibrationMove> moves;
  const std::vector<std::string> channels{o.channel};
  for (std::size_t i = 0; i < pattern.size(); ++i) {
    const double tx = start.first + step * pattern[i][0], ty = start.second + step * pattern[i][1];
    if (auto r = stage->move_to(tx, ty); !r) return report(r.error().with_context("calibrate-stage"));
    const auto at = stage->position_um();
    auto frames = scope.acquire_slice(static_cast<std::int32_t>(i), o.z_um, channels);
    if (!frames) return report(frames.error().with_context(fmt::format("calibrate-stage: image {} at ({:g}, {:g}) um", i, tx, ty)));
    auto volume = calibration_volume(frames->front());
    if (!reference) {
      reference = std::move(volume);
      continue;
    }
    const auto est = processing::stitch::phase_correlate(*reference, volume, co);
    if (!est.textured) {
      (void)stage->move_to(start.first, start.second);
      return report(Error{Errc::corrupted_data, fmt::format("calibrate-stage: the {} images have no texture to register (a flat field at z = {:g} "
                                                       "um): focus on the sample, pick another --channel or --z-um, or move to a "
                                                       "structured area", o.channel, o.z_um)});
    }
    if (est.ncc < o.min_correlation) {
      (void)stage->move_to(start.first, start.second);
      return report(Error{Errc::corrupted_data, fmt::format("calibrate-stage: image {} (stage move ({:+g}, {:+g}) um) correlates {:.2f} with the "
                                                       "first, below --min-correlation {:g}: the field moved further than the search "
                                                       "({:.0f} px), or the sample moved; try a smaller --step-um",
                                                       i, step * pattern[i][0], step * pattern[i][1], est.ncc, o.min_correlation,
                                                       co.max_shift[0])});
    }
    CalibrationMove m;
    m.offset = {step * pattern[i][0], step * pattern[i][1]};
    m.stage = {at.first - start.first, at.second - start.second};
    m.shift_px = {est.shift[0], est.shift[1]};
    m.ncc = est.ncc;
    m.peak = est.peak;
    moves.push_back(m);
  }
  if (auto r = stage->move_to(start.first, start.second); !r) return report(r.error().with_context("calibrate-stage: back to the start"));

  // Least squares, one row of M at a time: minimise sum (M_r . d_i - u_ir)^2 (u in um).
  double a00 = 0, a01 = 0, a11 = 0, b[2][2] = {{0, 0}, {0, 0}};
  for (const auto& m : moves) {
    const double u[2] = {m.shift_px[0] * px, m.shift_px[1] * py};
    a00 += m.stage[0] * m.stage[0], a01 += m.stage[0] * m.stage[1], a11 += m.stage[1] * m.stage[1];
    for (int r = 0; r < 2; ++r) b[r][0] += u[r] * m.stage[0], b[r][1] += u[r] * m.stage[1];
  }
  const double det = a00 * a11 - a01 * a01;
  if (!(std::fabs(det) > 1e-9 * (a00 * a11 + 1e-300))) {
    return report(Error{Errc::hardware_fault, "calibrate-stage: the stage moves do not span both axes (did the stage move?)"});
  }
  hal::StageCalibration cal;
  for (int r = 0; r < 2; ++r) {
    cal.m[static_cast<std::size_t>(2 * r)] = (a11 * b[r][0] - a01 * b[r][1]) / det;
    cal.m[static_cast<std::size_t>(2 * r + 1)] = (-a01 * b[r][0] + a00 * b[r][1]) / det;
  }
  double sum2 = 0, worst = 0;
  std::size_t worst_at = 0;
  for (std::size_t i = 0; i < moves.size(); ++i) {
    auto& m = moves[i];
    const auto predicted = cal.to_image(m.stage[0], m.stage[1]);
    m.residual_px = {m.shift_px[0] - predicted[0] / px, m.shift_px[1] - predicted[1] / py};
    const double e = std::hypot(m.residual_px[0], m.residual_px[1]);
    sum2 += e * e;
    if (e > worst) worst = e, worst_at = i;
  }
  const double rms = std::sqrt(sum2 / static_cast<double>(moves.size()));
  const auto d = hal::decompose(cal);

  nlohmann::json report_json{{"stage", stage->name()},
                             {"profile", inst->source},
                             {"pixel_size_um", {px, py}},
                             {"step_um", step},
                             {"start_um", {start.first, start.second}},
                             {"matrix", {{cal.m[0], cal.m[1]}, {cal.m[2], cal.m[3]}}},
                             {"rotation_deg", d.rotation_deg},
                             {"flip", d.flip ? "y" : "none"},
                             {"scale", d.scale},
                             {"scale_xy", {d.scale_x, d.scale_y}},
                             {"skew_deg", d.skew_deg},
                             {"rms_residual_px", rms},
                             {"max_residual_px", worst}};
  nlohmann::json jm = nlohmann::json::array();
  for (const auto& m : moves) {
    jm.push_back({{"offset_um", m.offset}, {"stage_um", m.stage}, {"shift_px", m.shift_px}, {"ncc", m.ncc}, {"residual_px", m.residual_px}});
  }
  report_json["moves"] = jm;
  if (!o.json) {
    fmt::print("Stage '{}' on {}: {} moves of {:.1f} um ({:.1f} px of {:.3f} um)\n", stage->name(), inst->source, moves.size(), step,
               step / px, px);
    fmt::print("  {:>18}  {:>18}  {:>6}  {:>16}\n", "stage move (um)", "image shift (px)", "ncc", "residual (px)");
    for (const auto& m : moves) {
      fmt::print("  ({:+7.2f}, {:+7.2f})  ({:+7.2f}, {:+7.2f})  {:6.3f}  ({:+6.3f}, {:+6.3f})\n", m.stage[0], m.stage[1], m.shift_px[0],
                 m.shift_px[1], m.ncc, m.residual_px[0], m.residual_px[1]);
    }
    fmt::print("Matrix (image um = M x stage um): [[{:.6f}, {:.6f}], [{:.6f}, {:.6f}]]\n", cal.m[0], cal.m[1], cal.m[2], cal.m[3]);
    fmt::print("Rotation {:.3f} deg, flip {}, scale {:.5f} (x {:.5f}, y {:.5f}), skew {:.3f} deg; residual rms {:.3f} px, max {:.3f} px\n",
               d.rotation_deg, d.flip ? "y" : "none", d.scale, d.scale_x, d.scale_y, d.skew_deg, rms, worst);
  } else {
    fmt::print("{}\n", report_json.dump(2));
  }
  if (worst > o.max_residual_px) {
    return report(Error{Errc::hardware_fault,
                        fmt::format("calibrate-stage: the fit is bad: move {} leaves a residual of {:.2f} px (limit --max-residual-px {:g}; "
                                    "rms {:.2f} px): the stage does not move linearly (backlash, slipping, a loose sample) or the "
                                    "registration locked on repeated texture; nothing was written", worst_at + 1, worst,
                                    o.max_residual_px, rms)});
  }
  std::fflush(stdout);
  if (o.dry_run) return kExitOk;
  std::string extra = fmt::format("stage: {}\nprofile: {}\npixel_size_um: [{:.6g}, {:.6g}]\nstep_um: {:.6g}\nmoves: {}\n"
                                  "rms_residual_px: {:.4f}\nmax_residual_px: {:.4f}\n",
                                  nlohmann::json(stage->name()).dump(), nlohmann::json(inst->source).dump(), px, py, step, moves.size(),
                                  rms, worst);
  cal.source = destination.string();
  if (auto r = write_file_atomic(destination, hal::stage_calibration_yaml(cal, extra)); !r) return report(r.error());
  fmt::print(stderr, "Wrote {}{}\n", destination.string(),
             entry && hal::profile_calibration_file(*entry) == destination ? "" : " (name it in the stage's `calibration:` key of the profile)");
  return kExitOk;
}

const RegisterCommand registered_calibrate_stage([](CLI::App& app, int& exit_code) {
  auto o = std::make_shared<CalibrateStageOptions>();
  auto* cmd = app.add_subcommand("calibrate-stage", "Measure the xy stage's rotation, flips and scale against the image axes (tile plans apply it)");
  o->instrument.add_to(*cmd);
  cmd->add_option("--out", o->out, "Write the calibration here (default: the file the stage's `calibration:` key names)");
  cmd->add_option("--objective", o->objective, "Objective to image with (default: the profile's 20x)");
  cmd->add_option("--zoom", o->zoom, "Scan zoom (default 1)")->check(CLI::PositiveNumber);
  cmd->add_option("--format", o->format, "Image format, pixels square (default 256)")->check(CLI::Range(64u, 2048u));
  cmd->add_option("--channel", o->channel, "Detector channel to register (default fluorescence)");
  cmd->add_option("--z-um", o->z_um, "Focus position of the images (default 10)");
  cmd->add_option("--step-um", o->step_um, "Stage step of the pattern (default: a fifth of the field)")->check(CLI::PositiveNumber);
  cmd->add_option("--max-residual-px", o->max_residual_px, "Refuse the fit when a move's residual exceeds this (default 0.5)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--min-correlation", o->min_correlation, "Refuse an image that correlates less with the first (default 0.4)")
      ->check(CLI::Range(0.0, 1.0));
  cmd->add_flag("--json", o->json, "Print the fit as JSON");
  cmd->add_flag("--dry-run", o->dry_run, "Measure and print, write nothing");
  cmd->callback([o, &exit_code] { exit_code = run_calibrate_stage(*o); });
});

}  // namespace
}  // namespace lithoscan::cli
