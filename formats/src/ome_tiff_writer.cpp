// SPDX-License-Identifier: GPL-3.0-or-later
// TIFF 6.0 (Adobe, 1992) and BigTIFF (AWare Systems' specification) layouts, little endian.
#include "lithoscan/formats/ome_tiff_writer.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <vector>

#include <fmt/format.h>

#include "lithoscan/core/crash_point.hpp"

namespace lithoscan::formats {
namespace {

using Clock = std::chrono::steady_clock;

enum : std::uint16_t { kShort = 3, kLong = 4, kRational = 5, kAscii = 2, kLong8 = 16 };
enum : std::uint16_t {
  kImageWidth = 256, kImageLength = 257, kBitsPerSample = 258, kCompression = 259, kPhotometric = 262,
  kImageDescription = 270, kStripOffsets = 273, kSamplesPerPixel = 277, kRowsPerStrip = 278,
  kStripByteCounts = 279, kXResolution = 282, kYResolution = 283, kResolutionUnit = 296, kSampleFormat = 339,
};

// Planned sizes above this use BigTIFF (classic offsets are 32-bit; keep a margin for IFDs and XML).
constexpr std::uint64_t kClassicLimit = 4000ULL * 1024 * 1024;

struct Entry {
  std::uint16_t tag;
  std::uint16_t type;
  std::uint64_t count;
  std::uint64_t value;  // inline value or offset
};

void put16(std::vector<std::uint8_t>& b, std::uint16_t v) {
  b.push_back(static_cast<std::uint8_t>(v));
  b.push_back(static_cast<std::uint8_t>(v >> 8));
}
void put32(std::vector<std::uint8_t>& b, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
void put64(std::vector<std::uint8_t>& b, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
std::uint16_t get16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] | (p[1] << 8)); }
std::uint32_t get32(const std::uint8_t* p) {
  return static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
}
std::uint64_t get64(const std::uint8_t* p) {
  return static_cast<std::uint64_t>(get32(p)) | (static_cast<std::uint64_t>(get32(p + 4)) << 32);
}

// Pixels per centimetre as a rational (TIFF ResolutionUnit 3).
std::pair<std::uint32_t, std::uint32_t> resolution(double pixel_um) {
  if (!(pixel_um > 0) || !std::isfinite(pixel_um)) return {1, 1};
  const double per_cm = 1e4 / pixel_um;
  std::uint32_t den = 1000000;
  while (den > 1 && per_cm * den > 4.0e9) den /= 10;
  return {static_cast<std::uint32_t>(std::llround(per_cm * den)), den};
}

Error errno_error(const std::filesystem::path& file, std::string_view what) {
  return Error{errno == ENOSPC ? Errc::resource_exhausted : Errc::io_error,
               fmt::format("{}: {} failed: {}", file.string(), what, std::strerror(errno))};
}

}  // namespace

// The alignment of O_DIRECT writes (offset, length and memory): 4 KiB covers devices of 512-byte and
// of 4 KiB logical blocks.
constexpr std::uint64_t kDirectAlign = 4096;

struct OmeTiffWriter::State {
  std::filesystem::path path;
  int fd = -1;
  int direct_fd = -1;  // the same file opened with O_DIRECT (-1: the page cache only)
  bool big = false;
  bool sync = true;
  OmeMetadata meta;
  std::uint64_t xml_offset = 0;
  std::uint64_t xml_capacity = 0;         // bytes incl. the final NUL
  std::uint64_t desc_entry_offset = 0;    // file offset of IFD 0's ImageDescription entry (0: no IFD yet)
  std::uint64_t last_next_field = 0;      // where the offset of the next IFD must be written
  std::uint64_t file_end = 0;
  std::uint64_t planes = 0;
  std::size_t xml_written = 0;            // bytes of XML currently in the region (for padding)
  WriterCounters counters;

  ~State() {
    if (fd >= 0) ::close(fd);
    close_direct();
  }

