// SPDX-License-Identifier: GPL-3.0-or-later
// Multi-station registration (register.hpp). Formulas: point-to-plane ICP as Chen and Medioni (1992)
// and Low (2004, "Linear least-squares optimization for point-to-plane ICP surface registration")
// linearise it; Tukey's biweight with the scale from the median absolute deviation; the degeneracy
// check and solution projection after Zhang, Kaess and Singh (ICRA 2016); the pose graph as in
// Grisetti et al. ("A tutorial on graph-based SLAM", 2010), with numerical Jacobians.
#include "lithoscan/processing/register.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <numeric>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/parallel.hpp"
#include "lithoscan/processing/mesh/kdtree.hpp"
#include "lithoscan/processing/tunnel/stages.hpp"

namespace lithoscan::processing::registration {
namespace {

using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;

constexpr double kRegNormalCos = 0.8660254037844387;  // normals within 30 deg agree
constexpr double kRegDegenerateWeight = 1e-5;           // of the largest eigenvalue: an unconstrained direction's weight

// A voxel-reduced scan with its normals and kd-tree.
struct RegCloud {
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Vector3d> normals;  // zero where the neighbourhood is not a surface
  mesh::KdTree tree;
};

RegCloud reg_prepare(std::span<const Eigen::Vector3d> raw, const RegisterOptions& o) {
  RegCloud c;
  const auto kept = tunnel::improved_voxel_filter(raw, o.voxel_m);
  c.points.reserve(kept.kept.size());
  for (const auto i : kept.kept) c.points.push_back(raw[i]);
  c.tree = mesh::KdTree(c.points);
  c.normals.assign(c.points.size(), Eigen::Vector3d::Zero());
  const std::size_t k = std::clamp<std::size_t>(o.normal_neighbours, 5, mesh::KdTree::kMaxK);
  parallel_for(0, c.points.size(), [&](std::size_t i) {
    std::uint32_t idx[mesh::KdTree::kMaxK];
    float d2[mesh::KdTree::kMaxK];
    const std::size_t n = c.tree.knn(c.points[i], k, idx, d2);
    if (n < 5) return;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (std::size_t j = 0; j < n; ++j) mean += c.points[idx[j]];
    mean /= static_cast<double>(n);
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (std::size_t j = 0; j < n; ++j) {
      const Eigen::Vector3d d = c.points[idx[j]] - mean;
      cov += d * d.transpose();
    }
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
    es.computeDirect(cov);
    const Eigen::Vector3d ev = es.eigenvalues();  // ascending
    const double sum = ev.sum();
    if (!(sum > 0.0)) return;
    // A surface: thin across (smallest << sum) and not a line (middle not << largest).
    if (ev[0] > 0.08 * sum || ev[1] < 0.05 * ev[2]) return;
    c.normals[i] = es.eigenvectors().col(0).normalized();
  });
  return c;
}

// Source points used for a pair: a uniform subset of the reduced cloud (those with normals first).
std::vector<std::uint32_t> reg_subset(const RegCloud& c, std::size_t max_points) {
  std::vector<std::uint32_t> with;
  with.reserve(c.points.size());
  for (std::uint32_t i = 0; i < c.points.size(); ++i) {
    if (c.normals[i].squaredNorm() > 0.5) with.push_back(i);
  }
  if (with.size() <= max_points || max_points == 0) return with;
  std::vector<std::uint32_t> out;
  out.reserve(max_points);
  const double step = static_cast<double>(with.size()) / static_cast<double>(max_points);
  for (std::size_t j = 0; j < max_points; ++j) out.push_back(with[static_cast<std::size_t>(static_cast<double>(j) * step)]);
  return out;
}

Eigen::Matrix3d reg_exp(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

Eigen::Vector3d reg_log(const Eigen::Matrix3d& r) {
  const Eigen::AngleAxisd aa(r);
  return aa.angle() * aa.axis();
}

// The linearised point-to-plane system of one pair at transform T (source -> target), the rotation
// about `centre` scaled by `scale` (so the six unknowns have one unit, metres).
struct RegSystem {
  Mat6 h = Mat6::Zero();
  Vec6 g = Vec6::Zero();
  double weight = 0.0, sigma = 0.0, rms = 0.0;
  std::size_t within_gate = 0, inliers = 0, used = 0;
};

// The rotation's parametrisation of a pair: about the principal axes of the overlap's points (columns
// of `axes`) through their centroid, each angle times the RMS distance of the points from that axis
// (`lever`), so that the six unknowns are all displacements in metres and a rotation about a tunnel's
// axis is weighed by the tunnel's radius, not by the overlap's length.
struct RegFrame {
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();
  Eigen::Vector3d lever = Eigen::Vector3d::Ones();
  [[nodiscard]] Eigen::Vector3d omega(const Eigen::Vector3d& x) const { return axes * x.cwiseQuotient(lever); }
  [[nodiscard]] Eigen::Vector3d scaled(const Eigen::Vector3d& w) const { return (axes.transpose() * w).cwiseProduct(lever); }
};

struct RegPairSetup {
  const RegCloud* target = nullptr;
  const RegCloud* source = nullptr;
  std::vector<std::uint32_t> subset;
  RegFrame frame;
};

RegSystem reg_linearise(const RegPairSetup& s, const Eigen::Isometry3d& t, double gate, double noise_floor) {
  const std::size_t n = s.subset.size();
  std::vector<double> r(n, std::numeric_limits<double>::quiet_NaN());
  std::vector<Vec6> jac(n);
  const Eigen::Matrix3d rot = t.linear();
  const Eigen::Vector3d tr = t.translation();
  const double gate2 = gate * gate;
  parallel_for(0, n, [&](std::size_t j) {
    const std::uint32_t i = s.subset[j];
    const Eigen::Vector3d p = rot * s.source->points[i] + tr;
    std::uint32_t idx = 0;
    float d2 = 0;
    if (s.target->tree.knn(p, 1, &idx, &d2) != 1 || static_cast<double>(d2) > gate2) return;
    const Eigen::Vector3d& nq = s.target->normals[idx];
    if (nq.squaredNorm() < 0.5) return;
    if (std::fabs((rot * s.source->normals[i]).dot(nq)) < kRegNormalCos) return;
    r[j] = nq.dot(p - s.target->points[idx]);
    Vec6 jj;
    jj.head<3>() = (s.frame.axes.transpose() * (p - s.frame.centre).cross(nq)).cwiseQuotient(s.frame.lever);
    jj.tail<3>() = nq;
    jac[j] = jj;
  });
  RegSystem sys;
  sys.used = n;
  std::vector<double> absr;
  absr.reserve(n);
  for (std::size_t j = 0; j < n; ++j) {
    if (!std::isnan(r[j])) absr.push_back(std::fabs(r[j]));
  }
  sys.within_gate = absr.size();
  if (absr.size() < 12) return sys;
  auto mid = absr.begin() + static_cast<std::ptrdiff_t>(absr.size() / 2);
  std::nth_element(absr.begin(), mid, absr.end());
  sys.sigma = std::max(noise_floor, 1.4826 * *mid);
  const double c = 4.685 * sys.sigma;
  double sum2 = 0.0;
  for (std::size_t j = 0; j < n; ++j) {
    if (std::isnan(r[j])) continue;
    const double a = std::fabs(r[j]);
    if (a >= c) continue;
    const double u = r[j] / c;
    const double w = (1.0 - u * u) * (1.0 - u * u);
    sys.h.noalias() += w * jac[j] * jac[j].transpose();
    sys.g.noalias() += w * r[j] * jac[j];
    sys.weight += w;
    if (a <= 3.0 * sys.sigma) {
      ++sys.inliers;
      sum2 += r[j] * r[j];
    }
  }
  sys.rms = sys.inliers > 0 ? std::sqrt(sum2 / static_cast<double>(sys.inliers)) : 0.0;
  return sys;
}

// Eigen-decomposition of the normalised normal matrix: the constrained directions and the ratios.
struct RegSpectrum {
  Eigen::SelfAdjointEigenSolver<Mat6> es;
  std::array<double, 6> ratio{};
  std::array<bool, 6> constrained{};
};

RegSpectrum reg_spectrum(const Mat6& h, double threshold) {
  RegSpectrum sp;
  sp.es.compute(h);
  const double top = std::max(sp.es.eigenvalues()[5], 1e-300);
  for (int k = 0; k < 6; ++k) {
    sp.ratio[static_cast<std::size_t>(k)] = std::max(0.0, sp.es.eigenvalues()[k] / top);
    sp.constrained[static_cast<std::size_t>(k)] = sp.ratio[static_cast<std::size_t>(k)] >= threshold;
  }
  return sp;
}

// The left update in the pair's parametrisation x = (scaled w, v): p -> R(w) (p - c) + c + v.
Eigen::Isometry3d reg_update(const Vec6& x, const RegFrame& f) {
  Eigen::Isometry3d d = Eigen::Isometry3d::Identity();
  d.linear() = reg_exp(f.omega(x.head<3>()));
  d.translation() = f.centre - d.linear() * f.centre + x.tail<3>();
  return d;
}

// The inverse map: x of a transform D near the identity.
Vec6 reg_coordinates(const Eigen::Isometry3d& d, const RegFrame& f) {
  Vec6 x;
  x.head<3>() = f.scaled(reg_log(d.linear()));
  x.tail<3>() = d.translation() + d.linear() * f.centre - f.centre;
  return x;
}

struct RegPairRun {
  PairResult stats;
  Eigen::Isometry3d transform = Eigen::Isometry3d::Identity();
  Mat6 information = Mat6::Zero();  // J^T W J / sigma^2, degenerate directions down-weighted
  RegFrame frame;
  bool usable = false;
};

std::vector<Direction> reg_directions(const RegSpectrum& sp, const RegFrame& f, const Eigen::Matrix3d& to_project) {
  std::vector<Direction> out;
  for (int k = 0; k < 6; ++k) {
    if (sp.constrained[static_cast<std::size_t>(k)]) continue;
    const Vec6 v = sp.es.eigenvectors().col(k);
    Direction d;
    d.translation = v.tail<3>().norm() >= v.head<3>().norm();
    Eigen::Vector3d axis = d.translation ? Eigen::Vector3d(v.tail<3>()) : f.omega(v.head<3>());
    axis = to_project * axis.normalized();
    // A sign convention so that the report reads the same from run to run: the largest component positive.
    int big = 0;
    axis.cwiseAbs().maxCoeff(&big);
    if (axis[big] < 0) axis = -axis;
    d.axis = axis;
    d.ratio = sp.ratio[static_cast<std::size_t>(k)];
    out.push_back(d);
  }
  return out;
}

RegPairRun reg_icp(const RegCloud& target, const RegCloud& source, const Eigen::Isometry3d& initial, const RegisterOptions& o,
                   const Eigen::Matrix3d& to_project) {
  RegPairRun run;
  RegPairSetup s;
  s.target = &target;
  s.source = &source;
  s.subset = reg_subset(source, o.max_source_points);
  // Centroid and principal axes of the source points in the target frame at the start: the rotation's pivot.
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto i : s.subset) c += initial * source.points[i];
  if (!s.subset.empty()) c /= static_cast<double>(s.subset.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto i : s.subset) {
    const Eigen::Vector3d d = initial * source.points[i] - c;
    cov += d * d.transpose();
  }
  if (!s.subset.empty()) cov /= static_cast<double>(s.subset.size());
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> pca(cov);
  s.frame.centre = c;
  s.frame.axes = pca.eigenvectors();
  if (s.frame.axes.determinant() < 0) s.frame.axes.col(0) = -s.frame.axes.col(0);
  const Eigen::Vector3d var = pca.eigenvalues().cwiseMax(0.0);
  for (int k = 0; k < 3; ++k) s.frame.lever[k] = std::max(0.1, std::sqrt(var.sum() - var[k]));
  run.frame = s.frame;
  const double min_gate = o.min_distance_m > 0 ? o.min_distance_m : 2.0 * o.voxel_m;
  double gate = std::max(o.max_distance_m, min_gate);
  Eigen::Isometry3d t = initial;
  RegSystem sys;
  int it = 0;
  bool converged = false;
  for (; it < o.max_iterations; ++it) {
    sys = reg_linearise(s, t, gate, o.noise_floor_m);
    if (sys.weight <= 0.0) break;
    const RegSpectrum sp = reg_spectrum(sys.h / sys.weight, o.degenerate_ratio);
    Vec6 x = Vec6::Zero();
    for (int k = 0; k < 6; ++k) {
      if (!sp.constrained[static_cast<std::size_t>(k)]) continue;
      const Vec6 v = sp.es.eigenvectors().col(k);
      x -= v * (v.dot(sys.g) / (sp.es.eigenvalues()[k] * sys.weight));
    }
    t = reg_update(x, s.frame) * t;
    const bool small = x.norm() < 1e-7;
    if (gate <= min_gate && small) {
      converged = true;
      ++it;
      break;
    }
    // Shrink the gate as the fit settles (never below the reduced clouds' spacing).
    if (x.norm() < 0.25 * gate) gate = std::max(min_gate, 0.7 * gate);
  }
  sys = reg_linearise(s, t, min_gate, o.noise_floor_m);
  run.transform = t;
  auto& st = run.stats;
  st.iterations = it;
  st.converged = converged;
  st.relative = t;
  st.correspondences = sys.inliers;
  st.overlap = s.subset.empty() ? 0.0 : static_cast<double>(sys.within_gate) / static_cast<double>(s.subset.size());
  st.inlier_fraction = sys.within_gate ? static_cast<double>(sys.inliers) / static_cast<double>(sys.within_gate) : 0.0;
  st.icp_rms_m = sys.rms;
  st.rms_m = sys.rms;
  if (sys.weight > 0.0) {
    const RegSpectrum sp = reg_spectrum(sys.h / sys.weight, o.degenerate_ratio);
    for (int k = 0; k < 6; ++k) st.eigenvalues[static_cast<std::size_t>(k)] = sp.ratio[static_cast<std::size_t>(k)];
    st.unconstrained = reg_directions(sp, s.frame, to_project);
    // A direction the pair does not fix keeps the start's value (ICP did not move along it), with a
    // weight small enough that a pair which does fix it wins, large enough that the leakage of the
    // nearly degenerate constrained directions cannot drag the stations along it.
    Mat6 info = Mat6::Zero();
    const double top = sp.es.eigenvalues()[5];
    for (int k = 0; k < 6; ++k) {
      const Vec6 v = sp.es.eigenvectors().col(k);
      const double lambda = sp.constrained[static_cast<std::size_t>(k)] ? sp.es.eigenvalues()[k] : kRegDegenerateWeight * top;
      info += lambda * v * v.transpose();
    }
    run.information = info / (sys.sigma * sys.sigma);
    run.usable = sys.inliers >= 50;
  }
  return run;
}

double reg_overlap(const RegCloud& target, const RegCloud& source, const Eigen::Isometry3d& t, double gate) {
  const std::size_t n = source.points.size();
  if (n == 0) return 0.0;
  const std::size_t stride = std::max<std::size_t>(1, n / 4000);
  std::size_t hits = 0, tried = 0;
  for (std::size_t i = 0; i < n; i += stride) {
    std::uint32_t idx = 0;
    float d2 = 0;
    ++tried;
    if (target.tree.knn(t * source.points[i], 1, &idx, &d2) == 1 && static_cast<double>(d2) <= gate * gate) ++hits;
  }
  return static_cast<double>(hits) / static_cast<double>(tried);
}

// Pose-graph residual of one pair: the transform that maps the measured relative pose onto the current
// one, in the pair's centred coordinates.
Vec6 reg_edge_error(const Eigen::Isometry3d& ta, const Eigen::Isometry3d& tb, const RegPairRun& e) {
  const Eigen::Isometry3d d = (ta.inverse() * tb) * e.transform.inverse();
  return reg_coordinates(d, e.frame);
}

Eigen::Isometry3d reg_right(const Eigen::Isometry3d& t, const Vec6& x) {
  Eigen::Isometry3d d = Eigen::Isometry3d::Identity();
  d.linear() = reg_exp(x.head<3>());
  d.translation() = x.tail<3>();
  return t * d;
}

struct RegEdge {
  std::size_t a = 0, b = 0;
  const RegPairRun* run = nullptr;
};

// Gauss-Newton with Levenberg damping over the stations' poses (right perturbations, the first fixed),
// and a weak prior towards the rough poses that holds the directions no pair constrains.
int reg_global_fit(std::vector<Eigen::Isometry3d>& poses, const std::vector<Eigen::Isometry3d>& rough, const std::vector<RegEdge>& edges) {
  const std::size_t n = poses.size();
  if (n < 2) return 0;
  const std::size_t dim = 6 * (n - 1);
  double trace = 0.0;
  for (const auto& e : edges) trace += e.run->information.trace() / 6.0;
  const double prior = std::max(1e-12, 1e-9 * trace / static_cast<double>(std::max<std::size_t>(1, edges.size())));
  constexpr double kPriorLever = 10.0;  // metres: a rotation's weight as the shift it makes at 10 m
  auto prior_error = [&](std::size_t i, const Eigen::Isometry3d& t) {
    Vec6 e;
    e.head<3>() = kPriorLever * reg_log(rough[i].linear().transpose() * t.linear());
    e.tail<3>() = rough[i].linear().transpose() * (t.translation() - rough[i].translation());
    return e;
  };
  auto cost_of = [&](const std::vector<Eigen::Isometry3d>& p) {
    double c = 0.0;
    for (const auto& e : edges) {
      const Vec6 r = reg_edge_error(p[e.a], p[e.b], *e.run);
      c += r.dot(e.run->information * r);
    }
    for (std::size_t i = 1; i < n; ++i) c += prior * prior_error(i, p[i]).squaredNorm();
    return c;
  };
  double mu = 1e-6;
  double cost = cost_of(poses);
  int iterations = 0;
  constexpr double kH = 1e-6;
  for (int it = 0; it < 50; ++it) {
    ++iterations;
    Eigen::MatrixXd a = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(dim), static_cast<Eigen::Index>(dim));
    Eigen::VectorXd b = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(dim));
    for (const auto& e : edges) {
      const Vec6 r0 = reg_edge_error(poses[e.a], poses[e.b], *e.run);
      Eigen::Matrix<double, 6, 12> j;
      for (int k = 0; k < 12; ++k) {
        Vec6 dx = Vec6::Zero();
        dx[k % 6] = kH;
        const bool on_a = k < 6;
        const auto ta_p = on_a ? reg_right(poses[e.a], dx) : poses[e.a];
        const auto tb_p = on_a ? poses[e.b] : reg_right(poses[e.b], dx);
        const auto ta_m = on_a ? reg_right(poses[e.a], -dx) : poses[e.a];
        const auto tb_m = on_a ? poses[e.b] : reg_right(poses[e.b], -dx);
        j.col(k) = (reg_edge_error(ta_p, tb_p, *e.run) - reg_edge_error(ta_m, tb_m, *e.run)) / (2.0 * kH);
      }
      const Eigen::Matrix<double, 12, 12> jtj = j.transpose() * e.run->information * j;
      const Eigen::Matrix<double, 12, 1> jtr = j.transpose() * e.run->information * r0;
      const std::size_t idx[2] = {e.a, e.b};
      for (int u = 0; u < 2; ++u) {
        if (idx[u] == 0) continue;
        const auto ru = static_cast<Eigen::Index>(6 * (idx[u] - 1));
        b.segment<6>(ru) += jtr.segment<6>(6 * u);
        for (int v = 0; v < 2; ++v) {
          if (idx[v] == 0) continue;
          const auto rv = static_cast<Eigen::Index>(6 * (idx[v] - 1));
          a.block<6, 6>(ru, rv) += jtj.block<6, 6>(6 * u, 6 * v);
        }
      }
    }
    for (std::size_t i = 1; i < n; ++i) {
      // The prior's Jacobian is close to the identity (scaled) near the rough pose.
      const auto ri = static_cast<Eigen::Index>(6 * (i - 1));
      const Vec6 e = prior_error(i, poses[i]);
      Vec6 wdiag;
      wdiag << kPriorLever * kPriorLever, kPriorLever * kPriorLever, kPriorLever * kPriorLever, 1, 1, 1;
      for (int k = 0; k < 6; ++k) {
        a(ri + k, ri + k) += prior * wdiag[k];
        b(ri + k) += prior * (k < 3 ? kPriorLever : 1.0) * e[k];
      }
    }
    bool accepted = false;
    Eigen::VectorXd step;
    for (int tries = 0; tries < 10 && !accepted; ++tries) {
      Eigen::MatrixXd damped = a;
      for (Eigen::Index k = 0; k < damped.rows(); ++k) damped(k, k) += mu * std::max(a(k, k), 1e-12);
      step = damped.ldlt().solve(-b);
      std::vector<Eigen::Isometry3d> trial = poses;
      for (std::size_t i = 1; i < n; ++i) trial[i] = reg_right(poses[i], step.segment<6>(static_cast<Eigen::Index>(6 * (i - 1))));
      const double c = cost_of(trial);
      if (c <= cost) {
        poses = std::move(trial);
        cost = c;
        mu = std::max(1e-9, mu * 0.3);
        accepted = true;
      } else {
        mu *= 10.0;
      }
    }
    if (!accepted || step.norm() < 1e-10) break;
  }
  return iterations;
}

}  // namespace

