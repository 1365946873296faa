// SPDX-License-Identifier: GPL-3.0-or-later
// Stage 6 in pixels: skeleton -> chains, and the fusion rule of the paper.
#include <algorithm>
#include <cmath>
#include <numbers>
#include <unordered_map>

#include <Eigen/Core>

#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {

namespace {

std::vector<Chain> split_chains(const Mask& skeleton) {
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

std::uint64_t key_of(const Pixel& p) { return (static_cast<std::uint64_t>(static_cast<std::uint32_t>(p[1])) << 32) | static_cast<std::uint32_t>(p[0]); }

// Unit direction of a chain leaving its end `front` (true) or back, over up to `span` pixels.
Eigen::Vector2d leaving(const Chain& c, bool front, std::size_t span = 8) {
  const std::size_t n = c.size();
  const std::size_t k = std::min(span, n - 1);
  const Pixel& e = front ? c.front() : c.back();
  const Pixel& q = front ? c[k] : c[n - 1 - k];
  Eigen::Vector2d d(q[0] - e[0], q[1] - e[1]);
  const double l = d.norm();
  return l > 0 ? Eigen::Vector2d(d / l) : Eigen::Vector2d::Zero();
}

}  // namespace

std::vector<Chain> link_chains(const Mask& skeleton, const LinkParams& params) {
  std::vector<Chain> chains = split_chains(skeleton);
  std::vector<char> alive(chains.size(), 1);
  struct End {
    std::size_t chain;
    bool front;
  };
  std::unordered_map<std::uint64_t, std::vector<End>> ends;
  for (std::size_t i = 0; i < chains.size(); ++i) {
    if (chains[i].size() < 2) continue;
    ends[key_of(chains[i].front())].push_back({i, true});
    ends[key_of(chains[i].back())].push_back({i, false});
  }
  auto erase_end = [&](std::uint64_t key, std::size_t chain, bool front) {
    auto& v = ends[key];
    v.erase(std::remove_if(v.begin(), v.end(), [&](const End& e) { return e.chain == chain && e.front == front; }), v.end());
  };
  // Spurs: a short chain from a junction to a free end.
  for (auto& [key, list] : ends) {
    if (list.size() < 3) continue;
    for (const End e : std::vector<End>(list)) {
      const Chain& c = chains[e.chain];
      if (!alive[e.chain] || c.front() == c.back()) continue;
      const std::uint64_t other = key_of(e.front ? c.back() : c.front());
      if (ends[other].size() != 1 || c.size() >= static_cast<std::size_t>(params.spur_px) || ends[key].size() < 3) continue;
      alive[e.chain] = 0;
      erase_end(key, e.chain, e.front);
      erase_end(other, e.chain, !e.front);
    }
  }
  // Joins at junctions (and at pass-through points left by the pruning).
  const double cos_limit = std::cos(params.merge_angle_deg * std::numbers::pi / 180.0);
  std::vector<std::uint64_t> keys;
  keys.reserve(ends.size());
  for (const auto& [key, list] : ends) keys.push_back(key);
  for (std::uint64_t key : keys) {
    for (;;) {
      auto& list = ends[key];
      if (list.size() < 2) break;
      double best = -2;
      std::size_t bi = 0, bj = 0;
      for (std::size_t i = 0; i < list.size(); ++i) {
        for (std::size_t j = i + 1; j < list.size(); ++j) {
          if (list[i].chain == list[j].chain) continue;
          // Straight through: the two leave in opposite directions.
          const double c = -leaving(chains[list[i].chain], list[i].front).dot(leaving(chains[list[j].chain], list[j].front));
          if (c > best) {
            best = c;
            bi = i;
            bj = j;
          }
        }
      }
      if (best < -1.5 || (list.size() > 2 && best < cos_limit)) break;
      const End a = list[bi], b = list[bj];
      Chain ca = chains[a.chain], cb = chains[b.chain];
      if (a.front) std::reverse(ca.begin(), ca.end());  // ca now ends at the junction
      if (!b.front) std::reverse(cb.begin(), cb.end());  // cb now starts there
      ca.insert(ca.end(), cb.begin() + 1, cb.end());
      const std::uint64_t a_other = key_of(chains[a.chain][a.front ? chains[a.chain].size() - 1 : 0]);
      const std::uint64_t b_other = key_of(chains[b.chain][b.front ? chains[b.chain].size() - 1 : 0]);
      erase_end(key, a.chain, a.front);
      erase_end(key, b.chain, b.front);
      erase_end(a_other, a.chain, !a.front);
      erase_end(b_other, b.chain, !b.front);
      alive[a.chain] = alive[b.chain] = 0;
      const std::size_t id = chains.size();
      chains.push_back(std::move(ca));
      alive.push_back(1);
      ends[a_other].push_back({id, true});
      ends[b_other].push_back({id, false});
    }
  }
  std::vector<Chain> out;
  for (std::size_t i = 0; i < chains.size(); ++i) {
    if (alive[i]) out.push_back(std::move(chains[i]));
  }
  return out;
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