  // A durable writer writes whole blocks of its strips past the page cache where it can.
  void open_direct() {
    if (sync) direct_fd = ::open(path.c_str(), O_WRONLY | O_DIRECT | O_CLOEXEC);
  }
  void close_direct() {
    if (direct_fd >= 0) ::close(direct_fd);
    direct_fd = -1;
  }
  // Where the next strip starts: on a block boundary when strips are written directly.
  [[nodiscard]] std::uint64_t strip_start(std::uint64_t at) const {
    return direct_fd >= 0 ? (at + kDirectAlign - 1) & ~(kDirectAlign - 1) : at;
  }

  // Writes the first `size` bytes (a multiple of kDirectAlign, from aligned memory to an aligned
  // offset) with O_DIRECT. Returns false, having written nothing that matters, when the filesystem
  // refuses (EINVAL): the caller writes them through the page cache, and so does every later strip.
  Result<bool> write_direct(const std::byte* data, std::uint64_t size, std::uint64_t offset) {
    const auto t0 = Clock::now();
    while (size > 0) {
      const ssize_t n = ::pwrite(direct_fd, data, static_cast<std::size_t>(size), static_cast<off_t>(offset));
      if (n < 0) {
        if (errno == EINTR) continue;
        if (errno == EINVAL && counters.direct_bytes == 0) {
          close_direct();
          return false;
        }
        return fail(errno_error(path, "write (O_DIRECT)"));
      }
      // A short direct write ends on a block boundary; the next one continues aligned.
      data += n;
      size -= static_cast<std::uint64_t>(n);
      offset += static_cast<std::uint64_t>(n);
      counters.direct_bytes += static_cast<std::uint64_t>(n);
    }
    counters.write_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
    return true;
  }

  [[nodiscard]] std::size_t channels() const { return std::max<std::size_t>(meta.channels.size(), 1); }

  Result<void> pwrite_all(const void* data, std::size_t size, std::uint64_t offset) {
    const auto t0 = Clock::now();
    const auto* p = static_cast<const std::uint8_t*>(data);
    while (size > 0) {
      const ssize_t n = ::pwrite(fd, p, size, static_cast<off_t>(offset));
      if (n < 0) {
        if (errno == EINTR) continue;
        return fail(errno_error(path, "write"));
      }
      p += n;
      size -= static_cast<std::size_t>(n);
      offset += static_cast<std::uint64_t>(n);
    }
    counters.write_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
    return {};
  }

  Result<void> pwritev_all(std::vector<iovec> iov, std::uint64_t offset) {
    const auto t0 = Clock::now();
    std::size_t first = 0;
    while (first < iov.size()) {
      const int count = static_cast<int>(std::min<std::size_t>(iov.size() - first, IOV_MAX));
      const ssize_t n = ::pwritev(fd, iov.data() + first, count, static_cast<off_t>(offset));
      if (n < 0) {
        if (errno == EINTR) continue;
        return fail(errno_error(path, "write"));
      }
      offset += static_cast<std::uint64_t>(n);
      auto left = static_cast<std::size_t>(n);
      while (first < iov.size() && left >= iov[first].iov_len) {
        left -= iov[first].iov_len;
        ++first;
      }
      if (first < iov.size() && left > 0) {
        iov[first].iov_base = static_cast<std::uint8_t*>(iov[first].iov_base) + left;
        iov[first].iov_len -= left;
      }
    }
    counters.write_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
    return {};
  }

  // Starts the writeback of what a group wrote so far without waiting for it (the fdatasync that makes
  // the group durable follows, and reports any error): the disk then writes the group's first slices
  // while the next ones are still being copied into the page cache, instead of everything after the
  // last copy, and the dirty pages never pile up to where the kernel throttles the writer. The same
  // idea as PostgreSQL's *_flush_after settings and RocksDB's bytes_per_sync.
  void start_writeback(std::uint64_t offset, std::uint64_t length) const {
    if (sync) (void)::sync_file_range(fd, static_cast<off_t>(offset), static_cast<off_t>(length), SYNC_FILE_RANGE_WRITE);
  }

