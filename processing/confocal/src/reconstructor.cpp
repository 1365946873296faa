// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <future>
#include <limits>
#include <optional>
#include <thread>

#include <malloc.h>

#include <fmt/format.h>

#include "lithoscan/core/bounded_queue.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/core/memory.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/formats/png.hpp"
#include "lithoscan/models/pore_model.hpp"
#include "lithoscan/processing/confocal.hpp"
#include "lithoscan/processing/marching_cubes.hpp"
#include "lithoscan/core/clock.hpp"
#include "lithoscan/processing/mesh/decimate.hpp"

namespace lithoscan::processing::confocal {
namespace {

using Clock = std::chrono::steady_clock;

constexpr std::size_t kHistBins = 4096;
constexpr const char* kFrame =
    "stack: x = column * PhysicalSizeX, y = row * PhysicalSizeY, z = slice * PhysicalSizeZ, origin at the centre of voxel (0,0,0)";

std::string_view optimizer_name(Optimizer o) { return o == Optimizer::energy ? "energy" : "remesh"; }

}  // namespace

std::string_view surface_method_name(SurfaceMethod m) noexcept { return m == SurfaceMethod::mc ? "mc" : "gp3"; }

Result<SurfaceMethod> parse_surface_method(std::string_view name) {
  if (name == "mc") return SurfaceMethod::mc;
  if (name == "gp3") return SurfaceMethod::gp3;
  return fail(Errc::invalid_argument, "--method {}: unknown (allowed: gp3, mc)", name);
}

nlohmann::json ReconstructParams::to_json() const {
  nlohmann::json j;
  if (voxel) j["voxel_size_um"] = {voxel->x_um, voxel->y_um, voxel->z_um};
  j["preprocess"] = {{"grayscale", "ITU-R BT.601 luma for RGB input (the reader); grey input unchanged"},
                     {"equalize_eq1", preprocess.equalize},
                     {"clahe", preprocess.clahe},
                     {"clahe_clip_limit", preprocess.clahe_params.clip_limit},
                     {"clahe_tiles", preprocess.clahe_params.tiles},
                     {"mean_filter_size", preprocess.mean_size},
                     {"z_mean_slices", z_mean},
                     {"z_mean_max_slices", segment.method == image::SegmentMethod::adaptive ? std::max(z_mean, z_mean_max) : z_mean},
                     {"z_noise", z_noise}};
  j["segmentation"] = {{"method", image::segment_method_name(segment.method)},
                       {"pores", segment.pores_bright ? "bright" : "dark"},
                       {"threshold", segment.threshold},
                       {"level", segment.level},
                       {"tiles", segment.tiles},
                       {"matrix_window_px", segment.matrix_window},
                       {"min_separation", segment.min_separation},
                       {"carry", segment.carry}};
  j["thin_structure_boost"] = boost && segment.method == image::SegmentMethod::adaptive;
  if (boost) {
    j["boost"] = {{"radius_um", boost_radius_um}, {"radius_z_um", boost_radius_z_um}, {"min_peak", boost_params.min_peak},
                  {"thin_peak", boost_params.thin_peak}, {"full_peak", boost_params.full_peak}};
  }
  j["method"] = surface_method_name(method);
  if (method == SurfaceMethod::gp3) j["gp3"] = gp3.to_json();
  j["min_component_faces"] = min_component_faces;
  j["hole_fill"] = hole_fill;
  if (hole_fill) {
    j["holes"] = holes.to_json();
    j["holes"]["max_diameter_voxels"] = hole_max_diameter_voxels;
  }
  j["subdivide"] = subdivide;
  if (subdivide) j["subdivision"] = {{"iterations", subdivide_iterations}, {"scope", subdivide_scope == SubdivideScope::patches ? "patches" : "whole"}};
  j["optimize"] = optimize;
  if (optimize) {
    j["optimizer"] = optimizer_name(optimizer);
    if (optimizer == Optimizer::energy) {
      j["optimization"] = optimize_params.to_json();
    } else {
      j["optimization"] = {{"target_edge_um", remesh_edge_um}, {"iterations", remesh_iterations}};
    }
  }
  j["decimate"] = decimate;
  if (decimate) j["decimation_tolerance_voxels"] = decimate_tolerance_voxels;
  j["texture"] = texture;
  j["texture_offset_voxels"] = texture_offset_voxels;
  if (truth) j["truth"] = truth->string();
  j["tau_um"] = metrics.tau_um;
  return j;
}

struct StackReconstructor::State {
  std::uint32_t width = 0, height = 0, slices = 0;
  PixelType type = PixelType::u8;
  double full_scale = 255.0;
  VoxelSize voxel{};
  bool voxel_known = false;
  double first_z = 0.0;
  std::unique_ptr<image::Segmenter> segmenter;
  std::unique_ptr<image::ThinStructureBoost> boost;
  std::unique_ptr<image::ZMean> zmean;
  std::vector<int> z_sizes;                             // the z window of each segmented slice
  double z_last_noise = 0.0;                            // the noise of the slice before, and its window
  int z_last_size = 0;
  nlohmann::json z_steps = nlohmann::json::array();     // each widening: slice, windows, noise ratio measured and expected
  std::optional<std::uint32_t> z_stopped;               // the slice where a widening did not lower the noise
  std::unique_ptr<mesh::StreamingMarchingCubes> mc;
  std::unique_ptr<mesh::StreamingOptimizer> opt;        // eq. 8 slab by slab (mc with the energy optimiser)
  mesh::Components components;                          // the faces so far, joined as they come
  std::size_t joined_faces = 0;
  std::vector<std::array<std::size_t, 2>> marks;       // (vertices, faces) after each slice given to the marching cubes
  std::ptrdiff_t block_end = -1;                        // marks index the optimised vertices end at (-1: none yet)
  std::size_t block_slabs = 2;                          // slabs per optimised block
  std::vector<image::FloatImage> waiting;   // fields not yet polygonised (global Otsu, or the voxel not yet known)
  float iso = 0.5f;
  FrameStore raw;                           // for the texture (in blocks of their own: see FrameStore)
  std::vector<std::uint64_t> hist = std::vector<std::uint64_t>(kHistBins, 0);
  std::uint64_t voxels = 0, zeros = 0, saturated = 0;
  double vmin = std::numeric_limits<double>::infinity(), vmax = -std::numeric_limits<double>::infinity();
  image::PreprocessTimes pre;
  double segment_s = 0.0, mc_s = 0.0, consume_s = 0.0, consume_max_s = 0.0;
  // The surface side (marching cubes and the streaming optimiser) runs on its own thread, fed the segmented
  // fields through a bounded queue, so that segmenting slice k + 1 overlaps polygonising and optimising
  // slice k. The queue is short: what is still queued when the last slice is in is done in finish().
  // Only that thread touches mc, opt, components, joined_faces, marks, block_end and block_slabs until
  // finish() joins it; mc_s, mesh_max_s and mesh_slices are its own timings, read after the join.
  BoundedQueue<image::FloatImage> mesh_jobs{2};
  std::atomic<bool> mesh_stop{false}, mesh_failed{false};
  std::exception_ptr mesh_error;
  double mesh_max_s = 0.0;
  std::uint32_t mesh_slices = 0;
  std::thread mesh_worker;  // last: started after every member it uses exists
  State() = default;
  State(const State&) = delete;
  State& operator=(const State&) = delete;
  ~State() { stop_mesh_worker(true); }
  // Ends the surface thread: `abandon` drops what is still queued (a reset or an abandoned run); otherwise
  // the thread first polygonises everything queued.
  void stop_mesh_worker(bool abandon) {
    if (abandon) mesh_stop = true;
    mesh_jobs.close();
    if (mesh_worker.joinable()) mesh_worker.join();
  }
};

Error StackReconstructor::mesh_failure(const State& s) {
  try {
    if (s.mesh_error) std::rethrow_exception(s.mesh_error);
  } catch (const std::bad_alloc&) {
    return Error{Errc::resource_exhausted, "the surface thread ran out of memory"};
  } catch (const std::exception& e) {
    return Error{Errc::internal, fmt::format("the surface thread failed: {}", e.what())};
  }
  return Error{Errc::internal, "the surface thread failed"};
}

StackReconstructor::StackReconstructor(ReconstructParams params) : params_(std::move(params)), state_(std::make_unique<State>()) {
  if (!params_.live_preview.file.empty() && params_.live_preview.every_slices > 0) {
    auto lp = params_.live_preview;
    lp.slices_planned = params_.expected_slices;
    lp.texture_offset_voxels = params_.texture_offset_voxels;
    lp.colours = params_.texture;
    live_preview_ = std::make_unique<LivePreview>(std::move(lp));
  }
}
StackReconstructor::~StackReconstructor() = default;

std::uint32_t StackReconstructor::slices() const noexcept { return state_->slices; }

void StackReconstructor::segment_and_feed(image::FloatImage filtered) {
  State& s = *state_;
  const auto t_seg = Clock::now();
  image::SegmentedSlice seg = s.segmenter->next(std::move(filtered));
  s.iso = seg.iso;
  s.z_sizes.push_back(s.zmean->size());
  adapt_z_window(s);
  if (s.boost) {
    auto ready = s.boost->push(std::move(seg.field));
    s.segment_s += seconds_since(t_seg);
    for (auto& r : ready) feed(std::move(r));
  } else {
    s.segment_s += seconds_since(t_seg);
    feed(std::move(seg.field));
  }
}

void StackReconstructor::adapt_z_window(State& s) const {
  const int zmax = std::max(params_.z_mean, params_.z_mean_max);
  if (zmax <= params_.z_mean || params_.segment.method != image::SegmentMethod::adaptive || !(params_.z_noise > 0)) return;
  const double noise = s.segmenter->last_noise();
  const int used = s.zmean->size();  // the window of the slice just segmented
  // White noise falls as 1 / sqrt(window). Where a wider window did not lower the noise by at least half
  // that (in log terms), the noise is not independent from slice to slice, or the structures are thin
  // along z and lose their contrast: the window goes back to z_mean for the rest of the stack.
  if (!s.z_stopped && s.z_last_size > 0 && used > s.z_last_size && s.z_last_noise > 0) {
    const double expected = std::sqrt(static_cast<double>(s.z_last_size) / used);
    const double ratio = noise / s.z_last_noise;
    s.z_steps.push_back({{"slice", s.z_sizes.size() - 1}, {"from", s.z_last_size}, {"to", used},
                         {"noise_ratio", std::round(ratio * 1000.0) / 1000.0}, {"expected", std::round(expected * 1000.0) / 1000.0}});
    if (ratio > std::sqrt(expected)) s.z_stopped = static_cast<std::uint32_t>(s.z_sizes.size() - 1);
  }
  s.z_last_noise = noise;
  s.z_last_size = used;
  if (s.z_stopped) {
    s.zmean->set_size(params_.z_mean);
    return;
  }
  // The noise of one slice, then the smallest window that brings it to the target.
  const double single = noise * std::sqrt(static_cast<double>(used));
  int k = std::max(1, params_.z_mean);
  while (k < zmax && single / std::sqrt(static_cast<double>(k)) > params_.z_noise) k += 2;
  s.zmean->set_size(std::min(k, zmax));
}

void StackReconstructor::feed(image::FloatImage field) {
  State& s = *state_;
  if (params_.segment.method == image::SegmentMethod::global_otsu || !s.voxel_known) {
    s.waiting.push_back(std::move(field));
    return;
  }
  if (!s.mesh_worker.joinable()) {
    s.mesh_worker = std::thread([this, &s, iso = s.iso] { mesh_worker_loop(s, iso); });
  }
  // Back-pressure: wait while the surface thread is behind; it only stops early on an error, which the
  // next consume() or finish() reports.
  while (!s.mesh_failed) {
    if (s.mesh_jobs.push(std::move(field), std::chrono::milliseconds(200)) != QueueStatus::timeout) break;
  }
}

void StackReconstructor::mesh_worker_loop(State& s, float iso) {
  try {
    auto t = Clock::now();
    start_surface(s, iso);
    s.mc_s += seconds_since(t);
    image::FloatImage field;
    while (!s.mesh_stop) {
      const auto status = s.mesh_jobs.pop(field, std::chrono::milliseconds(200));
      if (status == QueueStatus::closed) break;
      if (status == QueueStatus::timeout || s.mesh_stop) continue;
      t = Clock::now();
      add_to_surface(s, std::move(field.pixels));
      const double dt = seconds_since(t);
      s.mc_s += dt;
      s.mesh_max_s = std::max(s.mesh_max_s, dt);
      ++s.mesh_slices;
    }
  } catch (...) {
    s.mesh_error = std::current_exception();
    s.mesh_failed = true;
    s.mesh_jobs.close();
  }
}

void StackReconstructor::start_surface(State& s, float iso) {
  s.mc = std::make_unique<mesh::StreamingMarchingCubes>(s.width, s.height, s.voxel, iso);
  if (params_.optimize && params_.optimizer == Optimizer::energy && params_.method == SurfaceMethod::mc) {
    s.opt = std::make_unique<mesh::StreamingOptimizer>(params_.optimize_params, true);
  }
  if (live_preview_) live_preview_->begin(s.width, s.height, s.voxel);
  for (auto& w : s.waiting) add_to_surface(s, std::move(w.pixels));
  s.waiting.clear();
}

void StackReconstructor::add_to_surface(State& s, std::vector<float> field) {
  s.mc->add_slice(std::move(field));
  const auto& m = s.mc->mesh();
  // Once 16 slabs are in, room for the whole stack at twice their rate, instead of growing by doubling
  // (397 x 1024 x 1024: 167 k -> 153 k page faults, peak 1.72 -> 1.68 GB; BENCHMARKS.md). Pages beyond
  // what is used are never touched, so a generous reservation costs address space only.
  constexpr std::uint32_t kEstimateAfter = 17;
  if (s.mc->slices() == kEstimateAfter && params_.expected_slices > kEstimateAfter) {
    const double per_slab = 2.0 * static_cast<double>(params_.expected_slices - 1) / (kEstimateAfter - 1);
    s.mc->reserve(static_cast<std::size_t>(per_slab * static_cast<double>(m.vertices.size())),
                  static_cast<std::size_t>(per_slab * static_cast<double>(m.faces.size())));
  }
  s.components.add_faces(m, s.joined_faces, m.faces.size());
  s.joined_faces = m.faces.size();
  optimize_streamed(s, false);
  if (live_preview_) live_preview_->after_slab(m, s.mc->slices());
}

// After each slice given to the marching cubes. The slab made by slice k + 1 (marks index k) has the
// vertices [marks[k - 1].V, marks[k].V) and the faces [marks[k - 1].F, marks[k].F); a slab's vertices have
// all their faces once the next slab is there. Every `block_slabs` slabs the finished vertices since the
// last block are optimised together: a block some lateral voxels thick lets a vertex move with most of its
// neighbours (with thin slabs, as at 10x where the z step is a third of the pixel, one-slab blocks hardly
// moved). `last`: the stack is complete, so every vertex left is final.
void StackReconstructor::optimize_streamed(State& s, bool last) {
  if (!s.opt) return;
  TriangleMesh& m = s.mc->mesh_for_update();
  if (!last) {
    if (s.marks.empty()) {
      const double ratio = std::max(s.voxel.x_um, s.voxel.y_um) / s.voxel.z_um;
      s.block_slabs = static_cast<std::size_t>(std::clamp(std::ceil(3.0 * ratio), 3.0, 16.0));
    }
    s.marks.push_back({m.vertices.size(), m.faces.size()});
  }
  const auto n = static_cast<std::ptrdiff_t>(s.marks.size());
  const Eigen::AlignedBox3d bounds(Eigen::Vector3d::Zero(), Eigen::Vector3d((s.width - 1) * s.voxel.x_um, (s.height - 1) * s.voxel.y_um,
                                                                            static_cast<double>(n - 1) * s.voxel.z_um));
  const std::size_t face_begin = s.block_end >= 0 ? s.marks[static_cast<std::size_t>(s.block_end)][1] : 0;
  if (last) {
    // The last block, with the one before, then its second pass alone (at 40x over 80 slices, moving it
    // once only left 3x the slivers: 0.39 % of triangles under 10 deg against 0.13 %).
    s.opt->last(m, face_begin, bounds);
    s.block_end = n - 1;
  } else if (n - 2 - s.block_end >= static_cast<std::ptrdiff_t>(s.block_slabs)) {
    const auto e = static_cast<std::size_t>(n - 2);
    s.opt->advance(m, s.marks[e][0], face_begin, s.marks[e + 1][1], bounds);
    s.block_end = n - 2;
  }
}

Result<void> StackReconstructor::consume(const Frame& slice, std::uint32_t index) {
  const auto t0 = Clock::now();
  if (index == 0 && state_->slices > 0) {  // resumed from the start
    state_.reset();  // joins the surface thread of the old state first
    state_ = std::make_unique<State>();
    if (live_preview_) live_preview_->reset();
  }
  State& s = *state_;
  if (s.mesh_failed) return fail(mesh_failure(s));
  if (index != s.slices) {
    return fail(Errc::invalid_argument, "slice {} arrived after {} slices: slices must come in order from 0", index, s.slices);
  }
  if (auto v = slice.validate(); !v) return fail(v.error().with_context(fmt::format("slice {}", index)));
  if (s.slices == 0) {
    s.width = slice.width();
    s.height = slice.height();
    s.type = slice.pixel_type();
    const int bits = std::clamp<int>(slice.significant_bits, 1, s.type == PixelType::u8 ? 8 : 16);
    s.full_scale = std::pow(2.0, bits) - 1.0;
    if (s.width < 2 || s.height < 2) return fail(Errc::invalid_argument, "slices of {}x{} pixels are too small for a 3D model", s.width, s.height);
    if (params_.voxel) {
      s.voxel = *params_.voxel;
      s.voxel_known = true;
    } else {
      s.voxel = {slice.pixel_size_x_um, slice.pixel_size_y_um, std::numeric_limits<double>::quiet_NaN()};
      if (!(std::isfinite(s.voxel.x_um) && s.voxel.x_um > 0 && std::isfinite(s.voxel.y_um) && s.voxel.y_um > 0)) {
        return fail(Errc::invalid_argument, "slice 0 has no pixel size ({} x {} um): give the voxel size", s.voxel.x_um, s.voxel.y_um);
      }
      s.first_z = slice.z_um;
    }
    if (s.voxel_known && !(s.voxel.x_um > 0 && s.voxel.y_um > 0 && s.voxel.z_um > 0 && std::isfinite(s.voxel.x_um + s.voxel.y_um + s.voxel.z_um))) {
      return fail(Errc::invalid_argument, "voxel size {} x {} x {} um is not a positive number on every axis", s.voxel.x_um, s.voxel.y_um, s.voxel.z_um);
    }
    auto seg = params_.segment;
    seg.full_scale = params_.preprocess.equalize ? 255.0 : s.full_scale;
    s.segmenter = std::make_unique<image::Segmenter>(seg);
    s.zmean = std::make_unique<image::ZMean>(params_.z_mean, seg.method == image::SegmentMethod::adaptive ? params_.z_mean_max : 0);
    if (params_.boost && seg.method == image::SegmentMethod::adaptive) {
      auto bp = params_.boost_params;
      bp.radius_xy = std::max(1, static_cast<int>(std::lround(params_.boost_radius_um / std::min(s.voxel.x_um, s.voxel.y_um))));
      // The z step may not be known yet (frames without a given voxel size): assume 1 um then.
      const double dz = s.voxel_known ? s.voxel.z_um : 1.0;
      bp.radius_z = std::max(1, static_cast<int>(std::lround(params_.boost_radius_z_um / dz)));
      s.boost = std::make_unique<image::ThinStructureBoost>(bp);
    }
  } else {
    if (slice.width() != s.width || slice.height() != s.height || slice.pixel_type() != s.type) {
      return fail(Errc::invalid_argument, "slice {} is {}x{} {}, slice 0 was {}x{} {}", index, slice.width(), slice.height(),
                  pixel_type_name(slice.pixel_type()), s.width, s.height, pixel_type_name(s.type));
    }
    if (!s.voxel_known && s.slices == 1) {
      const double dz = slice.z_um - s.first_z;
      if (!(std::isfinite(dz) && dz > 0)) {
        return fail(Errc::invalid_argument, "slices 0 and 1 are at z = {} and {} um: the z step is unknown, give the voxel size", s.first_z, slice.z_um);
      }
      s.voxel.z_um = dz;
      s.voxel_known = true;
    }
  }
  // Statistics of the raw values (black, saturated, contrast, texture range).
  {
    const double scale = static_cast<double>(kHistBins) / (s.full_scale + 1.0);
    std::uint64_t zeros = 0, sat = 0;
    double mn = s.vmin, mx = s.vmax;
    auto scan = [&](auto px) {
      for (auto v : px) {
        const auto d = static_cast<double>(v);
        zeros += v == 0;
        sat += d >= s.full_scale;
        mn = std::min(mn, d);
        mx = std::max(mx, d);
        ++s.hist[std::min(kHistBins - 1, static_cast<std::size_t>(d * scale))];
      }
    };
    if (s.type == PixelType::u8) {
      scan(slice.pixels8());
    } else {
      scan(slice.pixels16());
    }
    s.zeros += zeros;
    s.saturated += sat;
    s.vmin = mn;
    s.vmax = mx;
    s.voxels += slice.pixel_count();
  }
  if (live_preview_) {
    const auto range = texture_range(s.hist, s.full_scale);
    const double lo = range.first, hi = range.second;
    live_preview_->add_slice(slice, lo, hi);
  }
  if (params_.texture) s.raw.add(slice);

  auto pre = image::preprocess(slice, params_.preprocess, &s.pre);
  if (!pre) return fail(pre.error().with_context(fmt::format("slice {}", index)));
  for (auto& ready : s.zmean->push(std::move(*pre))) segment_and_feed(std::move(ready));
  ++s.slices;
  const double dt = seconds_since(t0);
  s.consume_s += dt;
  s.consume_max_s = std::max(s.consume_max_s, dt);
  return {};
}

Result<processing::Outputs> StackReconstructor::finish(const std::filesystem::path& out_dir, const processing::ProgressCallback& progress) {
  const auto t_finish = Clock::now();
  // The process's high-water mark of resident memory (VmHWM) when the last slice is in, after the
  // clean-up and after each stage below: where a run's peak memory came from.
  nlohmann::json peak_rss = {{"at_last_slice", peak_rss_bytes()}};

  auto logger = log::get("confocal");
  State& s = *state_;
  auto report_progress = [&](const char* stage, double fraction, std::string detail = {}) {
    if (progress) progress({stage, fraction, std::move(detail)});
  };
  // Bad input: nothing to reconstruct.
  if (s.slices == 0) return fail(Errc::invalid_argument, "no slices were given");
  if (s.slices == 1) return fail(Errc::invalid_argument, "the stack has one slice: a 3D model needs at least two");
  if (!(s.vmax > s.vmin)) {
    if (s.vmax <= 0) return fail(Errc::invalid_argument, "every voxel is 0: the stack is black");
    if (s.vmax >= s.full_scale) return fail(Errc::invalid_argument, "every voxel is at full scale ({}): the stack is saturated", s.full_scale);
    return fail(Errc::invalid_argument, "every voxel has the value {}: the stack has no contrast", s.vmax);
  }
  const double nvox = static_cast<double>(s.voxels);
  if (static_cast<double>(s.zeros) >= 0.999 * nvox) {
    return fail(Errc::invalid_argument, "{:.2f} % of the voxels are 0: the stack is black", 100.0 * static_cast<double>(s.zeros) / nvox);
  }
  if (static_cast<double>(s.saturated) >= 0.5 * nvox) {
    return fail(Errc::invalid_argument, "{:.1f} % of the voxels are at full scale ({}): the stack is saturated",
                100.0 * static_cast<double>(s.saturated) / nvox, s.full_scale);
  }

  nlohmann::json stages = nlohmann::json::array();
  nlohmann::json warnings = nlohmann::json::array();
  auto stage = [&](const std::string& name, double seconds, nlohmann::json extra = nlohmann::json::object()) {
    extra["name"] = name;
    extra["seconds"] = seconds;
    extra["peak_rss_bytes"] = peak_rss_bytes();
    stages.push_back(std::move(extra));
  };
  stage("preprocessing", s.pre.equalize_s + s.pre.clahe_s + s.pre.mean_s,
        {{"equalize_s", s.pre.equalize_s}, {"clahe_s", s.pre.clahe_s}, {"mean_filter_s", s.pre.mean_s}});
  stage("segmentation", s.segment_s);

  // The isosurface (its vertices are the point cloud of the boundaries).
  report_progress("surface", 0.0);
  auto t = Clock::now();
  for (image::FloatImage ready; s.zmean->flush_one(ready);) segment_and_feed(std::move(ready));
  if (s.boost) {
    for (auto& ready : s.boost->flush()) feed(std::move(ready));
  }
  s.stop_mesh_worker(false);
  if (s.mesh_failed) return fail(mesh_failure(s));
  nlohmann::json after_last;  // where the time after the last slice goes, before the stages below
  after_last["surface_thread_drain_s"] = seconds_since(t_finish);
  if (params_.segment.method == image::SegmentMethod::global_otsu) {
    const double thr = s.segmenter->global_threshold();
    s.iso = static_cast<float>(thr);
    start_surface(s, s.iso);
  }
  if (!s.mc) return fail(Errc::internal, "no isosurface was built");
  auto t_part = Clock::now();
  optimize_streamed(s, true);
  after_last["last_block_s"] = seconds_since(t_part);
  t_part = Clock::now();
  const double streamed_opt_s = s.opt ? s.opt->seconds() : 0.0;
  const double porosity = static_cast<double>(s.mc->inside_voxels()) / nvox;
  TriangleMesh mesh = s.mc->take_mesh();
  s.mc.reset();
  const std::size_t mc_faces = mesh.faces.size();
  after_last["take_s"] = seconds_since(t_part);
  const std::size_t degenerate = mesh::remove_degenerate_faces(mesh);
  after_last["degenerate_s"] = seconds_since(t_part);
  s.components.add_faces(mesh, s.joined_faces, mesh.faces.size());  // none: every slab was joined as it came
  const std::size_t specks = s.components.remove_small(mesh, params_.min_component_faces);
  after_last["components_s"] = seconds_since(t_part);
  if (specks == 0) mesh::remove_unreferenced_vertices(mesh);  // otherwise done by remove_small
  after_last["clean_up_s"] = seconds_since(t_part);
  peak_rss["after_clean_up"] = peak_rss_bytes();
  // The stream's working memory (segmentation, marching cubes, optimiser) is freed by now, but much of
  // it was smaller pieces in the heap between longer-lived ones, which glibc keeps: 0.35 GB on the
  // surface-rich phantom (issue 23), which the connectivity built next would add to. Give it back.
  t_part = Clock::now();
  malloc_trim(0);
  after_last["heap_trim_s"] = seconds_since(t_part);
  // The truth now, before the stages that take the time: a bad file fails before them. Not earlier: its
  // JSON, parsed while the stream's working memory was still held, raised the peak by 60 MB on the
  // surface-rich phantom.
  std::optional<PoreModel> truth;
  std::error_code exists_ec;
  if (params_.truth && (!params_.truth_if_present || std::filesystem::exists(*params_.truth, exists_ec))) {
    auto loaded = PoreModel::load_json(*params_.truth);
    if (!loaded) return fail(loaded.error());
    truth = std::move(*loaded);
  }
  const std::size_t points = mesh.vertices.size();
  stage(params_.method == SurfaceMethod::mc ? "marching_cubes" : "point_cloud", s.mc_s + seconds_since(t) - streamed_opt_s,
        {{"iso_level", s.iso}, {"faces", mc_faces}, {"degenerate_faces_removed", degenerate}, {"speck_faces_removed", specks}, {"points", points}});

  if (params_.method == SurfaceMethod::gp3) {
    report_progress("triangulation", 0.0, "greedy projection");
    t = Clock::now();
    mesh::compute_vertex_normals(mesh);
    PointCloud cloud;
    cloud.unit = "um";
    cloud.points = mesh.vertices;
    cloud.normals = mesh.normals;
    auto g = params_.gp3;
    if (!(g.search_radius_um > 0)) g.search_radius_um = 3.0 * std::max({s.voxel.x_um, s.voxel.y_um, s.voxel.z_um});
    auto tri = greedy_projection(cloud, g);
    if (!tri) return fail(tri.error());
    mesh = std::move(*tri);
    mesh::remove_degenerate_faces(mesh);
    stage("triangulation", seconds_since(t), {{"method", "pcl::GreedyProjectionTriangulation"}, {"parameters", g.to_json()}, {"faces", mesh.faces.size()}});
  }

  const double lateral = std::max(s.voxel.x_um, s.voxel.y_um);
  nlohmann::json holes_json = nullptr;
  std::vector<std::uint8_t> patch;
  // The connectivity, found once and renewed only when a stage changes the faces.
  t = Clock::now();
  auto topology = std::make_unique<mesh::Topology>(mesh);
  stage("topology", seconds_since(t));
  if (params_.hole_fill) {
    report_progress("hole filling", 0.0);
    t = Clock::now();
    auto hp = params_.holes;
    hp.volume = Eigen::AlignedBox3d(Eigen::Vector3d::Zero(), Eigen::Vector3d((s.width - 1) * s.voxel.x_um, (s.height - 1) * s.voxel.y_um,
                                                                            (s.slices - 1) * s.voxel.z_um));
    // Marching cubes puts the cut exactly on the volume's faces; greedy projection leaves a ragged edge there.
    hp.cut_distance = params_.method == SurfaceMethod::mc ? 1e-6 * lateral : 1.5 * lateral;
    if (params_.hole_max_diameter_voxels > 0 && hp.max_diameter <= 0) hp.max_diameter = params_.hole_max_diameter_voxels * lateral;
    auto filled = mesh::fill_holes(mesh, hp, topology.get());
    if (!filled) return fail(filled.error());
    if (filled->faces_added > 0) topology = std::make_unique<mesh::Topology>(mesh);
    patch = std::move(filled->patch_faces);
    holes_json = filled->to_json();
    stage("hole_filling", seconds_since(t), {{"method", "CGAL triangulate_refine_and_fair_hole"}, {"parameters", hp.to_json()}, {"result", holes_json}});
  }
  if (params_.subdivide && params_.subdivide_iterations > 0) {
    report_progress("subdivision", 0.0);
    t = Clock::now();
    nlohmann::json sub;
    if (params_.subdivide_scope == SubdivideScope::whole) {
      LITHOSCAN_TRY(mesh::loop_subdivide_all(mesh, params_.subdivide_iterations));
      topology = std::make_unique<mesh::Topology>(mesh);
      sub = {{"scope", "whole"}, {"method", "CGAL Subdivision_method_3::Loop_subdivision"}, {"faces_after", mesh.faces.size()}};
    } else {
      if (patch.size() != mesh.faces.size()) patch.assign(mesh.faces.size(), 0);
      const auto rep = mesh::loop_subdivide(mesh, patch, params_.subdivide_iterations);
      if (rep.vertices_added > 0) topology = std::make_unique<mesh::Topology>(mesh);
      sub = {{"scope", "patches"}, {"method", "Loop (eq. 7) on the hole-filling patches"}, {"faces_before", rep.faces_before},
             {"faces_after", rep.faces_after}, {"vertices_added", rep.vertices_added}};
    }
    stage("subdivision", seconds_since(t), sub);
  }
  if (params_.optimize) {
    report_progress("optimization", 0.0);
    t = Clock::now();
    if (params_.optimizer == Optimizer::energy) {
      auto op = params_.optimize_params;
      op.bounds = Eigen::AlignedBox3d(Eigen::Vector3d::Zero(), Eigen::Vector3d((s.width - 1) * s.voxel.x_um, (s.height - 1) * s.voxel.y_um,
                                                                              (s.slices - 1) * s.voxel.z_um));
      nlohmann::json extra = {{"method", "energy minimisation (eq. 8)"}, {"parameters", params_.optimize_params.to_json()}};
      if (s.opt) {
        // The isosurface was optimised slab by slab as the slices came; what is left are the faces the hole
        // filling and subdivision added (every other vertex stays).
        extra["streamed"] = s.opt->to_json();
        extra["streamed"]["note"] = "on the surface thread while the slices arrived, in blocks of slabs, each block twice (with the one before and the one after)";
        extra["streamed"]["block_slabs"] = s.block_slabs;
        if (std::find(patch.begin(), patch.end(), 1) != patch.end()) {
          std::vector<std::uint8_t> fixed(mesh.vertices.size(), 1);
          for (std::size_t f = 0; f < patch.size() && f < mesh.faces.size(); ++f) {
            if (patch[f]) {
              for (auto v : mesh.faces[f]) fixed[v] = 0;
            }
          }
          extra["patches"] = mesh::optimize_energy(mesh, op, fixed, topology.get()).to_json();
        }
        extra["finish_s"] = seconds_since(t);
        stage("optimization", streamed_opt_s + seconds_since(t), extra);
      } else {
        extra["result"] = mesh::optimize_energy(mesh, op, {}, topology.get()).to_json();
        stage("optimization", seconds_since(t), extra);
      }
    } else {
      mesh::RemeshParams rp;
      rp.iterations = params_.remesh_iterations;
      rp.target_edge = params_.remesh_edge_um > 0 ? params_.remesh_edge_um : mesh::measure_quality(mesh).mean_edge_length;
      LITHOSCAN_TRY(mesh::isotropic_remesh(mesh, rp));
      topology = std::make_unique<mesh::Topology>(mesh);
      stage("optimization", seconds_since(t), {{"method", "CGAL isotropic_remeshing"}, {"target_edge_um", rp.target_edge}, {"iterations", rp.iterations}});
    }
  }

  // Decimation (issue 23): the mesh sized by its information, within the tolerance of the full resolution.
  // The symmetric vertex Hausdorff distance to the full-resolution mesh is measured on a second thread
  // while the normals and the texture are computed (it reads only faces and vertices), like the quality.
  const std::size_t full_faces = mesh.faces.size();
  nlohmann::json decimation_json = nullptr;
  std::future<mesh::HausdorffReport> hausdorff_task;
  std::shared_ptr<const TriangleMesh> full_mesh;
  if (params_.decimate && !mesh.faces.empty()) {
    report_progress("decimation", 0.0);
    t = Clock::now();
    topology.reset();
    // In lateral voxels, like the other voxel-sized options (hole diameter, texture offset). The full
    // resolution comes back from decimate() (moved, not copied) for the Hausdorff measurement.
    mesh::DecimateParams dp;
    dp.tolerance = params_.decimate_tolerance_voxels * lateral;
    auto full = std::make_shared<TriangleMesh>();
    const auto dr = mesh::decimate(mesh, dp, full.get());
    full_mesh = std::move(full);
    decimation_json = dr.to_json();
    decimation_json["tolerance_voxels"] = params_.decimate_tolerance_voxels;
    decimation_json["tolerance_um"] = dp.tolerance;
    decimation_json["unit"] = "um (tolerance, bound_max)";
    topology = std::make_unique<mesh::Topology>(mesh);
    stage("decimation", seconds_since(t), {{"method", "bounded quadric edge collapse (processing/mesh/decimate.hpp)"}, {"result", decimation_json}});
    hausdorff_task = std::async(std::launch::async, [&mesh, full_mesh] { return mesh::hausdorff(*full_mesh, mesh); });
  }

  // The faces are final from here on: mesh.ply's face rows are written (to its temporary, where they
  // belong after the header and the vertex rows) on a thread of their own while the quality, the normals
  // and the texture are computed, and the kernel starts writing them to the device; what is left for the
  // writing stage is the header, the vertex rows and the fsync (formats::PlyMeshWriter).
  mesh.unit = "um";
  std::error_code ec;
  std::filesystem::create_directories(out_dir, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the output folder: {}", out_dir.string(), ec.message());
  formats::PlyWriteOptions po;
  po.comments = {std::string("frame: ") + kFrame, "pore surface from lithoscan reconstruct (" + std::string(surface_method_name(params_.method)) + ")"};
  const bool textured = params_.texture && !s.raw.empty();
  auto mesh_faces = std::async(std::launch::async, [&mesh, &out_dir, &po, textured] {
    const auto t0 = Clock::now();
    auto w = formats::PlyMeshWriter::begin(out_dir / "mesh.ply", mesh, true, textured, po);
    return std::pair{std::move(w), seconds_since(t0)};
  });

  // The quality figures only read the faces and vertices: they are measured on a second thread while the
  // normals and the texture (other members of the mesh) are computed. The incident faces are freed
  // first (the finish's peak had been the connectivity, the raw slices and the normals at once): the
  // quality reads only the edge counts and boundary edges, and the normals are summed in place.
  report_progress("quality", 0.0);
  topology->release_incidence();
  std::shared_ptr<const mesh::Topology> topo(std::move(topology));  // freed when the quality is done
  auto quality_task = std::async(std::launch::async, [&mesh, topo] {
    const auto t0 = Clock::now();
    auto q = mesh::measure_quality(mesh, topo.get());
    return std::pair{q, seconds_since(t0)};
  });
  report_progress("normals", 0.0);
  t = Clock::now();
  mesh::compute_vertex_normals_in_place(mesh);
  topo.reset();
  stage("normals", seconds_since(t));

  if (textured) {
    report_progress("texture", 0.0);
    t = Clock::now();
    // Contrast range of the raw data: 0.5 and 99.5 percentiles (the live preview's too).
    const auto range = texture_range(s.hist, s.full_scale);
    const double lo = range.first, hi = range.second;
    const double off = params_.texture_offset_voxels * lateral;
    mesh.colors.assign(mesh.vertices.size(), Rgb{0, 0, 0});
    const std::size_t w = s.width, h = s.height, d = s.raw.size();
    // Trilinear through Frame::at, inline since 2026-12-21: on the paper's stack 0.11-0.13 s, within
    // 0.02 s of a loop that read the raw planes with the pixel type fixed outside it (BENCHMARKS.md).
    parallel_for(0, mesh.vertices.size(), [&](std::size_t i) {
      const Eigen::Vector3d q = mesh.vertices[i] + off * mesh.normals[i].cast<double>();
      const double gx = std::clamp(q.x() / s.voxel.x_um, 0.0, static_cast<double>(w - 1));
      const double gy = std::clamp(q.y() / s.voxel.y_um, 0.0, static_cast<double>(h - 1));
      const double gz = std::clamp(q.z() / s.voxel.z_um, 0.0, static_cast<double>(d - 1));
      const auto x0 = static_cast<std::uint32_t>(std::min(static_cast<std::size_t>(gx), w - 2));
      const auto y0 = static_cast<std::uint32_t>(std::min(static_cast<std::size_t>(gy), h - 2));
      const auto z0 = std::min(static_cast<std::size_t>(gz), d > 1 ? d - 2 : 0);
      const double fx = gx - x0, fy = gy - y0, fz = d > 1 ? gz - z0 : 0.0;
      double v = 0;
      for (std::size_t k = 0; k < 2; ++k) {
        const Frame& plane = s.raw[std::min(d - 1, z0 + k)];
        const double wz = k ? fz : 1.0 - fz;
        const double a = plane.at(x0, y0), b = plane.at(x0 + 1, y0), c = plane.at(x0, y0 + 1), e = plane.at(x0 + 1, y0 + 1);
        v += wz * ((1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * e));
      }
      const auto g = static_cast<std::uint8_t>(std::clamp((v - lo) / (hi - lo) * 255.0, 0.0, 255.0));
      mesh.colors[i] = {g, g, g};
    });
    stage("texture", seconds_since(t), {{"method", "per-vertex grey, trilinear in the source slices"}, {"offset_um", off}, {"range", {lo, hi}}});
    s.raw.clear();
  }

  // The connectivity (and the memory it holds) is released before the files are written.
  const auto [quality, quality_s] = quality_task.get();
  stage("quality", quality_s, {{"beside", "normals and texture"}});
  if (hausdorff_task.valid()) {
    const auto h = hausdorff_task.get();
    full_mesh.reset();
    decimation_json["hausdorff_um"] = h.to_json();
    if (h.symmetric() > decimation_json["tolerance_um"].get<double>() * (1.0 + 1e-9)) {
      warnings.push_back(fmt::format("the decimated mesh is {:.4g} um from the full resolution, above the tolerance {:.4g} um", h.symmetric(),
                                     decimation_json["tolerance_um"].get<double>()));
    }
  }
  if (mesh.faces.empty()) {
    std::string why;
    const auto seg = s.segmenter->summary();
    if (seg.value("slices_without_pores", 0u) == s.slices) {
      why = fmt::format(": no slice passed the adaptive segmentation's pore-contrast test (--min-separation {}, --min-coherence {})",
                        params_.segment.min_separation, params_.segment.min_coherence);
      if (params_.preprocess.equalize || params_.preprocess.clahe) {
        why += "; equalization and CLAHE stretch the matrix noise as much as the pores: try without --equalize/--clahe, or a --mean filter";
      }
    }
    warnings.push_back("no pore surface was found: the mesh is empty" + why);
  }
  if (holes_json.is_object() && holes_json.value("left_open_too_large", 0) > 0) {
    warnings.push_back(fmt::format("{} holes were larger than the bound and are left open", holes_json["left_open_too_large"].get<int>()));
  }

  // Outputs, each under a temporary name renamed into place; report.json last.
  report_progress("writing", 0.0);
  t = Clock::now();
  processing::Outputs out;
  // The preview renders on a second thread while mesh.ply is written (both only read the mesh).
  std::future<std::pair<Picture, double>> picture;
  if (params_.preview) {
    picture = std::async(std::launch::async, [&mesh] {
      const auto t0 = Clock::now();
      auto pic = render_preview(mesh);
      return std::pair{std::move(pic), seconds_since(t0)};
    });
  }
  // The growing model's last generation, the finished mesh reduced (live_preview.hpp), beside them too.
  std::future<Result<void>> final_preview;
  if (live_preview_) final_preview = std::async(std::launch::async, [this, &mesh, n = s.slices] { return live_preview_->write_final(mesh, n); });
  auto [ply, faces_s] = mesh_faces.get();
  nlohmann::json writing_parts = {{"mesh_ply_faces_wait_s", seconds_since(t)}};
  auto written = ply.finish(mesh);
  writing_parts["mesh_ply_s"] = seconds_since(t);
  writing_parts["mesh_ply_faces_s"] = faces_s;  // on their own thread since the faces were final
  writing_parts["mesh_ply_faces_reused"] = ply.faces_reused();
  writing_parts["mesh_ply_direct_mb"] = static_cast<double>(ply.direct_bytes()) / 1e6;  // past the page cache (O_DIRECT)
  std::optional<Picture> pic;
  if (picture.valid()) {
    auto [p, render_s] = picture.get();
    pic = std::move(p);
    writing_parts["preview_render_s"] = render_s;
  }
  LITHOSCAN_TRY(std::move(written));
  out.files.push_back(out_dir / "mesh.ply");
  if (pic) {
    const auto t_png = Clock::now();
    LITHOSCAN_TRY(formats::write_png(out_dir / "preview.png", pic->rgb, pic->width, pic->height, 3));
    writing_parts["preview_png_s"] = seconds_since(t_png);
    out.files.push_back(out_dir / "preview.png");
  }
  // (preview.bin is a side product of a run folder, not among the outputs: a live model and the same
  // stack reconstructed offline list the same files.)
  if (final_preview.valid()) {
    if (auto fp = final_preview.get(); !fp) warnings.push_back("the final preview.bin was not written: " + fp.error().message);
  }
  stage("writing", seconds_since(t), writing_parts);
  const double finish_s = seconds_since(t_finish);

  nlohmann::json metrics_json = nullptr;
  double metrics_s = 0.0;
  if (truth) {
    report_progress("metrics", 0.0);
    t = Clock::now();
    auto mp = params_.metrics;
    mp.keep_errors = params_.error_clouds;
    const auto m = metrics::evaluate(mesh, *truth, mp);
    metrics_json = m.to_json();
    if (params_.error_clouds) {
      PointCloud errors;
      errors.unit = "um";
      for (const auto& q : m.model_far) {
        errors.points.push_back(q);
        errors.colors.push_back({230, 40, 30});
      }
      for (const auto& q : m.truth_missed) {
        errors.points.push_back(q);
        errors.colors.push_back({40, 90, 230});
      }
      formats::PlyWriteOptions eo;
      eo.comments = {"red: model samples farther than tau from the true surface; blue: true surface farther than tau from the model"};
      LITHOSCAN_TRY(formats::write_ply(out_dir / "errors.ply", errors, eo));
      out.files.push_back(out_dir / "errors.ply");
    }
    metrics_s = seconds_since(t);
  }

  double pt = input_seconds_;
  for (const auto& st : stages) pt += st["seconds"].get<double>();
  nlohmann::json& r = out.report;
  r["format"] = "lithoscan-reconstruction";
  r["version"] = 1;
  r["source"] = params_.source;
  r["channel"] = params_.channel;
  r["unit"] = "um";
  r["frame"] = kFrame;
  r["stack"] = {{"width", s.width},
                {"height", s.height},
                {"slices", s.slices},
                {"pixel_type", pixel_type_name(s.type)},
                {"full_scale", s.full_scale},
                {"voxel_size_um", {s.voxel.x_um, s.voxel.y_um, s.voxel.z_um}},
                {"extent_um", {(s.width - 1) * s.voxel.x_um, (s.height - 1) * s.voxel.y_um, (s.slices - 1) * s.voxel.z_um}}};
  r["method"] = surface_method_name(params_.method);
  r["parameters"] = params_.to_json();
  r["stages"] = stages;
  r["PT_s"] = pt;
  r["PT_definition"] = "eq. 14: input (acquisition or reading) + every stage above (metrics not included)";
  r["input_s"] = input_seconds_;
  r["streaming"] = {{"consume_s", s.consume_s},
                    {"consume_ms_per_slice", 1e3 * s.consume_s / s.slices},
                    {"consume_ms_max", 1e3 * s.consume_max_s},
                    {"surface_thread_s", s.mc_s},
                    {"surface_ms_per_slice", s.mesh_slices ? 1e3 * s.mc_s / s.mesh_slices : 0.0},
                    {"surface_ms_max", 1e3 * s.mesh_max_s},
                    {"surface_queue", {{"capacity", s.mesh_jobs.counters().capacity}, {"high_water", s.mesh_jobs.counters().high_water}}},
                    {"finish_s", finish_s},
                    {"finish_parts", after_last},
                    {"peak_rss_bytes", peak_rss}};
  r["counts"] = {{"points", points}, {"vertices", mesh.vertices.size()}, {"faces", mesh.faces.size()},
                 {"full_resolution_faces", full_faces}, {"decimated_faces", decimation_json.is_object() ? nlohmann::json(mesh.faces.size()) : nlohmann::json(nullptr)}};
  r["decimation"] = decimation_json;
  r["live_preview"] = live_preview_ ? live_preview_->report() : nlohmann::json(nullptr);
  r["holes"] = holes_json;
  r["quality"] = quality.to_json();
  r["segmentation"] = s.segmenter->summary();
  r["segmentation"]["z_mean_per_slice"] = s.z_sizes;
  r["segmentation"]["z_widenings"] = s.z_steps;
  r["segmentation"]["z_widening_stopped_at_slice"] = s.z_stopped ? nlohmann::json(*s.z_stopped) : nlohmann::json(nullptr);
  r["segmentation"]["porosity"] = porosity;
  r["metrics"] = metrics_json;
  r["metrics_s"] = metrics_s;
  r["warnings"] = warnings;
  r["memory"] = {{"peak_rss_bytes", peak_rss_bytes()}, {"note", "the process's (VmHWM), so a daemon's includes what it held before"}};
  nlohmann::json files = nlohmann::json::array();
  for (const auto& f : out.files) files.push_back(f.filename().string());
  files.push_back("report.json");
  r["files"] = files;
  LITHOSCAN_TRY(write_file_atomic(out_dir / "report.json", r.dump(2) + "\n"));
  out.files.push_back(out_dir / "report.json");
  logger->info("model: {} vertices, {} faces in {:.2f} s after the last slice", mesh.vertices.size(), mesh.faces.size(), finish_s);
  state_ = std::make_unique<State>();
  if (live_preview_) live_preview_->reset();
  return out;
}

}  // namespace lithoscan::processing::confocal
