// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/mesh/kdtree.hpp"

#include <algorithm>
#include <limits>
#include <numeric>

namespace lithoscan::processing::mesh {

KdTree::KdTree(std::span<const Eigen::Vector3d> points, std::size_t leaf_size) {
  if (points.empty()) return;
  origin_ = points.front();
  std::vector<Eigen::Vector3f> rel(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) rel[i] = (points[i] - origin_).cast<float>();
  index_.resize(points.size());
  std::iota(index_.begin(), index_.end(), 0u);
  pts_ = std::move(rel);  // temporarily in input order; build() permutes index_ and we reorder after
  nodes_.reserve(2 * points.size() / std::max<std::size_t>(1, leaf_size) + 1);
  build(0, static_cast<std::uint32_t>(index_.size()), std::max<std::size_t>(1, leaf_size));
  std::vector<Eigen::Vector3f> ordered(index_.size());
  for (std::size_t i = 0; i < index_.size(); ++i) ordered[i] = pts_[index_[i]];
  pts_ = std::move(ordered);
}

std::int32_t KdTree::build(std::uint32_t begin, std::uint32_t end, std::size_t leaf_size) {
  const auto id = static_cast<std::int32_t>(nodes_.size());
  nodes_.push_back(Node{});
  Node node;
  node.begin = begin;
  node.end = end;
  if (end - begin > leaf_size) {
    Eigen::Vector3f lo = pts_[index_[begin]], hi = lo;
    for (std::uint32_t i = begin; i < end; ++i) {
      lo = lo.cwiseMin(pts_[index_[i]]);
      hi = hi.cwiseMax(pts_[index_[i]]);
    }
    int axis = 0;
    (hi - lo).maxCoeff(&axis);
    const std::uint32_t mid = begin + (end - begin) / 2;
    std::nth_element(index_.begin() + begin, index_.begin() + mid, index_.begin() + end,
                     [&](std::uint32_t a, std::uint32_t b) { return pts_[a][axis] < pts_[b][axis]; });
    node.axis = static_cast<std::uint8_t>(axis);
    node.split = pts_[index_[mid]][axis];
    node.left = build(begin, mid, leaf_size);
    node.right = build(mid, end, leaf_size);
  }
  nodes_[static_cast<std::size_t>(id)] = node;
  return id;
}

std::size_t KdTree::knn(const Eigen::Vector3d& qd, std::size_t k, std::uint32_t* indices, float* d2) const noexcept {
  if (nodes_.empty() || k == 0) return 0;
  k = std::min({k, kMaxK, index_.size()});
  const Eigen::Vector3f q = (qd - origin_).cast<float>();
  // Sorted arrays of the best k (ascending distance).
  std::array<float, kMaxK> bd;
  std::array<std::uint32_t, kMaxK> bi{};
  bd.fill(std::numeric_limits<float>::max());
  std::size_t found = 0;
  struct Item {
    std::int32_t node;
    float dist;  // squared distance from q to the splitting plane on the way here (a lower bound)
  };
  std::array<Item, 128> stack;
  std::size_t top = 0;
  stack[top++] = {0, 0.0f};
  while (top > 0) {
    const Item it = stack[--top];
    if (found == k && it.dist >= bd[k - 1]) continue;
    const Node& n = nodes_[static_cast<std::size_t>(it.node)];
    if (n.left < 0) {
      for (std::uint32_t i = n.begin; i < n.end; ++i) {
        const float dd = (pts_[i] - q).squaredNorm();
        if (found < k || dd < bd[k - 1]) {
          std::size_t pos = found < k ? found++ : k - 1;
          while (pos > 0 && bd[pos - 1] > dd) {
            bd[pos] = bd[pos - 1];
            bi[pos] = bi[pos - 1];
            --pos;
          }
          bd[pos] = dd;
          bi[pos] = index_[i];
        }
      }
      continue;
    }
    const float diff = q[n.axis] - n.split;
    const std::int32_t near = diff < 0 ? n.left : n.right;
    const std::int32_t far = diff < 0 ? n.right : n.left;
    if (top + 2 > stack.size()) continue;  // depth beyond 64 levels cannot happen for < 2^64 points
    stack[top++] = {far, std::max(it.dist, diff * diff)};
    stack[top++] = {near, it.dist};
  }
  for (std::size_t i = 0; i < found; ++i) {
    indices[i] = bi[i];
    if (d2) d2[i] = bd[i];
  }
  return found;
}

}  // namespace lithoscan::processing::mesh