  Result<void> sync_data() {
    if (!sync) return {};
    const auto t0 = Clock::now();
    if (::fdatasync(fd) != 0) return fail(errno_error(path, "fdatasync"));
    counters.sync_seconds += std::chrono::duration<double>(Clock::now() - t0).count();
    return {};
  }

  // Encodes one IFD at `offset`; extra out-of-line data (rationals) follows it. Returns the bytes and
  // the offset of its next-IFD field.
  std::pair<std::vector<std::uint8_t>, std::uint64_t> encode_ifd(std::uint64_t offset, std::uint64_t strip_offset,
                                                                  std::uint64_t strip_bytes, bool first,
                                                                  std::uint64_t next) const {
    const auto [xr_num, xr_den] = resolution(meta.voxel.x_um);
    const auto [yr_num, yr_den] = resolution(meta.voxel.y_um);
    const std::uint16_t bits = meta.pixel_type == PixelType::u8 ? 8 : 16;
    std::vector<Entry> e{
        {kImageWidth, kLong, 1, meta.width},
        {kImageLength, kLong, 1, meta.height},
        {kBitsPerSample, kShort, 1, bits},
        {kCompression, kShort, 1, 1},
        {kPhotometric, kShort, 1, 1},
    };
    if (first) e.push_back({kImageDescription, kAscii, xml_capacity, xml_offset});
    e.push_back({kStripOffsets, big ? kLong8 : kLong, 1, strip_offset});
    e.push_back({kSamplesPerPixel, kShort, 1, 1});
    e.push_back({kRowsPerStrip, kLong, 1, meta.height});
    e.push_back({kStripByteCounts, big ? kLong8 : kLong, 1, strip_bytes});
    const std::size_t entry_size = big ? 20 : 12;
    const std::size_t header = big ? 8 : 2;
    const std::size_t n = e.size() + 4;  // + X/YResolution, ResolutionUnit, SampleFormat
    const std::uint64_t ifd_size = header + n * entry_size + (big ? 8 : 4);
    const std::uint64_t extra = offset + ifd_size;  // rationals (classic only: BigTIFF holds them inline)
    std::vector<std::uint8_t> b;
    b.reserve(ifd_size + 16);
    if (big) put64(b, n); else put16(b, static_cast<std::uint16_t>(n));
    auto entry = [&](const Entry& x) {
      put16(b, x.tag);
      put16(b, x.type);
      if (big) {
        put64(b, x.count);
        put64(b, x.value);
      } else {
        put32(b, static_cast<std::uint32_t>(x.count));
        if (x.type == kShort && x.count == 1) {
          put16(b, static_cast<std::uint16_t>(x.value));
          put16(b, 0);
        } else {
          put32(b, static_cast<std::uint32_t>(x.value));
        }
      }
    };
    auto rational_entry = [&](std::uint16_t tag, std::uint32_t num, std::uint32_t den, std::uint64_t where) {
      put16(b, tag);
      put16(b, kRational);
      if (big) {
        put64(b, 1);
        put32(b, num);
        put32(b, den);
      } else {
        put32(b, 1);
        put32(b, static_cast<std::uint32_t>(where));
      }
    };
    for (const auto& x : e) entry(x);
    rational_entry(kXResolution, xr_num, xr_den, extra);
    rational_entry(kYResolution, yr_num, yr_den, extra + 8);
    entry({kResolutionUnit, kShort, 1, 3});
    entry({kSampleFormat, kShort, 1, 1});
    // The position of `first`'s ImageDescription entry is fixed by the order above: entry index 5.
    const std::uint64_t next_field = offset + b.size();
    if (big) put64(b, next); else put32(b, static_cast<std::uint32_t>(next));
    if (!big) {
      put32(b, xr_num);
      put32(b, xr_den);
      put32(b, yr_num);
      put32(b, yr_den);
    }
    return {std::move(b), next_field};
  }

