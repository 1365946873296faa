// SPDX-License-Identifier: GPL-3.0-or-later
// The six stages of discontinuity trace extraction (Guo et al. 2019, "A geometry- and texture-based
// automatic discontinuity trace extraction method for rock mass point cloud"), each a function on plain
// data so that tests and benchmarks can run and check one stage at a time. pipeline.cpp (extract_traces)
// chains them. All functions are reentrant; the filters split rows over a few threads themselves.
//
//   1 triangulate_cloud        2.5D Delaunay on the best-fit plane (CGAL)
//   2 unwrap + rasterize       planar projection, or LSCM (CGAL) after cutting to a disk; texture map,
//                              normal map, triangle-id + barycentric buffers
//   3 rolling_guidance_filter  Gaussian, then joint bilateral iterations (Zhang et al. 2014)
//   4 grey_eq1, sobel, msedge  texture edges: eq. 1 grey, eqs. 2-3 Sobel, multi-scale Canny, Guo-Hall
//   5 normal_angle_gradient    normal edges: eqs. 4-6, the same MSEdge with angle thresholds
//   6 link_chains, fuse        chains, overlap fusion; back-projection through the buffers (pipeline)
//
// Coordinates: every stage works in a local frame (the cloud's centroid subtracted, LocalFrame), since
// survey coordinates (~1e6 m) would lose millimetres in CGAL's and OpenCV's float paths.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/processing/traces/image.hpp"

