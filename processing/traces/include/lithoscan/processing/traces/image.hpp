// SPDX-License-Identifier: GPL-3.0-or-later
// Planar images for the trace extraction stages: one contiguous plane per channel (so the filters
// vectorise along rows), rows top to bottom. Plain data without OpenCV so that callers and tests do not
// need its headers; the stages wrap the planes in cv::Mat headers without copying where they use it.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

namespace lithoscan::processing::traces {

template <class T>
struct Planes {
  int width = 0;
  int height = 0;
  int channels = 1;
  std::vector<T> data;  // channel c, row y, column x at data[(c * height + y) * width + x]

  Planes() = default;
  Planes(int w, int h, int c, T fill = T{}) : width(w), height(h), channels(c),
    data(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * static_cast<std::size_t>(c), fill) {}

  [[nodiscard]] std::size_t pixels() const noexcept { return static_cast<std::size_t>(width) * static_cast<std::size_t>(height); }
  [[nodiscard]] bool empty() const noexcept { return data.empty(); }
  [[nodiscard]] T* plane(int c) noexcept { return data.data() + static_cast<std::size_t>(c) * pixels(); }
  [[nodiscard]] const T* plane(int c) const noexcept { return data.data() + static_cast<std::size_t>(c) * pixels(); }
  [[nodiscard]] T& at(int x, int y, int c = 0) noexcept {
    return data[(static_cast<std::size_t>(c) * static_cast<std::size_t>(height) + static_cast<std::size_t>(y)) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)];
  }
  [[nodiscard]] const T& at(int x, int y, int c = 0) const noexcept {
    return data[(static_cast<std::size_t>(c) * static_cast<std::size_t>(height) + static_cast<std::size_t>(y)) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)];
  }
};

using ImageF = Planes<float>;
using Mask = Planes<std::uint8_t>;  // 0 / 1 (or 0 / 255 for binary edge maps)

}  // namespace lithoscan::processing::traces
