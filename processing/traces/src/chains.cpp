// SPDX-License-Identifier: GPL-3.0-or-later
// Stage 6 in pixels: skeleton -> chains, and the fusion rule of the paper.
#include <algorithm>

#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {

std::vector<Chain> link_chains(const Mask& skeleton) {
  const int W = skeleton.width, H = skeleton.height;
  auto on = [&](int x, int y) { return x >= 0 && y >= 0 && x < W && y < H && skeleton.at(x, y) != 0; };
  static constexpr int dx[8] = {1, 1, 0, -1, -1, -1, 0, 1};
  static constexpr int dy[8] = {0, 1, 1, 1, 0, -1, -1, -1};
  // Link directions per pixel: 4-neighbours always; a diagonal only when neither pixel of the two
  // 4-connected steps it shortcuts is set.
  auto linked = [&](int x, int y, int d) {
    const int nx = x + dx[d], ny = y + dy[d];
    if (!on(nx, ny)) return false;
    if (d % 2 == 1) return !on(x + dx[d], y) && !on(x, y + dy[d]);
    return true;
  };
  std::vector<std::uint8_t> links(skeleton.pixels(), 0), used(skeleton.pixels(), 0);
  std::vector<std::uint8_t> degree(skeleton.pixels(), 0);
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      if (!on(x, y)) continue;
      std::uint8_t l = 0, n = 0;
      for (int d = 0; d < 8; ++d) {
        if (linked(x, y, d)) {
          l = static_cast<std::uint8_t>(l | (1u << d));
          ++n;
        }
      }
      const auto p = static_cast<std::size_t>(y) * static_cast<std::size_t>(W) + static_cast<std::size_t>(x);
      links[p] = l;
      degree[p] = n;
    }
  }
  auto index = [&](int x, int y) { return static_cast<std::size_t>(y) * static_cast<std::size_t>(W) + static_cast<std::size_t>(x); };
  std::vector<Chain> chains;
  // Walks from (x, y) leaving in direction d until a pixel that is not a plain chain pixel (degree != 2)
  // or the start again.
  auto walk = [&](int x, int y, int d) {
    Chain c{{x, y}};
    int cx = x, cy = y, cd = d;
    for (;;) {
      used[index(cx, cy)] |= static_cast<std::uint8_t>(1u << cd);
      const int nx = cx + dx[cd], ny = cy + dy[cd];
      used[index(nx, ny)] |= static_cast<std::uint8_t>(1u << ((cd + 4) % 8));
      c.push_back({nx, ny});
      cx = nx;
      cy = ny;
      if (degree[index(cx, cy)] != 2 || (cx == x && cy == y)) break;
      int next = -1;
      for (int e = 0; e < 8; ++e) {
        if ((links[index(cx, cy)] >> e & 1u) && !(used[index(cx, cy)] >> e & 1u)) {
          next = e;
          break;
        }
      }
      if (next < 0) break;
      cd = next;
    }
    return c;
  };
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      if (!on(x, y)) continue;
      const auto p = index(x, y);
      if (degree[p] == 2) continue;
      if (degree[p] == 0) {
        chains.push_back({{x, y}});
        continue;
      }
      for (int d = 0; d < 8; ++d) {
        if ((links[p] >> d & 1u) && !(used[p] >> d & 1u)) chains.push_back(walk(x, y, d));
      }
    }
  }
  // Closed loops: every pixel has two links and none has been walked.
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const auto p = index(x, y);
      if (!on(x, y) || degree[p] != 2 || used[p] != 0) continue;
      for (int d = 0; d < 8; ++d) {
        if (links[p] >> d & 1u) {
          chains.push_back(walk(x, y, d));
          break;
        }
      }
    }
  }
  return chains;
}

FusionResult fuse(std::vector<Chain> normal, std::vector<Chain> texture, int width, int height, double overlap, int radius_px) {
  FusionResult r;
  Mask near(width, height, 1, 0);
  for (const auto& c : normal) {
    for (const auto& p : c) {
      for (int j = -radius_px; j <= radius_px; ++j) {
        const int y = p[1] + j;
        if (y < 0 || y >= height) continue;
        for (int i = -radius_px; i <= radius_px; ++i) {
          const int x = p[0] + i;
          if (x >= 0 && x < width) near.at(x, y) = 1;
        }
      }
    }
  }
  std::vector<double> kept_share, dropped_share;
  for (auto& c : texture) {
    std::size_t hits = 0;
    for (const auto& p : c) hits += near.at(p[0], p[1]);
    const double share = c.empty() ? 0.0 : static_cast<double>(hits) / static_cast<double>(c.size());
    if (share > overlap) {
      r.texture_dropped.push_back(std::move(c));
      dropped_share.push_back(share);
    } else {
      r.texture_kept.push_back(std::move(c));
      kept_share.push_back(share);
    }
  }
  r.texture_overlap = std::move(kept_share);
  r.texture_overlap.insert(r.texture_overlap.end(), dropped_share.begin(), dropped_share.end());
  r.normal = std::move(normal);
  return r;
}

}  // namespace lithoscan::processing::traces
