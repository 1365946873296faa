// SPDX-License-Identifier: GPL-3.0-or-later
// The simulated tunnel under construction that the sim-laser-scanner sees: the excavated surface is the
// design (models/tunnel_design.hpp) plus a seeded over/under-break field (a smooth part and blocky parts
// where rock fell out or stayed), an open floor, the excavation face beyond the design's end, optional
// niches and cross passages, and clutter (scaffolding towers, people, vehicles, stray returns from dust).
// Every hit carries a label and the true deviation of the noise-free point. Built once from the
// profile's `scene:` map (docs/hardware.md); cast() is const and thread-safe.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/models/tunnel_design.hpp"
#include "lithoscan/simulators/laser_scanner/scene.hpp"

namespace lithoscan::sim {

// Labels of the tunnel scene (RayHit::label and truth.ply's `label`).
enum TunnelLabel : std::int32_t {
  kWall = 0,         // the excavated surface where the design defines a deviation
  kFloor = 1,        // the open bottom (muck, road)
  kScaffolding = 2,
  kPerson = 3,
  kVehicle = 4,
  kStray = 5,        // dust, mixed pixels: returns in mid-air
  kFace = 6,         // the excavation face beyond the design's end
  kOutside = 7,      // excavated surface where the design defines no deviation (before chainage 0, corners)
  kOpening = 8,      // inside a niche or cross passage
};
// True for the labels the model filter should remove (floor, scaffolding, people, vehicles, stray, face).
bool is_clutter(std::int32_t label) noexcept;

struct ExcavationParams {
  double smooth_rms_m = 0.04;         // RMS of the smooth over/under-break
  double smooth_wavelength_m = 3.0;   // its dominant wavelength
  double blocks_per_100m2 = 3.0;      // blocky parts: rotated rectangles of constant depth
  std::array<double, 2> block_size_m{0.4, 1.6};
  std::array<double, 2> block_depth_m{0.04, 0.14};  // magnitude; over-break twice as likely as under-break
  double block_edge_m = 0.04;         // width of the step at a block's edge
  double max_abs_m = 0.2;             // soft limit of |deviation| (tanh)
  double mean_m = 0.03;               // bias: excavation tends to over-break
};

struct OpeningParams {
  double chainage_m = 0.0;  // centre
  double angle_deg = 0.0;   // centre on the profile (0 = right springline, 90 = crown, 180 = left)
  double width_m = 2.0;     // along the axis
  double height_m = 2.5;    // along the profile
  double depth_m = 1.5;     // into the rock
};

struct ClutterParams {
  int scaffolding = 2;
  int people = 3;
  int vehicles = 1;
  double stray_fraction = 0.002;  // of rays with a surface behind them
};

// The second stage (issue 22): a shotcrete lining sprayed on the excavated wall. Its thickness along
// the design normal is a smooth field between thickness_m[0] and [1] (cosine modes, u periodic) with
// thin patches (rectangles in chainage x developed length, constant thickness below the smooth field).
// The lined wall is the excavated wall moved inwards by the thickness, so a scan with `lining:` and one
// without, of the same seed, are the BEFORE and AFTER stages of one tunnel.
struct LiningPatch {
  double chainage_m = 0.0;   // centre
  double angle_deg = 60.0;   // centre on the profile (as OpeningParams)
  double length_m = 1.5;     // along the axis
  double width_m = 1.2;      // along the profile
  double thickness_m = 0.04;
};
struct LiningParams {
  std::array<double, 2> thickness_m{0.10, 0.30};
  double wavelength_m = 4.0;
  std::vector<LiningPatch> thin_patches;
};

struct TunnelSceneParams {
  TunnelDesign design;
  std::optional<LiningParams> lining;  // the AFTER stage: the wall carries a lining
  ExcavationParams excavation;
  ClutterParams clutter;
  std::vector<OpeningParams> openings;
  double floor_roughness_m = 0.03;
  double face_offset_m = 0.6;      // face at chainage length + offset (beyond the design)
  double face_roughness_m = 0.15;
  double extend_start_m = 3.0;     // excavated surface before chainage 0 (then open: no return)
  std::uint64_t seed = 1;
};

Result<TunnelSceneParams> parse_tunnel_scene(const ConfigNode& node, std::uint64_t seed);

// A box, a capped cylinder or a sphere, in the project frame.
struct Primitive {
  enum class Kind : std::uint8_t { box, cylinder, sphere };
  Kind kind = Kind::box;
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // box and sphere centre; cylinder base centre
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();  // box: columns are its unit axes
  Eigen::Vector3d half = Eigen::Vector3d::Ones();      // box half extents
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();     // cylinder unit axis
  double length = 1.0;                                 // cylinder
  double radius = 0.1;                                 // cylinder, sphere
  // Entry distance along the ray and the outward normal there; false when missed.
  [[nodiscard]] bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max, double& t,
                               Eigen::Vector3d& normal) const noexcept;
};