  [[nodiscard]] std::uint64_t description_entry_offset(std::uint64_t ifd_offset) const {
    return ifd_offset + (big ? 8 : 2) + 5 * (big ? 20 : 12);
  }

  Result<void> write_xml() {
    const std::string xml = make_ome_xml(meta);
    if (xml.size() + 1 > xml_capacity) {
      // Outgrown: move the XML to the end of the file with twice the room and repoint IFD 0.
      const std::uint64_t capacity = 2 * (xml.size() + 1) + 4096;
      const std::uint64_t offset = (file_end + 7) & ~std::uint64_t{7};
      std::string region(capacity, ' ');
      region.back() = '\0';
      LITHOSCAN_TRY(pwrite_all(region.data(), region.size(), offset));
      xml_offset = offset;
      xml_capacity = capacity;
      file_end = offset + capacity;
      xml_written = 0;
      if (desc_entry_offset != 0) {
        std::vector<std::uint8_t> b;
        if (big) {
          put64(b, capacity);
          put64(b, offset);
        } else {
          if (offset + capacity > 0xFFFFFFFFULL) {
            return fail(Errc::resource_exhausted, "{}: the OME-XML no longer fits a classic TIFF", path.string());
          }
          put32(b, static_cast<std::uint32_t>(capacity));
          put32(b, static_cast<std::uint32_t>(offset));
        }
        LITHOSCAN_TRY(pwrite_all(b.data(), b.size(), desc_entry_offset + 4));
      }
    }
    std::string text = xml;
    if (text.size() < xml_written) text.append(xml_written - text.size(), ' ');
    LITHOSCAN_TRY(pwrite_all(text.data(), text.size(), xml_offset));
    xml_written = xml.size();
    return {};
  }
};

OmeTiffWriter::OmeTiffWriter(std::unique_ptr<State> state) : s_(std::move(state)) {}
OmeTiffWriter::OmeTiffWriter(OmeTiffWriter&&) noexcept = default;
OmeTiffWriter& OmeTiffWriter::operator=(OmeTiffWriter&&) noexcept = default;
OmeTiffWriter::~OmeTiffWriter() = default;

std::uint32_t OmeTiffWriter::slices() const noexcept { return s_->meta.slices; }
const OmeMetadata& OmeTiffWriter::metadata() const noexcept { return s_->meta; }
bool OmeTiffWriter::big_tiff() const noexcept { return s_->big; }
const WriterCounters& OmeTiffWriter::counters() const noexcept { return s_->counters; }
const std::filesystem::path& OmeTiffWriter::path() const noexcept { return s_->path; }

