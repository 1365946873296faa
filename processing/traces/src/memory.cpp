// SPDX-License-Identifier: GPL-3.0-or-later
#include "memory.hpp"

#include <string>

#include <fmt/format.h>

#include "lithoscan/core/memory.hpp"
#include "lithoscan/processing/traces/stages.hpp"
#include "lithoscan/processing/traces/traces.hpp"

namespace lithoscan::processing::traces {
namespace {

std::string gib(std::uint64_t b) { return fmt::format("{:.1f} GiB", static_cast<double>(b) / (1024.0 * 1024.0 * 1024.0)); }

}  // namespace

Result<void> check_memory(std::uint64_t bytes, std::uint64_t limit, const std::string& what) {
  if (limit == 0) {
    const std::uint64_t avail = available_memory_bytes();
    if (avail == 0) return {};
    limit = avail / 4 * 3;
  }
  if (bytes > limit) {
    return fail(Errc::invalid_argument, "{} would need {} of memory, more than the {} available; choose a smaller --image-size", what,
                gib(bytes), gib(limit));
  }
  return {};
}

Result<void> check_image_size(int image_size, std::uint64_t memory_limit_bytes) {
  if (image_size < 16) return fail(Errc::invalid_argument, "--image-size {} is too small (at least 16)", image_size);
  if (image_size > 46340) {  // the pixel count must fit the 32-bit triangle buffer
    return fail(Errc::invalid_argument, "--image-size {} is too large (at most 46340 pixels a side)", image_size);
  }
  const RasterSize worst = plan_raster(Eigen::Vector2d(0, 0), Eigen::Vector2d(1, 1), RasterParams{image_size, 4}, true);
  return check_memory(worst.bytes, memory_limit_bytes, fmt::format("--image-size {}: {} x {} pixel maps", image_size, worst.width, worst.height));
}

}  // namespace lithoscan::processing::traces