std::string Direction::describe() const {
  return fmt::format("{} {} ({:.2f}, {:.2f}, {:.2f}) unconstrained", translation ? "translation" : "rotation", translation ? "along" : "about",
                     axis.x(), axis.y(), axis.z());
}

IcpResult icp_point_to_plane(std::span<const Eigen::Vector3d> target, std::span<const Eigen::Vector3d> source,
                             const Eigen::Isometry3d& initial, const RegisterOptions& options) {
  const RegCloud t = reg_prepare(target, options);
  const RegCloud s = reg_prepare(source, options);
  const RegPairRun run = reg_icp(t, s, initial, options, Eigen::Matrix3d::Identity());
  return {run.transform, run.stats};
}

Result<RegisterResult> register_scans(std::span<const ScanInput> scans, const RegisterOptions& o) {
  if (scans.size() < 2) return fail(Errc::invalid_argument, "registration needs at least two scans ({} given)", scans.size());
  if (!(o.voxel_m > 0.0) || !(o.max_distance_m > 0.0)) {
    return fail(Errc::invalid_argument, "registration: the voxel ({} m) and the correspondence distance ({} m) must be positive", o.voxel_m,
                o.max_distance_m);
  }
  for (const auto& s : scans) {
    if (s.points.size() < 100) return fail(Errc::invalid_argument, "{}: {} points, too few to register (at least 100)", s.name, s.points.size());
  }
  RegisterResult res;
  auto t0 = std::chrono::steady_clock::now();
  std::vector<RegCloud> clouds;
  clouds.reserve(scans.size());
  for (const auto& s : scans) {
    clouds.push_back(reg_prepare(s.points, o));
    res.reduced_points.push_back(clouds.back().points.size());
  }
  res.prepare_seconds = seconds_since(t0);
  t0 = std::chrono::steady_clock::now();
  const std::size_t n = scans.size();
  std::vector<Eigen::Isometry3d> rough(n);
  for (std::size_t i = 0; i < n; ++i) rough[i] = scans[i].initial;
  // Pairs: every two scans whose reduced clouds overlap at the rough poses.
  struct Candidate {
    std::size_t a, b;
    double overlap;
  };
  std::vector<Candidate> candidates;
  std::vector<double> best(n, 0.0);
  std::vector<std::size_t> best_with(n, 0);
  for (std::size_t a = 0; a < n; ++a) {
    for (std::size_t b = a + 1; b < n; ++b) {
      const Eigen::Isometry3d rel = rough[a].inverse() * rough[b];
      const double ov = std::max(reg_overlap(clouds[a], clouds[b], rel, o.max_distance_m),
                                 reg_overlap(clouds[b], clouds[a], rel.inverse(), o.max_distance_m));
      if (ov > best[a]) {
        best[a] = ov;
        best_with[a] = b;
      }
      if (ov > best[b]) {
        best[b] = ov;
        best_with[b] = a;
      }
      if (ov >= o.min_overlap) candidates.push_back({a, b, ov});
    }
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (best[i] < o.min_overlap) {
      return fail(Errc::invalid_argument, "{}: no overlap with any other scan at the rough poses (best {:.1f} % with {}; at least {:.1f} % needed)",
                  scans[i].name, 100.0 * best[i], scans[best_with[i]].name, 100.0 * o.min_overlap);
    }
  }
  std::vector<RegPairRun> runs(candidates.size());
  for (std::size_t k = 0; k < candidates.size(); ++k) {
    const auto& c = candidates[k];
    runs[k] = reg_icp(clouds[c.a], clouds[c.b], rough[c.a].inverse() * rough[c.b], o, rough[c.a].linear());
    runs[k].stats.a = c.a;
    runs[k].stats.b = c.b;
    runs[k].stats.overlap_initial = c.overlap;
  }
  res.pairs_seconds = seconds_since(t0);
  t0 = std::chrono::steady_clock::now();
  // Connectivity of the usable pairs from the first scan.
  std::vector<RegEdge> edges;
  std::vector<std::size_t> parent(n);
  std::iota(parent.begin(), parent.end(), 0);
  auto find = [&](std::size_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (std::size_t k = 0; k < runs.size(); ++k) {
    if (!runs[k].usable) continue;
    edges.push_back({runs[k].stats.a, runs[k].stats.b, &runs[k]});
    parent[find(runs[k].stats.a)] = find(runs[k].stats.b);
  }
  for (std::size_t i = 1; i < n; ++i) {
    if (find(i) != find(0)) {
      return fail(Errc::invalid_argument, "{}: no usable overlap links it to {} (pairs with too few correspondences after ICP)", scans[i].name,
                  scans[0].name);
    }
  }
  res.poses = rough;
  res.global_iterations = reg_global_fit(res.poses, rough, edges);
  res.fit_seconds = seconds_since(t0);
  // Residuals per pair at the fitted poses.
  double sum2 = 0.0;
  std::size_t count = 0;
  for (auto& r : runs) {
    PairResult p = r.stats;
    RegPairSetup s;
    s.target = &clouds[p.a];
    s.source = &clouds[p.b];
    s.subset = reg_subset(clouds[p.b], o.max_source_points);
    s.frame = r.frame;
    const RegSystem sys = reg_linearise(s, res.poses[p.a].inverse() * res.poses[p.b], o.min_distance_m > 0 ? o.min_distance_m : 2.0 * o.voxel_m,
                                        o.noise_floor_m);
    p.rms_m = sys.rms;
    p.overlap = s.subset.empty() ? 0.0 : static_cast<double>(sys.within_gate) / static_cast<double>(s.subset.size());
    p.inlier_fraction = sys.within_gate ? static_cast<double>(sys.inliers) / static_cast<double>(sys.within_gate) : 0.0;
    p.correspondences = sys.inliers;
    // Directions in the project frame of the fitted pose of a.
    for (auto& d : p.unconstrained) d.axis = res.poses[p.a].linear() * rough[p.a].linear().transpose() * d.axis;
    sum2 += sys.rms * sys.rms * static_cast<double>(sys.inliers);
    count += sys.inliers;
    res.pairs.push_back(std::move(p));
  }
  res.rms_m = count ? std::sqrt(sum2 / static_cast<double>(count)) : 0.0;
  return res;
}

nlohmann::json report_json(std::span<const std::string> names, const RegisterResult& r) {
  nlohmann::json j;
  j["format"] = "lithoscan-register";
  j["version"] = 1;
  j["unit"] = "m";
  j["scans"] = nlohmann::json::array();
  for (std::size_t i = 0; i < r.poses.size(); ++i) {
    const Eigen::Quaterniond q(r.poses[i].linear());
    const Eigen::Vector3d t = r.poses[i].translation();
    j["scans"].push_back({{"name", i < names.size() ? names[i] : fmt::format("scan {}", i)},
                          {"reduced_points", i < r.reduced_points.size() ? r.reduced_points[i] : 0},
                          {"translation", {t.x(), t.y(), t.z()}},
                          {"rotation_wxyz", {q.w(), q.x(), q.y(), q.z()}},
                          {"fixed", i == 0}});
  }
  nlohmann::json pairs = nlohmann::json::array();
  nlohmann::json all_unconstrained = nlohmann::json::array();
  for (const auto& p : r.pairs) {
    nlohmann::json u = nlohmann::json::array();
    for (const auto& d : p.unconstrained) {
      u.push_back({{"kind", d.translation ? "translation" : "rotation"},
                   {"axis", {d.axis.x(), d.axis.y(), d.axis.z()}},
                   {"eigenvalue_ratio", d.ratio},
                   {"text", d.describe()}});
      all_unconstrained.push_back(fmt::format("{} - {}: {}", names[p.a], names[p.b], d.describe()));
    }
    const Eigen::Vector3d t = p.relative.translation();
    const Eigen::Quaterniond q(p.relative.linear());
    pairs.push_back({{"a", names[p.a]},
                     {"b", names[p.b]},
                     {"overlap_initial", p.overlap_initial},
                     {"overlap", p.overlap},
                     {"inlier_fraction", p.inlier_fraction},
                     {"rms_m", p.rms_m},
                     {"icp_rms_m", p.icp_rms_m},
                     {"correspondences", p.correspondences},
                     {"iterations", p.iterations},
                     {"converged", p.converged},
                     {"relative_translation", {t.x(), t.y(), t.z()}},
                     {"relative_rotation_wxyz", {q.w(), q.x(), q.y(), q.z()}},
                     {"eigenvalue_ratios", p.eigenvalues},
                     {"unconstrained", u}});
  }
  j["pairs"] = pairs;
  j["unconstrained"] = all_unconstrained;
  j["rms_m"] = r.rms_m;
  j["global_iterations"] = r.global_iterations;
  j["seconds"] = {{"prepare", r.prepare_seconds}, {"pairs", r.pairs_seconds}, {"fit", r.fit_seconds}};
  return j;
}

}  // namespace lithoscan::processing::registration