Result<OmeTiffWriter> OmeTiffWriter::create(const std::filesystem::path& file, const OmeMetadata& meta,
                                            std::uint32_t planned_slices, TiffFlavour flavour, bool sync) {
  if (meta.width == 0 || meta.height == 0) return fail(Errc::invalid_argument, "{}: image size is zero", file.string());
  auto s = std::make_unique<State>();
  s->path = file;
  s->sync = sync;
  s->meta = meta;
  s->meta.slices = 0;
  s->meta.planes.clear();
  const std::uint64_t plane_bytes = std::uint64_t{meta.width} * meta.height * bytes_per_pixel(meta.pixel_type);
  // (A durable writer may start each strip on a block boundary: up to one block of gap per plane.)
  const std::uint64_t per_plane = plane_bytes + (sync ? kDirectAlign : 0);
  const std::uint64_t planned = per_plane * std::max<std::uint32_t>(planned_slices, 1) * s->channels() +
                                ome_xml_capacity(meta, planned_slices) * 3;
  s->big = flavour == TiffFlavour::big || (flavour == TiffFlavour::automatic && planned > kClassicLimit);
  s->fd = ::open(file.c_str(), O_RDWR | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (s->fd < 0) {
    if (errno == EEXIST) return fail(Errc::invalid_argument, "{}: already exists (refusing to overwrite)", file.string());
    return fail(errno_error(file, "create"));
  }
  s->open_direct();
  std::vector<std::uint8_t> header{'I', 'I'};
  if (s->big) {
    put16(header, 43);
    put16(header, 8);
    put16(header, 0);
    put64(header, 0);
    s->last_next_field = 8;
  } else {
    put16(header, 42);
    put32(header, 0);
    s->last_next_field = 4;
  }
  LITHOSCAN_TRY(s->pwrite_all(header.data(), header.size(), 0));
  s->xml_offset = header.size();
  s->xml_capacity = ome_xml_capacity(meta, planned_slices);
  std::string region(s->xml_capacity, ' ');
  region.back() = '\0';
  LITHOSCAN_TRY(s->pwrite_all(region.data(), region.size(), s->xml_offset));
  s->file_end = s->xml_offset + s->xml_capacity;
  LITHOSCAN_TRY(s->write_xml());
  LITHOSCAN_TRY(s->sync_data());
  return OmeTiffWriter(std::move(s));
}

Result<void> OmeTiffWriter::append_slice(const FrameSet& frames, double z_um, double delta_t_s,
                                         std::optional<std::pair<double, double>> xy_um) {
  const SliceToWrite one{&frames, z_um, delta_t_s, xy_um};
  return append_slices(std::span<const SliceToWrite>(&one, 1));
}

Result<void> OmeTiffWriter::append_slices(std::span<const SliceToWrite> slices) {
  State& s = *s_;
  if (s.fd < 0) return fail(Errc::internal, "{}: writer is closed", s.path.string());
  if (slices.empty()) return {};
  const std::uint64_t plane_bytes = std::uint64_t{s.meta.width} * s.meta.height * bytes_per_pixel(s.meta.pixel_type);
  std::vector<const Frame*> planes;  // every plane of every slice, in file order
  for (const auto& slice : slices) {
    const FrameSet& frames = *slice.frames;
    if (frames.size() != s.channels()) {
      return fail(Errc::invalid_argument, "{}: slice has {} frames, the stack has {} channels", s.path.string(),
                  frames.size(), s.channels());
    }
    for (const auto& f : frames) {
      if (f.width() != s.meta.width || f.height() != s.meta.height || f.pixel_type() != s.meta.pixel_type) {
        return fail(Errc::invalid_argument, "{}: frame of channel '{}' is {}x{} {}, the stack is {}x{} {}", s.path.string(),
                    f.channel, f.width(), f.height(), pixel_type_name(f.pixel_type()), s.meta.width, s.meta.height,
                    pixel_type_name(s.meta.pixel_type));
      }
      if (f.bytes() != plane_bytes) return fail(f.validate().error());
      planes.push_back(&f);
    }
  }
  // Lay out [pixels][pad][IFD] per plane after the current end; plane k's IFD links to plane k+1's.
  std::uint64_t at = (s.file_end + 1) & ~std::uint64_t{1};
  const std::uint64_t start = at;
  struct PlaneLayout {
    std::uint64_t strip, ifd;
  };
  std::vector<PlaneLayout> layout;
  const bool first_ifd = s.planes == 0;
  for (std::size_t c = 0; c < planes.size(); ++c) {
    PlaneLayout l;
    l.strip = s.strip_start(at);
    at = l.strip + plane_bytes;
    at = (at + 1) & ~std::uint64_t{1};
    l.ifd = at;
    const auto probe = s.encode_ifd(l.ifd, l.strip, plane_bytes, first_ifd && c == 0, 0);
    at += probe.first.size();
    at = (at + 1) & ~std::uint64_t{1};
    layout.push_back(l);
  }
  if (!s.big && at > 0xFFFFFFFFULL) {
    return fail(Errc::resource_exhausted, "{}: the stack outgrew a classic TIFF (4 GiB); plan more slices up front so "
                                          "BigTIFF is chosen", s.path.string());
  }
  std::vector<std::vector<std::uint8_t>> ifds;
  std::vector<std::uint64_t> next_fields;
  for (std::size_t c = 0; c < planes.size(); ++c) {
    const std::uint64_t next = c + 1 < planes.size() ? layout[c + 1].ifd : 0;
    auto [bytes, next_field] = s.encode_ifd(layout[c].ifd, layout[c].strip, plane_bytes, first_ifd && c == 0, next);
    ifds.push_back(std::move(bytes));
    next_fields.push_back(next_field);
  }
  static const std::uint8_t zeros[8] = {};
  std::uint64_t cursor = start;
  // Per slice: the whole blocks of each page-aligned strip written directly, the rest in one pwritev
  // per run of contiguous pieces (a group can be larger than IOV_MAX entries all at once).
  std::size_t c = 0;
  for (const auto& slice : slices) {
    std::vector<iovec> iov;
    std::uint64_t iov_start = cursor;
    const std::uint64_t slice_start = cursor;
    for (std::size_t k = 0; k < slice.frames->size(); ++k, ++c) {
      const auto data = planes[c]->data();
      if (cursor < layout[c].strip) {  // the gap before a block-aligned strip stays a hole
        if (!iov.empty()) LITHOSCAN_TRY(s.pwritev_all(std::exchange(iov, {}), iov_start));
        cursor = layout[c].strip;
        iov_start = cursor;
      }
      std::uint64_t direct = 0;
      if (s.direct_fd >= 0 && cursor % kDirectAlign == 0 && reinterpret_cast<std::uintptr_t>(data.data()) % kDirectAlign == 0) {
        direct = data.size() & ~(kDirectAlign - 1);
      }
      if (direct > 0) {
        if (!iov.empty()) LITHOSCAN_TRY(s.pwritev_all(std::exchange(iov, {}), iov_start));
        auto written = s.write_direct(data.data(), direct, cursor);
        if (!written) return fail(written.error());
        if (!*written) direct = 0;  // refused: the page cache takes the whole strip
        cursor += direct;
        iov_start = cursor;
      }
      if (data.size() > direct) iov.push_back({const_cast<std::byte*>(data.data() + direct), data.size() - direct});
      cursor += data.size() - direct;
      if (cursor < layout[c].ifd) {
        iov.push_back({const_cast<std::uint8_t*>(zeros), layout[c].ifd - cursor});
        cursor = layout[c].ifd;
      }
      iov.push_back({ifds[c].data(), ifds[c].size()});
      cursor += ifds[c].size();
      const std::uint64_t aligned = (cursor + 1) & ~std::uint64_t{1};
      if (aligned > cursor) {
        iov.push_back({const_cast<std::uint8_t*>(zeros), aligned - cursor});
        cursor = aligned;
      }
    }
    if (!iov.empty()) LITHOSCAN_TRY(s.pwritev_all(std::move(iov), iov_start));
    crash::point(crash::Point::slice_write);
    if (&slice != &slices.back()) s.start_writeback(slice_start, cursor - slice_start);  // (the last: the fdatasync's)
  }
  LITHOSCAN_TRY(s.sync_data());  // the new planes are on disk before anything points at them
  crash::point(crash::Point::slice_fdatasync);

  // Link them in and count them in the XML.
  std::vector<std::uint8_t> link;
  if (s.big) put64(link, layout.front().ifd); else put32(link, static_cast<std::uint32_t>(layout.front().ifd));
  LITHOSCAN_TRY(s.pwrite_all(link.data(), link.size(), s.last_next_field));
  if (first_ifd) s.desc_entry_offset = s.description_entry_offset(layout.front().ifd);
  s.last_next_field = next_fields.back();
  s.file_end = cursor;
  for (const auto& slice : slices) {
    const std::uint32_t z = s.meta.slices;
    for (std::size_t ch = 0; ch < slice.frames->size(); ++ch) {
      OmePlane plane{z, static_cast<std::uint32_t>(ch), slice.z_um, slice.delta_t_s, std::nullopt, std::nullopt};
      if (slice.xy_um) {
        plane.position_x_um = slice.xy_um->first;
        plane.position_y_um = slice.xy_um->second;
      }
      s.meta.planes.push_back(plane);
    }
    s.meta.slices += 1;
  }
  s.planes += planes.size();
  LITHOSCAN_TRY(s.write_xml());
  LITHOSCAN_TRY(s.sync_data());
  crash::point(crash::Point::slice_fdatasync);
  s.counters.slices += slices.size();
  s.counters.bytes += plane_bytes * planes.size();
  return {};
}

Result<void> OmeTiffWriter::close() {
  if (!s_ || s_->fd < 0) return {};
  const int fd = s_->fd;
  s_->fd = -1;
  s_->close_direct();
  if (s_->sync && ::fsync(fd) != 0) {
    auto e = errno_error(s_->path, "fsync");
    ::close(fd);
    return fail(e);
  }
  if (::close(fd) != 0) return fail(errno_error(s_->path, "close"));
  return {};
}

Result<OmeTiffWriter> OmeTiffWriter::open_existing(const std::filesystem::path& file, bool sync) {
  auto s = std::make_unique<State>();
  s->path = file;
  s->sync = sync;
  s->fd = ::open(file.c_str(), O_RDWR | O_CLOEXEC);
  if (s->fd < 0) return fail(errno == ENOENT ? Errc::not_found : Errc::io_error, "{}: cannot open: {}", file.string(), std::strerror(errno));
  s->open_direct();
  struct stat st {};
  if (::fstat(s->fd, &st) != 0) return fail(errno_error(file, "stat"));
  const auto size = static_cast<std::uint64_t>(st.st_size);
  auto read_at = [&](std::uint64_t offset, std::size_t n) -> Result<std::vector<std::uint8_t>> {
    if (offset + n > size) return fail(Errc::corrupted_data, "{}: structure at {} runs past the end", file.string(), offset);
    std::vector<std::uint8_t> b(n);
    if (::pread(s->fd, b.data(), n, static_cast<off_t>(offset)) != static_cast<ssize_t>(n)) {
      return fail(errno_error(file, "read"));
    }
    return b;
  };
  auto header = read_at(0, 16);
  if (!header || (*header)[0] != 'I' || (*header)[1] != 'I') {
    return fail(Errc::parse_error, "{}: not a little-endian TIFF written by Lithoscan", file.string());
  }
  const std::uint16_t magic = get16(header->data() + 2);
  if (magic != 42 && magic != 43) return fail(Errc::parse_error, "{}: not a TIFF (magic {})", file.string(), magic);
  s->big = magic == 43;
  s->last_next_field = s->big ? 8 : 4;
  std::uint64_t next = s->big ? get64(header->data() + 8) : get32(header->data() + 4);
  const std::size_t entry_size = s->big ? 20 : 12;

  struct Ifd {
    std::uint64_t offset, next_field, end;
  };
  std::vector<Ifd> chain;
  std::string xml;
  std::uint64_t xml_offset = 0, xml_capacity = 0;
  while (next != 0) {
    auto count_bytes = read_at(next, s->big ? 8 : 2);
    if (!count_bytes) break;
    const std::uint64_t n = s->big ? get64(count_bytes->data()) : get16(count_bytes->data());
    if (n == 0 || n > 64) break;
    auto body = read_at(next + (s->big ? 8 : 2), n * entry_size + (s->big ? 8 : 4));
    if (!body) break;
    std::uint64_t strip = 0, strip_bytes = 0;
    for (std::uint64_t i = 0; i < n; ++i) {
      const std::uint8_t* e = body->data() + i * entry_size;
      const std::uint16_t tag = get16(e);
      const std::uint64_t count = s->big ? get64(e + 4) : get32(e + 4);
      const std::uint64_t value = s->big ? get64(e + 12) : get32(e + 8);
      if (tag == kStripOffsets) strip = value;
      if (tag == kStripByteCounts) strip_bytes = value;
      if (tag == kImageDescription && chain.empty()) {
        xml_offset = value;
        xml_capacity = count;
        s->desc_entry_offset = next + (s->big ? 8 : 2) + i * entry_size;
      }
    }
    if (strip + strip_bytes > size || strip_bytes == 0) break;  // pixels never reached the disk
    const std::uint64_t next_field = next + (s->big ? 8 : 2) + n * entry_size;
    const std::uint64_t end = next_field + (s->big ? 8 : 4) + (s->big ? 0 : 16);
    chain.push_back({next, next_field, std::max(end, strip + strip_bytes)});
    const std::uint8_t* nf = body->data() + n * entry_size;
    next = s->big ? get64(nf) : get32(nf);
    if (next >= size) next = 0;  // a link to a tail that was never written
  }
  if (xml_capacity == 0) {
    // No plane yet: the XML region follows the header.
    xml_offset = s->big ? 16 : 8;
    auto probe = read_at(xml_offset, static_cast<std::size_t>(std::min<std::uint64_t>(size - xml_offset, 1 << 24)));
    if (!probe) return fail(probe.error());
    const auto nul = std::find(probe->begin(), probe->end(), 0);
    xml_capacity = static_cast<std::uint64_t>(nul - probe->begin()) + 1;
    xml.assign(probe->begin(), nul);
  } else {
    auto text = read_at(xml_offset, static_cast<std::size_t>(xml_capacity));
    if (!text) return fail(text.error());
    const auto nul = std::find(text->begin(), text->end(), 0);
    xml.assign(text->begin(), nul);
  }
  auto meta = parse_ome_xml(xml);
  if (!meta) return fail(meta.error().with_context(file.string()));
  s->meta = *meta;
  s->xml_offset = xml_offset;
  s->xml_capacity = xml_capacity;
  s->xml_written = xml.size();
  const std::size_t channels = s->channels();
  // Keep the slices that both the IFD chain and the XML hold completely.
  const std::uint64_t slices_by_chain = chain.size() / channels;
  const std::uint64_t slices_by_xml = s->meta.planes.size() / channels;
  const std::uint64_t keep = std::min<std::uint64_t>({slices_by_chain, slices_by_xml, s->meta.slices});
  chain.resize(static_cast<std::size_t>(keep * channels));
  s->meta.planes.resize(static_cast<std::size_t>(keep * channels));
  s->meta.slices = static_cast<std::uint32_t>(keep);
  s->planes = chain.size();
  if (chain.empty()) s->desc_entry_offset = 0;
  // Cut the chain after the last kept IFD and drop everything past the kept structures.
  std::uint64_t end = xml_offset + xml_capacity;
  if (!chain.empty()) {
    s->last_next_field = chain.back().next_field;
    for (const auto& i : chain) end = std::max(end, i.end);
  }
  std::vector<std::uint8_t> zero(s->big ? 8 : 4, 0);
  LITHOSCAN_TRY(s->pwrite_all(zero.data(), zero.size(), s->last_next_field));
  s->file_end = end;
  if (::ftruncate(s->fd, static_cast<off_t>(end)) != 0) return fail(errno_error(file, "truncate"));
  LITHOSCAN_TRY(s->write_xml());
  LITHOSCAN_TRY(s->sync_data());
  s->counters.slices = keep;
  return OmeTiffWriter(std::move(s));
}

}  // namespace lithoscan::formats
