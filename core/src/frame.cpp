// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/frame.hpp"

#include <algorithm>
#include <cassert>
#include <cstddef>
#include <cstring>
#include <new>
#include <utility>

namespace lithoscan {

std::string_view pixel_type_name(PixelType t) noexcept { return t == PixelType::u8 ? "uint8" : "uint16"; }

Frame& Frame::operator=(Frame&& other) noexcept {
  if (this == &other) return *this;
  copy_placement_from(other);
  channel = std::move(other.channel);  // moved, as the pixels are
  significant_bits = other.significant_bits;
  width_ = std::exchange(other.width_, 0);
  height_ = std::exchange(other.height_, 0);
  type_ = other.type_;
  data_ = std::exchange(other.data_, nullptr);
  bytes_ = std::exchange(other.bytes_, 0);
  owner_ = std::move(other.owner_);
  return *this;
}

Frame Frame::allocate(std::uint32_t width, std::uint32_t height, PixelType type) {
  Frame f;
  f.width_ = width;
  f.height_ = height;
  f.type_ = type;
  f.bytes_ = f.expected_bytes();
  f.significant_bits = type == PixelType::u8 ? 8 : 16;
  // make_shared_for_overwrite would leave the pixels uninitialised; zeroed pixels make a frame that a
  // producer fills partially (a fault) deterministic. Frames of a page or more start on a page: the
  // durable OME-TIFF writer then writes their whole blocks with O_DIRECT, past the page cache.
  const std::size_t bytes = std::max<std::size_t>(f.bytes_, 1);
  const std::align_val_t align{bytes >= 4096 ? 4096 : alignof(std::max_align_t)};
  auto* p = static_cast<std::byte*>(::operator new[](bytes, align));
  std::memset(p, 0, bytes);
  f.data_ = p;
  f.owner_ = std::shared_ptr<std::byte[]>(p, [align](std::byte* q) { ::operator delete[](q, align); });
  return f;
}

const Frame& FrameStore::add(const Frame& f) {
  const std::size_t bytes = std::max<std::size_t>(f.bytes(), 1);
  if (!block_ || used_ + bytes > capacity_) {
    // Whole frames to a block, at least one.
    capacity_ = std::max<std::size_t>(1, block_bytes_ / bytes) * bytes;
    block_ = std::shared_ptr<std::byte[]>(new std::byte[capacity_]);  // not zeroed: each frame is copied in whole
    used_ = 0;
    ++blocks_;
  }
  std::byte* at = block_.get() + used_;
  if (f.bytes() > 0) std::memcpy(at, f.data().data(), f.bytes());  // an empty frame's pointer may be null
  used_ += bytes;
  Frame copy = Frame::wrap(f.width(), f.height(), f.pixel_type(), at, f.bytes(), block_);
  copy.copy_placement_from(f);
  copy.significant_bits = f.significant_bits;
  frames_.push_back(std::move(copy));
  return frames_.back();
}

void Frame::copy_placement_from(const Frame& other) {
  channel = other.channel;
  channel_index = other.channel_index;
  z_index = other.z_index;
  z_um = other.z_um;
  pixel_size_x_um = other.pixel_size_x_um;
  pixel_size_y_um = other.pixel_size_y_um;
  timestamp = other.timestamp;
  sequence = other.sequence;
}

void FrameStore::clear() {
  frames_ = {};
  block_.reset();
  capacity_ = used_ = 0;
}

Frame Frame::wrap(std::uint32_t width, std::uint32_t height, PixelType type, std::byte* pixels,
                  std::size_t bytes, std::shared_ptr<void> keep_alive) {
  Frame f;
  f.width_ = width;
  f.height_ = height;
  f.type_ = type;
  f.data_ = pixels;
  f.bytes_ = bytes;
  f.owner_ = std::move(keep_alive);
  f.significant_bits = type == PixelType::u8 ? 8 : 16;
  return f;
}

std::span<const std::uint8_t> Frame::pixels8() const noexcept {
  assert(type_ == PixelType::u8);
  return {reinterpret_cast<const std::uint8_t*>(data_), bytes_};
}

std::span<const std::uint16_t> Frame::pixels16() const noexcept {
  assert(type_ == PixelType::u16);
  return {reinterpret_cast<const std::uint16_t*>(data_), bytes_ / 2};
}

std::span<std::uint8_t> Frame::mutable_pixels8() noexcept {
  assert(type_ == PixelType::u8);
  return {reinterpret_cast<std::uint8_t*>(data_), bytes_};
}

std::span<std::uint16_t> Frame::mutable_pixels16() noexcept {
  assert(type_ == PixelType::u16);
  return {reinterpret_cast<std::uint16_t*>(data_), bytes_ / 2};
}

void Frame::truncate(std::size_t bytes) noexcept {
  if (bytes < bytes_) bytes_ = bytes;
}

Result<void> Frame::validate() const {
  if (width_ == 0 || height_ == 0) return fail(Errc::corrupted_data, "frame has no pixels ({}x{})", width_, height_);
  if (bytes_ != expected_bytes()) {
    return fail(Errc::corrupted_data, "frame {} of channel '{}' holds {} bytes, expected {} for {}x{} {}", z_index,
                channel, bytes_, expected_bytes(), width_, height_, pixel_type_name(type_));
  }
  return {};
}

Result<void> ImageStack::append(Frame frame) {
  LITHOSCAN_TRY(frame.validate());
  if (!slices_.empty()) {
    const Frame& first = slices_.front();
    if (frame.width() != first.width() || frame.height() != first.height() ||
        frame.pixel_type() != first.pixel_type()) {
      return fail(Errc::invalid_argument, "slice {} is {}x{} {}, but the stack is {}x{} {}", slices_.size(),
                  frame.width(), frame.height(), pixel_type_name(frame.pixel_type()), first.width(), first.height(),
                  pixel_type_name(first.pixel_type()));
    }
  }
  slices_.push_back(std::move(frame));
  return {};
}

}  // namespace lithoscan