namespace lithoscan::processing::traces {

// ---------------------------------------------------------------- 1. triangulation

struct LocalFrame {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // subtracted from every input coordinate
  Eigen::Vector3d e1 = Eigen::Vector3d::UnitX();     // image u (right)
  Eigen::Vector3d e2 = Eigen::Vector3d::UnitY();     // image v (up: the world's z projected when possible)
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ(); // best-fit plane normal (smallest PCA axis)
};

// Principal axes of the points (centroid origin); e2 is the projection of the world's up axis where the
// plane is not horizontal, so that maps of a rock face come out upright.
LocalFrame fit_plane(const std::vector<Eigen::Vector3d>& points);

struct TriangulationParams {
  double max_edge_factor = 6.0;  // drop triangles with an edge longer than this x the median edge
  double max_edge_m = 0.0;       // or this absolute limit when > 0
};

struct WorkMesh {
  LocalFrame frame;
  std::vector<Eigen::Vector3d> vertices;          // local coordinates (input minus frame.origin)
  std::vector<std::array<std::uint32_t, 3>> faces;  // counter-clockwise seen from the frame.normal side
  std::vector<Eigen::Vector3f> normals;           // per vertex, unit, on the frame.normal side
  std::vector<Rgb> colours;                       // per vertex; empty = geometry only
  std::vector<std::int64_t> point_vertex;         // per input point: its vertex (duplicates share one)
  std::size_t dropped_faces = 0;                  // triangles removed by the edge-length limit
  double median_edge_m = 0.0;
  double max_edge_m = 0.0;
};

// Stage 1 for clouds: 2.5D Delaunay triangulation of the points projected on their best-fit plane
// (CGAL Delaunay_triangulation_2), then triangles with long edges (across gaps and the concave outline)
// removed. Fails (invalid_argument) for fewer than 3 distinct points or a degenerate (collinear) cloud.
Result<WorkMesh> triangulate_cloud(const PointCloud& cloud, const TriangulationParams& params);
// A given mesh (PLY/OBJ faces) in the same form: local coordinates, vertex normals, colours.
Result<WorkMesh> work_mesh_from(const TriangleMesh& mesh);
// Angle-weighted vertex normals, flipped to the frame.normal side.
void compute_vertex_normals(WorkMesh& mesh);

// ---------------------------------------------------------------- 2. unwrap and maps

enum class UnwrapMethod { automatic, planar, lscm };

struct UnwrapParams {
  UnwrapMethod method = UnwrapMethod::automatic;
  // automatic: planar while its area stretch (3D area / projected area, area weighted) stays below this
  // and no triangle folds over; LSCM otherwise.
  double max_planar_stretch = 1.5;
};

struct Distortion {
  double area_ratio_mean = 1.0;   // area-weighted mean of (3D area / UV area), UV scaled to the 3D area
  double area_ratio_p95 = 1.0;
  double conformal_mean = 1.0;    // area-weighted mean of sigma_max / sigma_min of each triangle's map
  double conformal_p95 = 1.0;
  std::size_t flipped_faces = 0;  // triangles whose UV orientation is reversed
};

struct UvMap {
  std::string method;               // "planar" or "lscm"
  std::string reason;               // why this method was used
  std::vector<Eigen::Vector2d> uv;  // per vertex, metres
  Distortion distortion;
  std::size_t cut_edges = 0;        // seam edges cut to make the mesh a disk (LSCM)
  std::size_t dropped_faces = 0;    // faces outside the unwrapped component (LSCM)
};

// Stage 2: planar projection on (e1, e2), or LSCM (CGAL Surface_mesh_parameterization) on the largest
// connected component after cutting it to a disk (closed components get a seam along a shortest path;
// holes are kept, LSCM is free-border). Vertices along a seam are duplicated in `mesh`, faces outside the
// component removed. Fails with invalid_argument for a component of genus > 0 or an unwrap that folds
// over itself.
Result<UvMap> unwrap(WorkMesh& mesh, const UnwrapParams& params);
// Distortion of a per-vertex UV map (used by unwrap and reported).
Distortion measure_distortion(const WorkMesh& mesh, const std::vector<Eigen::Vector2d>& uv);
// LSCM alone (CGAL): on a disk-like mesh; `uv` per vertex, scaled to the 3D area.
Result<std::vector<Eigen::Vector2d>> lscm(const WorkMesh& mesh);

struct RasterParams {
  int image_size = 4096;  // pixels along the longer side of the UV box (the paper's 4096 x 4096)
  int margin_px = 4;
  // Normal map from the faces' own normals (flat: a crease stays sharp however coarse the mesh) or from
  // interpolated vertex normals (smooth: a crease spreads over the triangles next to it).
  bool flat_normals = true;
};

// The unwrapped maps and the way back to 3D. Pixel (x, y) has its centre at uv_origin +
// pixel_m * (x + 0.5, height - y - 0.5): rows run top (largest v) to bottom.
struct Raster {
  int width = 0;
  int height = 0;
  double pixel_m = 0.0;
  Eigen::Vector2d uv_origin = Eigen::Vector2d::Zero();
  std::vector<std::int32_t> triangle;  // per pixel: face index, -1 where no triangle covers the centre
  std::vector<float> bary1, bary2;     // barycentric weights of the face's vertices 1 and 2
  Planes<std::uint8_t> texture;        // 3 channels 0..255 (empty: geometry only)
  ImageF normal;                       // 3 channels, unit normal components in [-1, 1]
  Mask mask;                           // 1 where a triangle covers the pixel
  std::size_t overlap_pixels = 0;      // pixel centres covered by more than one triangle
  std::size_t covered_pixels = 0;
};

// Image size for a UV box at `image_size` (the longer side), and the bytes the maps and the filters
// will need, so that a too-large request is refused before anything is allocated.
struct RasterSize {
  int width = 0;
  int height = 0;
  double pixel_m = 0.0;
  std::uint64_t bytes = 0;
};
RasterSize plan_raster(const Eigen::Vector2d& uv_min, const Eigen::Vector2d& uv_max, const RasterParams& params, bool colour);
Result<Raster> rasterize(const WorkMesh& mesh, const UvMap& uv, const RasterParams& params);
// Continuous pixel coordinates (x right, y down, pixel centres at .5) of a UV point.
Eigen::Vector2d uv_to_pixel(const Raster& raster, const Eigen::Vector2d& uv);
// The normal map as stored in normal.png: rgb = (n + 1) / 2 x 255, so v = 2 rgb / 255 - 1.
Planes<std::uint8_t> encode_normal_map(const ImageF& normal, const Mask& mask);

// ---------------------------------------------------------------- 3. rolling guidance filter

struct RgfParams {
  double sigma_s = 5.0;        // pixels
  double sigma_r = 0.05;       // on images scaled to [0, 1]
  int iterations = 10;         // the Gaussian counts as the first
  double radius_sigmas = 2.0;  // kernel radius = ceil(radius_sigmas x sigma_s)
};

// Zhang et al. (2014), as the trace paper describes it: J1 = Gaussian(I) removes small structures, then
// J(t+1) = JointBilateral(I, guide J(t)) recovers the large edges. The joint bilateral runs separably (a
// horizontal then a vertical pass, both guided by J(t)), an approximation documented in
// docs/processing-traces.md and checked against the full 2D filter in the tests. Pixels outside `mask`
// carry no weight and come out 0. Channels are filtered together (one range distance over all channels).
ImageF rolling_guidance_filter(const ImageF& input, const Mask& mask, const RgfParams& params);
ImageF gaussian_masked(const ImageF& input, const Mask& mask, double sigma_s, int radius);
ImageF joint_bilateral_separable(const ImageF& input, const ImageF& guide, const Mask& mask, double sigma_s, double sigma_r, int radius);
// The textbook 2D joint bilateral (O(r^2) per pixel): the reference the tests compare against.
ImageF joint_bilateral_reference(const ImageF& input, const ImageF& guide, const Mask& mask, double sigma_s, double sigma_r, int radius);

// ---------------------------------------------------------------- 4./5. gradients and MSEdge

struct Gradient {
  ImageF gx, gy;  // one channel each; 0 outside the valid region
};

// Eq. 1: grey = (R x 30 + G x 59 + B x 11) / 100 of a 3-channel image in 0..255 (or 0..1: any scale).
ImageF grey_eq1(const ImageF& rgb);
// Eqs. 2-3: Gx = (c + 2f + i) - (a + 2d + g), Gy = (a + 2b + c) - (g + 2h + i) over the 3x3 window
// a b c / d e f / g h i. Zero where the window leaves `valid`.
Gradient sobel(const ImageF& grey, const Mask& valid);
// Eqs. 4-6: the same windows with grey differences replaced by the angle (degrees) between the normals,
// theta_12 = arccos(v1 . v2 / (|v1| |v2|)): Gx = theta_ac + 2 theta_df + theta_ig, Gy = theta_ag +
// 2 theta_bh + theta_ci. The angles have no sign, which Canny's non-maximum suppression needs to tell the
// two diagonals apart: gx gets the sign of the change of the normal along x projected on its change along
// y, the magnitude stays the paper's.
Gradient normal_angle_gradient(const ImageF& normals, const Mask& valid);

struct MsEdgeParams {
  std::vector<double> scales{1.0, 0.5, 0.25};  // pyramid levels as factors of the full size
  double low = 50.0;    // Canny thresholds on the gradient magnitude (grey levels x Sobel gain, or degrees)
  double high = 100.0;  // the paper's default: 2 x low
  // The fused edges are closed (dilate + erode with a square of side 2 close_px + 1) before thinning, so that the
  // two parallel edges of a thin line (a trace a few pixels wide) become one band and thin to one chain.
  int close_px = 4;
  // Edges closer than this to the edge of the map are dropped: the outline of a scan is not a trace, and
  // the triangles along it (long, thin, tilted) give false normal changes.
  int border_px = 6;
};

struct MsEdgeResult {
  Mask fused;                          // edges of every scale at full size, before thinning (0/255)
  Mask thinned;                        // after Guo-Hall thinning (0/255)
  std::vector<std::size_t> edge_pixels;  // per scale, at that scale
};
// Multi-scale Canny edge chains: an area-averaged pyramid, Canny per level on the level's gradients,
// the levels' edges scaled back (nearest) and ORed at full size, closed (close_px), Guo-Hall thinning.
// Texture: `image` is the eq. 1 grey (0..255); normal: unit normals, 3 channels.
enum class EdgeSource { texture, normal };
Result<MsEdgeResult> msedge(const ImageF& image, const Mask& valid, EdgeSource source, const MsEdgeParams& params);
// Canny on given gradients (OpenCV, L2 magnitude), 0/255.
Mask canny(const Gradient& gradient, const Mask& valid, double low, double high);
// Downsampling by area averaging inside `valid` (normals are renormalised by the caller).
void downsample_masked(const ImageF& image, const Mask& valid, int width, int height, ImageF& out, Mask& out_valid);

// Guo-Hall thinning, the same result as cv::ximgproc::thinning(THINNING_GUOHALL) (the tests compare
// them), but visiting only the pixels on the current border instead of the whole image per pass.
// Input: nonzero = foreground; output 0/255. Border rows and columns are never removed (as in OpenCV).
Mask guo_hall_thinning(const Mask& binary);

// ---------------------------------------------------------------- 6. chains and fusion

using Pixel = std::array<int, 2>;  // x, y
using Chain = std::vector<Pixel>;

struct LinkParams {
  int spur_px = 8;               // end branches shorter than this at a junction are dropped
  double merge_angle_deg = 40.0; // chains meeting at a junction are joined when they continue within this
};
// Links a one-pixel-wide skeleton into chains. First split at end points and junctions (pixels with three
// or more branches; diagonal links that shortcut two 4-connected steps are ignored, so staircase corners
// are not junctions), then short spurs are pruned and the chains at each junction joined pairwise where
// one continues the other (two left at a junction always join). Closed loops come out as chains whose
// first and last pixels coincide.
std::vector<Chain> link_chains(const Mask& skeleton, const LinkParams& params = {});

struct FusionResult {
  std::vector<Chain> normal;           // all normal-map chains
  std::vector<Chain> texture_kept;
  std::vector<Chain> texture_dropped;  // more than `overlap` of their pixels next to a normal chain
  std::vector<double> texture_overlap; // share per texture chain (kept, then dropped order)
};
// The paper's rule: a texture chain is discarded when more than `overlap` of its pixels have a normal-map
// chain pixel within `radius_px` (Chebyshev distance; the paper's "neighbouring pixels" is radius 1).
FusionResult fuse(std::vector<Chain> normal, std::vector<Chain> texture, int width, int height, double overlap, int radius_px);

}  // namespace lithoscan::processing::traces