// A clutter object: parts that share a label, colour and a bounding sphere.
struct SceneObject {
  std::string kind;  // "scaffolding", "person", "vehicle"
  std::int32_t label = kScaffolding;
  Rgb color{200, 200, 200};
  float reflectance = 0.5f;
  Eigen::Vector3d bound_center = Eigen::Vector3d::Zero();
  double bound_radius = 0.0;
  double chainage_m = 0.0;
  std::vector<Primitive> parts;
};

class TunnelScene final : public ScanScene {
 public:
  explicit TunnelScene(TunnelSceneParams params);

  [[nodiscard]] std::string kind() const override { return "tunnel"; }
  [[nodiscard]] std::optional<RayHit> cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                                           double max_range_m) const override;
  [[nodiscard]] std::vector<std::string> label_names() const override;
  // Writes design.yaml (the design, readable by `lithoscan tunnel --design`) and scene.json.
  Result<std::vector<std::filesystem::path>> export_truth(const std::filesystem::path& dir) const override;

  [[nodiscard]] const TunnelSceneParams& params() const noexcept { return params_; }
  [[nodiscard]] const std::vector<SceneObject>& objects() const noexcept { return objects_; }
  // The over/under-break field at chainage s and developed length u along the closed profile.
  [[nodiscard]] double excavation(double s, double u) const noexcept;
  // Negative inside the excavated cavity, positive in rock (a distance bound, not exact). `lipschitz`,
  // when given, receives a bound of the function's slope within 0.9 m of p (for marching steps).
  [[nodiscard]] double cavity_function(const Eigen::Vector3d& p, std::int32_t* label, double* lipschitz = nullptr) const noexcept;
  // Signed distance of p from the excavated wall in its cross-section plane (positive beyond the wall):
  // the accuracy reference for filters that output points not in the scan (voxel centroids).
  [[nodiscard]] double wall_offset(const Eigen::Vector3d& p) const noexcept;
  // The lining's true thickness at chainage s, developed length u along the closed profile (0 without lining).
  [[nodiscard]] double lining_thickness(double s, double u) const noexcept;
  [[nodiscard]] bool has_thickness_truth() const override { return params_.lining.has_value(); }
  // A point inside the cavity at chainage s, `height_m` above the floor on the axis (stations).
  [[nodiscard]] Eigen::Vector3d station_at(double s, double height_m) const noexcept;

 private:
  void bake_field();
  void bake_lining(std::vector<double>& acc) const;
  [[nodiscard]] double u_at_angle(double angle_deg) const noexcept;
  [[nodiscard]] double grid_at(const std::vector<float>& grid, double s, double u) const noexcept;
  void place_clutter();
  [[nodiscard]] double floor_height(double s, double x) const noexcept;
  [[nodiscard]] double opening_function(double s, double u, double sdf, double surface_length) const noexcept;

  TunnelSceneParams params_;
  const ProfileCurve* shape_ = nullptr;   // the closed shape whose offset is the excavated wall
  bool has_floor_ = false;
  double floor_y_ = 0.0;
  double s_min_ = 0.0, s_face_ = 0.0;
  double field_bound_ = 0.0;              // max |excavation|
  double lipschitz_ = 2.0;                // of cavity_function, for marching
  double axis_lipschitz_ = 1.0;
  // Largest slope of the field per 1 m x 1 m tile of (s, u), dilated by one tile: steps up to 0.9 m may
  // use the local bound instead of the global one (block edges are steep, most of the wall is not).
  std::vector<float> tile_slope_;
  int tiles_s_ = 0, tiles_u_ = 0;
  // Baked field on a (s, u) grid, u periodic.
  std::vector<float> field_;
  std::vector<float> thickness_;  // the lining's thickness on the same grid (empty without lining)
  double field_s0_ = 0.0, field_ds_ = 0.02, field_du_ = 0.02;
  int field_ns_ = 0, field_nu_ = 0;
  double shape_length_ = 1.0;
  std::vector<float> floor_;  // floor roughness on an (s, x) grid
  double floor_x0_ = 0.0, floor_dx_ = 0.05;
  int floor_ns_ = 0, floor_nx_ = 0;
  struct Opening {
    OpeningParams p;
    double u_center = 0.0;
  };
  std::vector<Opening> openings_;
  std::vector<std::array<double, 4>> face_modes_;  // roughness of the face: (kx, ky, phase, amplitude)
  double face_amplitude_ = 0.0;   // bound of the face roughness
  double floor_amplitude_ = 0.0;  // bound of the floor roughness
  std::vector<SceneObject> objects_;
};

Result<std::unique_ptr<ScanScene>> make_tunnel_scene(const ConfigNode& node, std::uint64_t seed);

// Deterministic hashing for per-ray randomness (splitmix64) and a uniform double in [0, 1).
std::uint64_t hash64(std::uint64_t x) noexcept;
double hash_uniform(std::uint64_t x) noexcept;

}  // namespace lithoscan::sim
