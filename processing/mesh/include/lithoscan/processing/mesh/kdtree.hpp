// SPDX-License-Identifier: GPL-3.0-or-later
// A static 3D kd-tree for k-nearest-neighbour queries, the mesh toolkit's one nearest-neighbour search
// (first written for paper 001, section 2.4: tunnel mesh vertex colours from the 3 nearest rendered points). Built once over a point set (coordinates kept relative to the first
// point, so georeferenced clouds keep their precision), then queried from any number of threads: knn()
// is const and allocation-free for k <= 16. The tree adapts to the caller's points (it stores indices,
// not copies of the attributes).
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

namespace lithoscan::processing::mesh {

class KdTree {
 public:
  static constexpr std::size_t kMaxK = 16;

  KdTree() = default;
  explicit KdTree(std::span<const Eigen::Vector3d> points, std::size_t leaf_size = 12);

  [[nodiscard]] std::size_t size() const noexcept { return index_.size(); }

  // The k nearest points to q (k <= kMaxK), nearest first; returns how many were found.
  std::size_t knn(const Eigen::Vector3d& q, std::size_t k, std::uint32_t* indices, float* squared_distances) const noexcept;

 private:
  struct Node {
    float split = 0.0f;
    std::uint32_t begin = 0, end = 0;  // leaf range in index_
    std::int32_t left = -1, right = -1;
    std::uint8_t axis = 0;
  };
  std::int32_t build(std::uint32_t begin, std::uint32_t end, std::size_t leaf_size);

  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3f> pts_;   // relative to origin_, in index_ order
  std::vector<std::uint32_t> index_;   // original indices
  std::vector<Node> nodes_;
};

}  // namespace lithoscan::processing::mesh
