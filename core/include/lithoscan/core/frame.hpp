// SPDX-License-Identifier: GPL-3.0-or-later
// Frame and ImageStack: one detector image with its physical meaning, and a z-ordered stack of them.
// Produced by hal back ends (scan heads, cameras), stored by acquisition, consumed by processing.
// Pixels are shared between copies of a Frame (copying is cheap); a producer fills them before it
// publishes the frame, after which they are treated as immutable.
#pragma once

#include <cassert>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"

namespace lithoscan {

enum class PixelType : std::uint8_t { u8, u16 };

constexpr std::size_t bytes_per_pixel(PixelType t) noexcept { return t == PixelType::u8 ? 1 : 2; }
std::string_view pixel_type_name(PixelType t) noexcept;  // "uint8" / "uint16" (OME names)

struct VoxelSize {
  double x_um = 1.0;  // column spacing
  double y_um = 1.0;  // row spacing
  double z_um = 1.0;  // slice spacing
};

class Frame {
 public:
  Frame() = default;
  // Copies share the pixels; a moved-from frame is empty (no pixels, 0 x 0), never a dangling view.
  Frame(const Frame&) = default;
  Frame& operator=(const Frame&) = default;
  Frame(Frame&& other) noexcept { *this = std::move(other); }
  Frame& operator=(Frame&& other) noexcept;

  // Allocates zeroed pixels, page-aligned when they fill a page or more (for O_DIRECT writes).
  static Frame allocate(std::uint32_t width, std::uint32_t height, PixelType type);

  // Wraps pixels owned elsewhere (a driver's buffer pool): `keep_alive` is released with the last copy.
  static Frame wrap(std::uint32_t width, std::uint32_t height, PixelType type, std::byte* pixels,
                    std::size_t bytes, std::shared_ptr<void> keep_alive);

  [[nodiscard]] std::uint32_t width() const noexcept { return width_; }
  [[nodiscard]] std::uint32_t height() const noexcept { return height_; }
  [[nodiscard]] PixelType pixel_type() const noexcept { return type_; }
  [[nodiscard]] bool empty() const noexcept { return bytes_ == 0; }
  [[nodiscard]] std::size_t pixel_count() const noexcept { return std::size_t{width_} * height_; }
  // Bytes actually held: a corrupted frame from a device may hold fewer than expected_bytes().
  [[nodiscard]] std::size_t bytes() const noexcept { return bytes_; }
  [[nodiscard]] std::size_t expected_bytes() const noexcept { return pixel_count() * bytes_per_pixel(type_); }

  [[nodiscard]] std::span<const std::byte> data() const noexcept { return {data_, bytes_}; }
  [[nodiscard]] std::span<std::byte> mutable_data() noexcept { return {data_, bytes_}; }
  [[nodiscard]] std::span<const std::uint8_t> pixels8() const noexcept;
  [[nodiscard]] std::span<const std::uint16_t> pixels16() const noexcept;
  [[nodiscard]] std::span<std::uint8_t> mutable_pixels8() noexcept;
  [[nodiscard]] std::span<std::uint16_t> mutable_pixels16() noexcept;

  // Value at (column, row) as a double, whatever the pixel type. No bounds check beyond an assert.
  // Inline: the texture calls it eight times per vertex of a model.
  [[nodiscard]] double at(std::uint32_t column, std::uint32_t row) const noexcept {
    assert(column < width_ && row < height_);
    const std::size_t i = std::size_t{row} * width_ + column;
    if (type_ == PixelType::u8) return static_cast<double>(std::to_integer<std::uint8_t>(data_[i]));
    std::uint16_t v;
    std::memcpy(&v, data_ + 2 * i, 2);
    return static_cast<double>(v);
  }

  // Keeps only the first `bytes` bytes (fault injection: a truncated transfer).
  void truncate(std::size_t bytes) noexcept;

  // Checks that the buffer holds exactly width x height pixels.
  [[nodiscard]] Result<void> validate() const;

  // Takes where and when `other` was taken: channel, z, pixel size, timestamp, sequence (not the pixel
  // type or its significant bits, which belong to the pixels).
  void copy_placement_from(const Frame& other);

