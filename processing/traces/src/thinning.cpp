// SPDX-License-Identifier: GPL-3.0-or-later
// Guo-Hall thinning (Guo & Hall 1989, the two-subiteration parallel variant used by OpenCV's ximgproc).
// The deletion rule is evaluated, as in the parallel algorithm, on the image as it was at the start of
// each subiteration. Only pixels with a background neighbour can satisfy it (C = 1 needs a background
// 4-neighbour), so each subiteration visits the current border instead of the whole image: for edge maps,
// where a few percent of the pixels are set, that is most of the speed-up over ximgproc (bench/).
#include <vector>

#include "lithoscan/processing/traces/stages.hpp"

namespace lithoscan::processing::traces {

Mask guo_hall_thinning(const Mask& binary) {
  const int W = binary.width, H = binary.height;
  Mask out(W, H, 1, 0);
  if (W < 3 || H < 3) {
    for (std::size_t i = 0; i < binary.pixels(); ++i) out.data[i] = binary.data[i] != 0 ? 255 : 0;
    return out;
  }
  std::vector<std::uint8_t> img(binary.pixels());
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = binary.data[i] != 0 ? 1 : 0;
  const auto w = static_cast<std::ptrdiff_t>(W);
  const std::ptrdiff_t nb[8] = {-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1};
  auto interior = [&](std::size_t p) {
    const auto x = static_cast<int>(p % static_cast<std::size_t>(W)), y = static_cast<int>(p / static_cast<std::size_t>(W));
    return x > 0 && y > 0 && x < W - 1 && y < H - 1;
  };
  std::vector<std::uint8_t> listed(img.size(), 0);
  std::vector<std::size_t> border;
  for (std::size_t p = 0; p < img.size(); ++p) {
    if (!img[p] || !interior(p)) continue;
    for (auto d : nb) {
      if (!img[static_cast<std::size_t>(static_cast<std::ptrdiff_t>(p) + d)]) {
        border.push_back(p);
        listed[p] = 1;
        break;
      }
    }
  }
  std::vector<std::size_t> marked, next;
  for (;;) {
    std::size_t removed = 0;
    for (int iter = 0; iter < 2; ++iter) {
      marked.clear();
      for (std::size_t p : border) {
        if (!img[p]) continue;
        const std::uint8_t* q = img.data() + p;
        const int p2 = q[-w], p3 = q[-w + 1], p4 = q[1], p5 = q[w + 1], p6 = q[w], p7 = q[w - 1], p8 = q[-1], p9 = q[-w - 1];
        const int C = ((p2 ^ 1) & (p3 | p4)) + ((p4 ^ 1) & (p5 | p6)) + ((p6 ^ 1) & (p7 | p8)) + ((p8 ^ 1) & (p9 | p2));
        const int N1 = (p9 | p2) + (p3 | p4) + (p5 | p6) + (p7 | p8);
        const int N2 = (p2 | p3) + (p4 | p5) + (p6 | p7) + (p8 | p9);
        const int N = N1 < N2 ? N1 : N2;
        const int m = iter == 0 ? ((p6 | p7 | (p9 ^ 1)) & p8) : ((p2 | p3 | (p5 ^ 1)) & p4);
        if (C == 1 && N >= 2 && N <= 3 && m == 0) marked.push_back(p);
      }
      for (std::size_t p : marked) img[p] = 0;
      removed += marked.size();
      // The border of the next subiteration: what is left of this one plus the neighbours uncovered.
      next.clear();
      for (std::size_t p : border) {
        if (img[p]) next.push_back(p);
        else listed[p] = 0;
      }
      for (std::size_t p : marked) {
        for (auto d : nb) {
          const auto q = static_cast<std::size_t>(static_cast<std::ptrdiff_t>(p) + d);
          if (img[q] && !listed[q] && interior(q)) {
            listed[q] = 1;
            next.push_back(q);
          }
        }
      }
      border.swap(next);
    }
    if (removed == 0) break;
  }
  for (std::size_t i = 0; i < img.size(); ++i) out.data[i] = img[i] ? 255 : 0;
  return out;
}

}  // namespace lithoscan::processing::traces