  // Metadata: which channel, which slice, and where it is in physical space.
  std::string channel;                 // detector channel name ("fluorescence", ...)
  std::int32_t channel_index = 0;      // position of the channel in the acquisition
  std::int32_t z_index = 0;            // slice number within the stack
  double z_um = 0.0;                   // focus position of the slice
  double pixel_size_x_um = 1.0;
  double pixel_size_y_um = 1.0;
  std::uint8_t significant_bits = 8;   // 8, 12 or 16: the detector's digitiser depth
  std::chrono::system_clock::time_point timestamp{};
  std::uint64_t sequence = 0;          // frame counter of the device, for loss detection

 private:
  std::uint32_t width_ = 0;
  std::uint32_t height_ = 0;
  PixelType type_ = PixelType::u8;
  std::byte* data_ = nullptr;
  std::size_t bytes_ = 0;
  std::shared_ptr<void> owner_;
};

// Copies of frames packed into large blocks of their own, for a consumer that keeps many frames to the end
// of a run (the confocal texture keeps every raw slice). A block of at least `block_bytes` (64 MiB by
// default: above glibc's mmap threshold, 32 MiB as core/huge_pages.hpp sets it) is mapped apart from the
// heap, so the frames kept do not pin pieces of the heap between short-lived buffers, which glibc could
// then not give back, and the producer's buffer is free again as soon as it has been copied. Each copy
// keeps its block alive; clear() drops the store's own hold.
class FrameStore {
 public:
  explicit FrameStore(std::size_t block_bytes = std::size_t{64} << 20) : block_bytes_(block_bytes) {}
  // Copies the pixels and the metadata of `f`; returns the copy.
  const Frame& add(const Frame& f);
  [[nodiscard]] const Frame& operator[](std::size_t i) const { return frames_[i]; }
  [[nodiscard]] std::size_t size() const noexcept { return frames_.size(); }
  [[nodiscard]] bool empty() const noexcept { return frames_.empty(); }
  [[nodiscard]] std::size_t blocks() const noexcept { return blocks_; }  // allocated so far
  void clear();

 private:
  std::vector<Frame> frames_;
  std::shared_ptr<std::byte[]> block_;  // the block being filled
  std::size_t block_bytes_, capacity_ = 0, used_ = 0, blocks_ = 0;
};

// One slice of a multi-channel acquisition: a frame per channel, all at the same z.
using FrameSet = std::vector<Frame>;

// A z-ordered stack of frames of one channel, all the same size and type.
class ImageStack {
 public:
  ImageStack() = default;
  ImageStack(VoxelSize voxel, std::string channel) : voxel_(voxel), channel_(std::move(channel)) {}

  // Appends a slice; fails if its size or type differs from the first slice.
  Result<void> append(Frame frame);

  [[nodiscard]] std::size_t depth() const noexcept { return slices_.size(); }
  [[nodiscard]] std::uint32_t width() const noexcept { return slices_.empty() ? 0 : slices_.front().width(); }
  [[nodiscard]] std::uint32_t height() const noexcept { return slices_.empty() ? 0 : slices_.front().height(); }
  [[nodiscard]] PixelType pixel_type() const noexcept {
    return slices_.empty() ? PixelType::u8 : slices_.front().pixel_type();
  }
  [[nodiscard]] const Frame& slice(std::size_t z) const { return slices_.at(z); }
  [[nodiscard]] const std::vector<Frame>& slices() const noexcept { return slices_; }
  [[nodiscard]] const VoxelSize& voxel_size() const noexcept { return voxel_; }
  void set_voxel_size(VoxelSize v) noexcept { voxel_ = v; }
  [[nodiscard]] const std::string& channel() const noexcept { return channel_; }

  [[nodiscard]] double at(std::uint32_t x, std::uint32_t y, std::size_t z) const noexcept {
    return slices_[z].at(x, y);
  }

 private:
  VoxelSize voxel_{};
  std::string channel_;
  std::vector<Frame> slices_;
};

}  // namespace lithoscan
