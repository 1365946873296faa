// SPDX-License-Identifier: GPL-3.0-or-later
// LAS reader and writer (formats/las.hpp). Field offsets: ASPRS LAS 1.4 R15, tables 3 (header) and 7-17
// (point data record formats 0-10), table 24 (Extra Bytes).
#include "lithoscan/formats/las.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <ctime>
#include <limits>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/laz.hpp"
#include "bytes.hpp"

namespace lithoscan::formats {
namespace {

using bytes::get;
using bytes::put;

std::string fixed_string(const std::uint8_t* p, std::size_t n) {
  std::size_t len = 0;
  while (len < n && p[len] != 0) ++len;
  return std::string(reinterpret_cast<const char*>(p), len);
}
void put_string(std::uint8_t* p, std::size_t n, const std::string& s) {
  std::memset(p, 0, n);
  std::memcpy(p, s.data(), std::min(n, s.size()));
}

constexpr int kSizes[11] = {20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67};

// Offsets within a record of the optional blocks (-1: the format has none).
struct Layout {
  int gps = -1, rgb = -1, nir = -1, wave = -1;
};
Layout layout(int f) {
  switch (f) {
    case 0: return {};
    case 1: return {20, -1, -1, -1};
    case 2: return {-1, 20, -1, -1};
    case 3: return {20, 28, -1, -1};
    case 4: return {20, -1, -1, 28};
    case 5: return {20, 28, -1, 34};
    case 6: return {22, -1, -1, -1};
    case 7: return {22, 30, -1, -1};
    case 8: return {22, 30, 36, -1};
    case 9: return {22, -1, -1, 30};
    case 10: return {22, 30, 36, 38};
    default: return {};
  }
}

// RAII for the FILE* the reader holds.
struct FileCloser {
  void operator()(std::FILE* f) const noexcept {
    if (f) std::fclose(f);
  }
};

Result<void> read_at(std::FILE* fp, std::uint64_t offset, void* dst, std::size_t n, const std::filesystem::path& file, const char* what) {
  if (fseeko(fp, static_cast<off_t>(offset), SEEK_SET) != 0 || std::fread(dst, 1, n, fp) != n) {
    return fail(Errc::io_error, "{}: could not read {} ({} bytes at offset {})", file.string(), what, n, offset);
  }
  return {};
}

}  // namespace

int las_point_size(int format) noexcept { return format >= 0 && format <= 10 ? kSizes[format] : 0; }
bool las_has_gps_time(int f) noexcept { return layout(f).gps >= 0; }
bool las_has_rgb(int f) noexcept { return layout(f).rgb >= 0; }
bool las_has_nir(int f) noexcept { return layout(f).nir >= 0; }
bool las_has_wave_packet(int f) noexcept { return layout(f).wave >= 0; }

int LasExtraBytes::elements() const noexcept {
  if (data_type == 0 || data_type <= 10) return 1;
  return data_type <= 20 ? 2 : 3;
}
int LasExtraBytes::element_size() const noexcept {
  if (data_type == 0) return options;  // undocumented extra bytes: their count is in options
  static constexpr int sizes[10] = {1, 1, 2, 2, 4, 4, 8, 8, 4, 8};
  const int base = data_type <= 10 ? data_type : (data_type - 11) % 10 + 1;
  return base >= 1 && base <= 10 ? sizes[base - 1] : 0;
}

void LasPoints::clear() {
  for (auto* v : {&return_number, &number_of_returns, &scan_direction, &edge_of_flight_line, &classification, &class_flags, &scanner_channel,
                  &user_data, &wave_packet, &extra}) {
    v->clear();
  }
  x.clear(), y.clear(), z.clear(), intensity.clear(), scan_angle.clear(), point_source_id.clear(), gps_time.clear();
  red.clear(), green.clear(), blue.clear(), nir.clear();
}

void LasPoints::reserve(std::size_t n) {
  x.reserve(n), y.reserve(n), z.reserve(n), intensity.reserve(n), return_number.reserve(n), number_of_returns.reserve(n);
  scan_direction.reserve(n), edge_of_flight_line.reserve(n), classification.reserve(n), user_data.reserve(n);
  scan_angle.reserve(n), point_source_id.reserve(n);
  if (format >= 6) class_flags.reserve(n), scanner_channel.reserve(n);
  const Layout l = layout(format);
  if (l.gps >= 0) gps_time.reserve(n);
  if (l.rgb >= 0) red.reserve(n), green.reserve(n), blue.reserve(n);
  if (l.nir >= 0) nir.reserve(n);
  if (l.wave >= 0) wave_packet.reserve(29 * n);
  extra.reserve(extra_size * n);
}

void decode_las_records(const std::uint8_t* rec, std::size_t n, int format, std::size_t record_length, LasPoints& out) {
  out.format = format;
  const std::size_t base = static_cast<std::size_t>(las_point_size(format));
  out.extra_size = record_length - base;
  const Layout l = layout(format);
  const std::size_t at = out.size();
  auto grow = [&](auto& v) { v.resize(at + n); return v.data() + at; };
  auto* X = grow(out.x);
  auto* Y = grow(out.y);
  auto* Z = grow(out.z);
  auto* I = grow(out.intensity);
  auto* rn = grow(out.return_number);
  auto* nr = grow(out.number_of_returns);
  auto* sd = grow(out.scan_direction);
  auto* ef = grow(out.edge_of_flight_line);
  auto* cl = grow(out.classification);
  auto* ud = grow(out.user_data);
  auto* sa = grow(out.scan_angle);
  auto* ps = grow(out.point_source_id);
  const bool ext = format >= 6;
  std::uint8_t* cf = ext ? grow(out.class_flags) : nullptr;
  std::uint8_t* sc = ext ? grow(out.scanner_channel) : nullptr;
  double* gps = l.gps >= 0 ? grow(out.gps_time) : nullptr;
  std::uint16_t *R = nullptr, *G = nullptr, *B = nullptr, *N = nullptr;
  if (l.rgb >= 0) R = grow(out.red), G = grow(out.green), B = grow(out.blue);
  if (l.nir >= 0) N = grow(out.nir);
  std::uint8_t* wp = nullptr;
  if (l.wave >= 0) {
    out.wave_packet.resize((at + n) * 29);
    wp = out.wave_packet.data() + at * 29;
  }
  std::uint8_t* ex = nullptr;
  if (out.extra_size > 0) {
    out.extra.resize((at + n) * out.extra_size);
    ex = out.extra.data() + at * out.extra_size;
  }
  for (std::size_t k = 0; k < n; ++k, rec += record_length) {
    X[k] = get<std::int32_t>(rec);
    Y[k] = get<std::int32_t>(rec + 4);
    Z[k] = get<std::int32_t>(rec + 8);
    I[k] = get<std::uint16_t>(rec + 12);
    const std::uint8_t b14 = rec[14], b15 = rec[15];
    if (!ext) {
      rn[k] = b14 & 7;
      nr[k] = (b14 >> 3) & 7;
      sd[k] = (b14 >> 6) & 1;
      ef[k] = b14 >> 7;
      cl[k] = b15;  // the class and the three flag bits stay together, as formats 0-5 store them
      sa[k] = static_cast<std::int8_t>(rec[16]);
      ud[k] = rec[17];
      ps[k] = get<std::uint16_t>(rec + 18);
    } else {
      rn[k] = b14 & 15;
      nr[k] = b14 >> 4;
      cf[k] = b15 & 15;
      sc[k] = (b15 >> 4) & 3;
      sd[k] = (b15 >> 6) & 1;
      ef[k] = b15 >> 7;
      cl[k] = rec[16];
      ud[k] = rec[17];
      sa[k] = get<std::int16_t>(rec + 18);
      ps[k] = get<std::uint16_t>(rec + 20);
    }
    if (gps) gps[k] = get<double>(rec + l.gps);
    if (R) {
      R[k] = get<std::uint16_t>(rec + l.rgb);
      G[k] = get<std::uint16_t>(rec + l.rgb + 2);
      B[k] = get<std::uint16_t>(rec + l.rgb + 4);
    }
    if (N) N[k] = get<std::uint16_t>(rec + l.nir);
    if (wp) std::memcpy(wp + 29 * k, rec + l.wave, 29);
    if (ex) std::memcpy(ex + out.extra_size * k, rec + base, out.extra_size);
  }
}

void encode_las_record(const LasPoints& p, std::size_t k, std::uint8_t* rec) {
  const int format = p.format;
  const Layout l = layout(format);
  put(rec, p.x[k]);
  put(rec + 4, p.y[k]);
  put(rec + 8, p.z[k]);
  put(rec + 12, p.intensity[k]);
  auto at = [k](const std::vector<std::uint8_t>& v) -> std::uint8_t { return k < v.size() ? v[k] : 0; };
  if (format < 6) {
    rec[14] = static_cast<std::uint8_t>((at(p.return_number) & 7) | ((at(p.number_of_returns) & 7) << 3) | ((at(p.scan_direction) & 1) << 6) |
                                        ((at(p.edge_of_flight_line) & 1) << 7));
    rec[15] = at(p.classification);
    rec[16] = static_cast<std::uint8_t>(static_cast<std::int8_t>(p.scan_angle[k]));
    rec[17] = at(p.user_data);
    put(rec + 18, p.point_source_id[k]);
  } else {
    rec[14] = static_cast<std::uint8_t>((at(p.return_number) & 15) | ((at(p.number_of_returns) & 15) << 4));
    rec[15] = static_cast<std::uint8_t>((at(p.class_flags) & 15) | ((at(p.scanner_channel) & 3) << 4) | ((at(p.scan_direction) & 1) << 6) |
                                        ((at(p.edge_of_flight_line) & 1) << 7));
    rec[16] = at(p.classification);
    rec[17] = at(p.user_data);
    put(rec + 18, p.scan_angle[k]);
    put(rec + 20, p.point_source_id[k]);
  }
  if (l.gps >= 0) put(rec + l.gps, k < p.gps_time.size() ? p.gps_time[k] : 0.0);
  if (l.rgb >= 0) {
    put(rec + l.rgb, k < p.red.size() ? p.red[k] : std::uint16_t{0});
    put(rec + l.rgb + 2, k < p.green.size() ? p.green[k] : std::uint16_t{0});
    put(rec + l.rgb + 4, k < p.blue.size() ? p.blue[k] : std::uint16_t{0});
  }
  if (l.nir >= 0) put(rec + l.nir, k < p.nir.size() ? p.nir[k] : std::uint16_t{0});
  if (l.wave >= 0) {
    if ((k + 1) * 29 <= p.wave_packet.size()) std::memcpy(rec + l.wave, p.wave_packet.data() + 29 * k, 29);
    else std::memset(rec + l.wave, 0, 29);
  }
  const std::size_t base = static_cast<std::size_t>(las_point_size(format));
  if (p.extra_size > 0) {
    if ((k + 1) * p.extra_size <= p.extra.size()) std::memcpy(rec + base, p.extra.data() + p.extra_size * k, p.extra_size);
    else std::memset(rec + base, 0, p.extra_size);
  }
}

// ---------------------------------------------------------------------------------------------------
// Reader

LasReader::LasReader(LasReader&& o) noexcept { *this = std::move(o); }
LasReader& LasReader::operator=(LasReader&& o) noexcept {
  if (this != &o) {
    if (fp_) std::fclose(fp_);
    file_ = std::move(o.file_);
    fp_ = std::exchange(o.fp_, nullptr);
    file_size_ = o.file_size_;
    header_ = std::move(o.header_);
    vlrs_ = std::move(o.vlrs_);
    extra_ = std::move(o.extra_);
    read_ = o.read_;
    buffer_ = std::move(o.buffer_);
    laz_ = std::move(o.laz_);
  }
  return *this;
}
LasReader::~LasReader() {
  if (fp_) std::fclose(fp_);
}

Result<LasReader> LasReader::open(const std::filesystem::path& file) {
  LasReader r;
  r.file_ = file;
  const std::string name = file.string();
  std::error_code ec;
  const auto size = std::filesystem::file_size(file, ec);
  if (ec) return fail(Errc::not_found, "{}: {}", name, ec.message());
  r.file_size_ = size;
  r.fp_ = std::fopen(name.c_str(), "rb");
  if (!r.fp_) return fail(Errc::io_error, "{}: cannot open: {}", name, std::strerror(errno));
  auto bad = [&](std::string why) { return fail(Errc::parse_error, "{}: {}", name, why); };
  if (size < 227) return bad(fmt::format("{} bytes is too short for a LAS header (227 bytes at least)", size));
  std::uint8_t h[375] = {};
  const std::size_t head = static_cast<std::size_t>(std::min<std::uint64_t>(size, 375));
  LITHOSCAN_TRY(read_at(r.fp_, 0, h, head, file, "the header"));
  if (std::memcmp(h, "LASF", 4) != 0) return bad("not a LAS file (the signature is not 'LASF')");
  LasHeader& H = r.header_;
  H.file_source_id = get<std::uint16_t>(h + 4);
  H.global_encoding = get<std::uint16_t>(h + 6);
  std::memcpy(H.guid.data(), h + 8, 16);
  H.version_major = h[24];
  H.version_minor = h[25];
  if (H.version_major != 1 || H.version_minor > 4) {
    return fail(Errc::parse_error, "{}: LAS version {}.{} is not supported (1.0 to 1.4)", name, H.version_major, H.version_minor);
  }
  H.system_identifier = fixed_string(h + 26, 32);
  H.generating_software = fixed_string(h + 58, 32);
  H.creation_day = get<std::uint16_t>(h + 90);
  H.creation_year = get<std::uint16_t>(h + 92);
  H.header_size = get<std::uint16_t>(h + 94);
  H.offset_to_points = get<std::uint32_t>(h + 96);
  H.number_of_vlrs = get<std::uint32_t>(h + 100);
  const std::uint8_t format_byte = h[104];
  H.compressed = (format_byte & 0xC0) != 0;
  H.point_format = format_byte & 0x3F;
  H.record_length = get<std::uint16_t>(h + 105);
  H.point_count = get<std::uint32_t>(h + 107);
  for (int i = 0; i < 5; ++i) H.points_by_return[static_cast<std::size_t>(i)] = get<std::uint32_t>(h + 111 + 4 * i);
  for (int a = 0; a < 3; ++a) {
    const auto ua = static_cast<std::size_t>(a);
    H.scale[ua] = get<double>(h + 131 + 8 * a);
    H.offset[ua] = get<double>(h + 155 + 8 * a);
    H.max[ua] = get<double>(h + 179 + 16 * a);
    H.min[ua] = get<double>(h + 187 + 16 * a);
  }
  const std::uint16_t min_header = H.version_minor >= 4 ? 375 : H.version_minor == 3 ? 235 : 227;
  if (H.header_size < min_header) return bad(fmt::format("the header size {} is below the {} bytes of LAS 1.{}", H.header_size, min_header, H.version_minor));
  if (H.header_size > size) return bad(fmt::format("the header size {} passes the end of the file ({} bytes)", H.header_size, size));
  if (H.version_minor >= 3) H.waveform_offset = get<std::uint64_t>(h + 227);
  if (H.version_minor >= 4) {
    H.evlr_offset = get<std::uint64_t>(h + 235);
    H.evlr_count = get<std::uint32_t>(h + 243);
    const std::uint64_t count64 = get<std::uint64_t>(h + 247);
    // Writers of 1.4 files set the legacy count to 0 when the 64-bit count holds it (formats 6-10 must).
    if (count64 != 0 || H.point_count == 0) H.point_count = count64;
    for (int i = 0; i < 15; ++i) H.points_by_return[static_cast<std::size_t>(i)] = get<std::uint64_t>(h + 255 + 8 * i);
  }
  for (int a = 0; a < 3; ++a) {
    const double s = H.scale[static_cast<std::size_t>(a)];
    if (!(std::isfinite(s) && s != 0.0) || !std::isfinite(H.offset[static_cast<std::size_t>(a)])) {
      return bad(fmt::format("the {} scale {} or offset {} is not a usable number", "xyz"[a], s, H.offset[static_cast<std::size_t>(a)]));
    }
  }
  if (las_point_size(H.point_format) == 0) {
    return fail(Errc::parse_error, "{}: point data record format {} is not defined (LAS has formats 0 to 10)", name, H.point_format);
  }
  if (H.record_length < las_point_size(H.point_format)) {
    return bad(fmt::format("the record length {} is shorter than the {} bytes of point format {}", H.record_length,
                           las_point_size(H.point_format), H.point_format));
  }
  if (H.offset_to_points < H.header_size || H.offset_to_points > size) {
    return bad(fmt::format("the offset to the points {} is outside the file (header {} bytes, file {} bytes)", H.offset_to_points, H.header_size, size));
  }
  // VLRs: each a 54-byte header and its data, all before the points.
  std::uint64_t pos = H.header_size;
  for (std::uint32_t i = 0; i < H.number_of_vlrs; ++i) {
    if (pos + 54 > H.offset_to_points) {
      return bad(fmt::format("the header declares {} VLRs; VLR {} starts at {} and passes the start of the points at {}", H.number_of_vlrs, i, pos,
                             H.offset_to_points));
    }
    std::uint8_t v[54];
    LITHOSCAN_TRY(read_at(r.fp_, pos, v, 54, file, "a VLR header"));
    LasVlr vlr;
    vlr.user_id = fixed_string(v + 2, 16);
    vlr.record_id = get<std::uint16_t>(v + 18);
    const std::uint16_t len = get<std::uint16_t>(v + 20);
    vlr.description = fixed_string(v + 22, 32);
    if (pos + 54 + len > H.offset_to_points) {
      return bad(fmt::format("VLR {} ('{}' {}) of {} bytes passes the start of the points at {}", i, vlr.user_id, vlr.record_id, len, H.offset_to_points));
    }
    vlr.data.resize(len);
    if (len > 0) LITHOSCAN_TRY(read_at(r.fp_, pos + 54, vlr.data.data(), len, file, "a VLR"));
    pos += 54 + len;
    r.vlrs_.push_back(std::move(vlr));
  }
  if (H.evlr_count > 0 && H.evlr_offset > 0) {
    if (H.evlr_offset < H.offset_to_points || H.evlr_offset > size) {
      return bad(fmt::format("the EVLR offset {} is outside the file ({} bytes)", H.evlr_offset, size));
    }
    std::uint64_t ep = H.evlr_offset;
    for (std::uint32_t i = 0; i < H.evlr_count; ++i) {
      if (ep + 60 > size) return bad(fmt::format("EVLR {} of {} starts at {}, past the end of the file ({} bytes)", i, H.evlr_count, ep, size));
      std::uint8_t v[60];
      LITHOSCAN_TRY(read_at(r.fp_, ep, v, 60, file, "an EVLR header"));
      LasVlr vlr;
      vlr.extended = true;
      vlr.user_id = fixed_string(v + 2, 16);
      vlr.record_id = get<std::uint16_t>(v + 18);
      const std::uint64_t len = get<std::uint64_t>(v + 20);
      vlr.description = fixed_string(v + 28, 32);
      if (len > size - ep - 60) return bad(fmt::format("EVLR {} declares {} bytes, the file holds {} after it", i, len, size - ep - 60));
      // Waveform data (record 65535) can be large and is not needed for the points: keep its size only.
      if (!(vlr.user_id == "LASF_Spec" && vlr.record_id == 65535) && len <= (64U << 20)) {
        vlr.data.resize(static_cast<std::size_t>(len));
        if (len > 0) LITHOSCAN_TRY(read_at(r.fp_, ep + 60, vlr.data.data(), static_cast<std::size_t>(len), file, "an EVLR"));
      }
      ep += 60 + len;
      r.vlrs_.push_back(std::move(vlr));
    }
  }
  // Extra Bytes descriptors.
  const std::size_t extra_room = H.record_length - static_cast<std::size_t>(las_point_size(H.point_format));
  for (const auto& vlr : r.vlrs_) {
    if (vlr.user_id != "LASF_Spec" || vlr.record_id != 4) continue;
    if (vlr.data.size() % 192 != 0) return bad(fmt::format("the Extra Bytes VLR holds {} bytes, not a multiple of 192", vlr.data.size()));
    std::size_t used = 0;
    for (std::size_t o = 0; o < vlr.data.size(); o += 192) {
      const std::uint8_t* d = vlr.data.data() + o;
      LasExtraBytes e;
      e.data_type = d[2];
      e.options = d[3];
      e.name = fixed_string(d + 4, 32);
      std::memcpy(e.no_data.data(), d + 40, 24);
      std::memcpy(e.min.data(), d + 64, 24);
      std::memcpy(e.max.data(), d + 88, 24);
      for (int j = 0; j < 3; ++j) {
        e.scale[static_cast<std::size_t>(j)] = get<double>(d + 112 + 8 * j);
        e.offset[static_cast<std::size_t>(j)] = get<double>(d + 136 + 8 * j);
      }
      e.description = fixed_string(d + 160, 32);
      if (e.data_type > 30) return bad(fmt::format("extra bytes field '{}' has data type {} (0 to 30 are defined)", e.name, e.data_type));
      used += static_cast<std::size_t>(e.size());
      if (used > extra_room) {
        return bad(fmt::format("the Extra Bytes VLR describes {} bytes a point; the records have {} beyond point format {}", used, extra_room,
                               H.point_format));
      }
      r.extra_.push_back(std::move(e));
    }
  }
  if (H.compressed) {
    auto laz = LazDecoder::create(r.fp_, file, H, r.vlrs_, size);
    if (!laz) return fail(laz.error());
    r.laz_ = std::move(*laz);
  } else {
    const std::uint64_t room = size - H.offset_to_points;
    if (H.point_count > room / H.record_length) {
      return bad(fmt::format("the header declares {} points of {} bytes ({} bytes), the file holds {} bytes of points (truncated, or a wrong count)",
                             H.point_count, H.record_length, static_cast<double>(H.point_count) * H.record_length, room));
    }
  }
  return r;
}

Result<std::size_t> LasReader::read(LasPoints& out, std::size_t max_points) {
  out.clear();
  out.format = header_.point_format;
  out.extra_size = header_.record_length - static_cast<std::size_t>(las_point_size(header_.point_format));
  const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(max_points, points_remaining()));
  if (n == 0) return std::size_t{0};
  buffer_.resize(n * header_.record_length);
  if (laz_) {
    LITHOSCAN_TRY(laz_->decode(buffer_.data(), n));
  } else {
    LITHOSCAN_TRY(read_at(fp_, header_.offset_to_points + read_ * header_.record_length, buffer_.data(), buffer_.size(), file_, "point records"));
  }
  decode_las_records(buffer_.data(), n, header_.point_format, header_.record_length, out);
  read_ += n;
  return n;
}

Result<LasFile> read_las_file(const std::filesystem::path& file) {
  auto reader = LasReader::open(file);
  if (!reader) return fail(reader.error());
  LasFile las;
  las.header = reader->header();
  las.vlrs = reader->vlrs();
  las.extra_bytes = reader->extra_bytes();
  las.points.format = las.header.point_format;
  las.points.extra_size = las.header.record_length - static_cast<std::size_t>(las_point_size(las.header.point_format));
  las.points.reserve(static_cast<std::size_t>(las.header.compressed ? std::min(las.header.point_count, reader->file_size()) : las.header.point_count));
  LasPoints chunk;
  for (;;) {
    auto n = reader->read(chunk);
    if (!n) return fail(n.error());
    if (*n == 0) break;
    // Appending a chunk: re-decoding is not needed, the vectors are concatenated.
    auto cat = [](auto& dst, const auto& src) { dst.insert(dst.end(), src.begin(), src.end()); };
    auto& p = las.points;
    cat(p.x, chunk.x), cat(p.y, chunk.y), cat(p.z, chunk.z), cat(p.intensity, chunk.intensity);
    cat(p.return_number, chunk.return_number), cat(p.number_of_returns, chunk.number_of_returns);
    cat(p.scan_direction, chunk.scan_direction), cat(p.edge_of_flight_line, chunk.edge_of_flight_line);
    cat(p.classification, chunk.classification), cat(p.class_flags, chunk.class_flags), cat(p.scanner_channel, chunk.scanner_channel);
    cat(p.user_data, chunk.user_data), cat(p.scan_angle, chunk.scan_angle), cat(p.point_source_id, chunk.point_source_id);
    cat(p.gps_time, chunk.gps_time), cat(p.red, chunk.red), cat(p.green, chunk.green), cat(p.blue, chunk.blue), cat(p.nir, chunk.nir);
    cat(p.wave_packet, chunk.wave_packet), cat(p.extra, chunk.extra);
  }
  return las;
}

// ---------------------------------------------------------------------------------------------------
// To a PointCloud

namespace {

// The value of one element of an extra bytes field, scale and offset applied.
double extra_value(const LasExtraBytes& e, int element, const std::uint8_t* p) {
  const int base = e.data_type <= 10 ? e.data_type : (e.data_type - 11) % 10 + 1;
  double v = 0;
  switch (base) {
    case 1: v = p[0]; break;
    case 2: v = static_cast<std::int8_t>(p[0]); break;
    case 3: v = get<std::uint16_t>(p); break;
    case 4: v = get<std::int16_t>(p); break;
    case 5: v = get<std::uint32_t>(p); break;
    case 6: v = get<std::int32_t>(p); break;
    case 7: v = static_cast<double>(get<std::uint64_t>(p)); break;
    case 8: v = static_cast<double>(get<std::int64_t>(p)); break;
    case 9: v = get<float>(p); break;
    case 10: v = get<double>(p); break;
    default: break;
  }
  const auto ue = static_cast<std::size_t>(element);
  if (e.options & 8) v *= e.scale[ue];
  if (e.options & 16) v += e.offset[ue];
  return v;
}

const char* const kStandardNames[] = {"classification", "return_number", "number_of_returns", "gps_time", "gps_time_lo", "nir", "user_data",
                                      "point_source_id", "scan_angle_deg", "scanner_channel", "class_flags", "scan_direction",
                                      "edge_of_flight_line", "red", "green", "blue", "intensity"};

std::string extra_name(const LasExtraBytes& e, int element, std::size_t index) {
  std::string n = e.name.empty() ? fmt::format("extra_{}", index) : e.name;
  for (const char* s : kStandardNames) {
    if (n == s) n = "extra_" + n;
  }
  if (e.elements() > 1) n += fmt::format("[{}]", element);
  return n;
}

}  // namespace

void append_to_cloud(const LasPoints& p, const LasHeader& h, const std::vector<LasExtraBytes>& extra, PointCloud& cloud) {
  const std::size_t n = p.size();
  const std::size_t at = cloud.points.size();
  cloud.points.resize(at + n);
  for (std::size_t k = 0; k < n; ++k) {
    cloud.points[at + k] = Eigen::Vector3d(h.scale[0] * p.x[k] + h.offset[0], h.scale[1] * p.y[k] + h.offset[1], h.scale[2] * p.z[k] + h.offset[2]);
  }
  // The attribute columns are reserved as the points are (read_las reserves the header's count), so
  // that chunk after chunk they never move.
  auto reserve_as_points = [&](auto& v) {
    if (v.capacity() < at + n) v.reserve(std::max(cloud.points.capacity(), at + n));
  };
  reserve_as_points(cloud.intensity);
  cloud.intensity.resize(at + n);
  for (std::size_t k = 0; k < n; ++k) cloud.intensity[at + k] = p.intensity[k];
  if (!p.red.empty()) {
    reserve_as_points(cloud.colors);
    cloud.colors.resize(at + n);
    for (std::size_t k = 0; k < n; ++k) {
      cloud.colors[at + k] = Rgb{static_cast<std::uint8_t>(p.red[k] >> 8), static_cast<std::uint8_t>(p.green[k] >> 8), static_cast<std::uint8_t>(p.blue[k] >> 8)};
    }
  }
  auto column = [&](const std::string& name, auto&& value) {
    auto& v = cloud.scalars[name];
    reserve_as_points(v);
    v.resize(at + n);
    for (std::size_t k = 0; k < n; ++k) v[at + k] = static_cast<float>(value(k));
  };
  // The fields that are zero in most files: a column only from the first chunk with a non-zero value
  // (the points before it are zeros), so that a file without them never allocates them.
  auto optional_column = [&](const std::string& name, const auto& field, auto&& value) {
    if (!cloud.scalars.contains(name) && std::all_of(field.begin(), field.end(), [](auto v) { return v == 0; })) return;
    column(name, value);
  };
  column("classification", [&](std::size_t k) { return p.format < 6 ? p.classification[k] & 31 : p.classification[k]; });
  column("return_number", [&](std::size_t k) { return p.return_number[k]; });
  column("number_of_returns", [&](std::size_t k) { return p.number_of_returns[k]; });
  if (!p.gps_time.empty()) {
    // GPS time is a double of ~1e8-1e9 s; a float column alone keeps it to 8-64 s (test1_4.las's 1,000
    // distinct times became one). gps_time holds float(t), gps_time_lo the rest t - float(t), which a
    // float holds to ~1e-7 of itself: together t to ~1 us (las_gps_time() adds them up again). Like the
    // mostly-zero fields, gps_time_lo only from the first chunk whose times a float does not hold.
    column("gps_time", [&](std::size_t k) { return p.gps_time[k]; });
    const auto rest = [&](std::size_t k) { return p.gps_time[k] - static_cast<double>(static_cast<float>(p.gps_time[k])); };
    bool needed = cloud.scalars.contains("gps_time_lo");
    for (std::size_t k = 0; k < n && !needed; ++k) needed = rest(k) != 0.0;
    if (needed) column("gps_time_lo", rest);
  }
  if (!p.nir.empty()) column("nir", [&](std::size_t k) { return p.nir[k]; });
  optional_column("user_data", p.user_data, [&](std::size_t k) { return p.user_data[k]; });
  optional_column("point_source_id", p.point_source_id, [&](std::size_t k) { return p.point_source_id[k]; });
  optional_column("scan_angle_deg", p.scan_angle, [&](std::size_t k) { return p.format < 6 ? double(p.scan_angle[k]) : 0.006 * p.scan_angle[k]; });
  optional_column("scan_direction", p.scan_direction, [&](std::size_t k) { return p.scan_direction[k]; });
  optional_column("edge_of_flight_line", p.edge_of_flight_line, [&](std::size_t k) { return p.edge_of_flight_line[k]; });
  if (p.format >= 6) {
    optional_column("scanner_channel", p.scanner_channel, [&](std::size_t k) { return p.scanner_channel[k]; });
    optional_column("class_flags", p.class_flags, [&](std::size_t k) { return p.class_flags[k]; });
  } else if (cloud.scalars.contains("class_flags") || std::any_of(p.classification.begin(), p.classification.end(), [](std::uint8_t c) { return c >> 5; })) {
    column("class_flags", [&](std::size_t k) { return p.classification[k] >> 5; });
  }
  std::size_t off = 0;
  for (std::size_t i = 0; i < extra.size(); ++i) {
    const auto& e = extra[i];
    if (e.data_type != 0) {
      for (int el = 0; el < e.elements(); ++el) {
        const std::size_t eo = off + static_cast<std::size_t>(el * e.element_size());
        column(extra_name(e, el, i), [&](std::size_t k) { return extra_value(e, el, p.extra.data() + k * p.extra_size + eo); });
      }
    }
    off += static_cast<std::size_t>(e.size());
  }
}

std::vector<double> las_gps_time(const PointCloud& cloud) {
  const std::size_t n = cloud.size();
  std::vector<double> t(n, 0.0);
  auto hi = cloud.scalars.find("gps_time");
  if (hi == cloud.scalars.end() || hi->second.size() != n) return t;
  auto lo = cloud.scalars.find("gps_time_lo");
  const bool with_lo = lo != cloud.scalars.end() && lo->second.size() == n;
  for (std::size_t k = 0; k < n; ++k) t[k] = static_cast<double>(hi->second[k]) + (with_lo ? static_cast<double>(lo->second[k]) : 0.0);
  return t;
}

std::string las_wkt_of(const LasVlr& vlr) {
  std::string text(vlr.data.begin(), vlr.data.end());
  if (const auto nul = text.find('\0'); nul != std::string::npos) text.resize(nul);
  return text;
}

std::string las_crs_wkt(const std::vector<LasVlr>& vlrs) {
  for (const auto& v : vlrs) {
    if (v.user_id == "LASF_Projection" && v.record_id == 2112) return las_wkt_of(v);
  }
  return {};
}

Result<LoadedCloud> read_las(const std::filesystem::path& file) {
  auto reader = LasReader::open(file);
  if (!reader) return fail(reader.error());
  const LasHeader& h = reader->header();
  LoadedCloud out;
  out.format = fmt::format("{}/{}.{}/{}", h.compressed ? "laz" : "las", h.version_major, h.version_minor, h.point_format);
  out.comments.push_back(fmt::format("generating software: {}", h.generating_software));
  PointCloud& c = out.cloud;
  // The count was checked against the file size (LAZ: against the chunk table, which bounds it less
  // tightly: the reservation stops at a point a compressed byte, beyond which the vectors grow).
  c.points.reserve(static_cast<std::size_t>(h.compressed ? std::min(h.point_count, reader->file_size()) : h.point_count));
  LasPoints chunk;
  // Colours: 16-bit >> 8, unless the whole file stays within 0-255 (8-bit values stored as they are,
  // as simple.las does): then the values themselves. While every value so far is <= 255 the chunks
  // get their values; the first chunk above 255 sets the points before it to what >> 8 gives them: 0.
  bool eight_bit = true;
  for (;;) {
    const std::size_t at = c.size();
    auto n = reader->read(chunk, 1 << 16);
    if (!n) return fail(n.error());
    if (*n == 0) break;
    append_to_cloud(chunk, h, reader->extra_bytes(), c);
    if (eight_bit && !chunk.red.empty()) {
      std::uint16_t max_rgb = 0;
      for (std::size_t k = 0; k < *n; ++k) max_rgb = std::max({max_rgb, chunk.red[k], chunk.green[k], chunk.blue[k]});
      if (max_rgb <= 255) {
        for (std::size_t k = 0; k < *n; ++k) {
          c.colors[at + k] = Rgb{static_cast<std::uint8_t>(chunk.red[k]), static_cast<std::uint8_t>(chunk.green[k]), static_cast<std::uint8_t>(chunk.blue[k])};
        }
      } else {
        eight_bit = false;
        std::fill(c.colors.begin(), c.colors.begin() + static_cast<std::ptrdiff_t>(at), Rgb{0, 0, 0});
      }
    }
  }
  // Fields that are zero everywhere carry nothing: not kept (they read back as zero when written to LAS).
  for (const char* name : {"user_data", "point_source_id", "scan_angle_deg", "scanner_channel", "class_flags", "scan_direction", "edge_of_flight_line",
                           "gps_time_lo"}) {
    auto it = c.scalars.find(name);
    if (it != c.scalars.end() && std::all_of(it->second.begin(), it->second.end(), [](float v) { return v == 0.0f; })) c.scalars.erase(it);
  }
  for (const auto& v : reader->vlrs()) {
    const std::string text(v.data.begin(), v.data.end());
    if (v.user_id == "lithoscan" && v.record_id == 2 && text.starts_with("unit: ")) c.unit = text.substr(6);
    if (v.user_id == "LASF_Projection" && v.record_id == 2112) out.comments.push_back("crs: " + las_wkt_of(v));
  }
  out.points_in_file = c.size();
  // LAS coordinates are integers: always finite.
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Writer

namespace {

std::vector<std::uint8_t> extra_bytes_vlr(const std::vector<LasExtraBytes>& extra) {
  std::vector<std::uint8_t> d(192 * extra.size(), 0);
  for (std::size_t i = 0; i < extra.size(); ++i) {
    const auto& e = extra[i];
    std::uint8_t* p = d.data() + 192 * i;
    p[2] = e.data_type;
    p[3] = e.options;
    put_string(p + 4, 32, e.name);
    std::memcpy(p + 40, e.no_data.data(), 24);
    std::memcpy(p + 64, e.min.data(), 24);
    std::memcpy(p + 88, e.max.data(), 24);
    for (int j = 0; j < 3; ++j) {
      put(p + 112 + 8 * j, e.scale[static_cast<std::size_t>(j)]);
      put(p + 136 + 8 * j, e.offset[static_cast<std::size_t>(j)]);
    }
    put_string(p + 160, 32, e.description);
  }
  return d;
}

}  // namespace

namespace {

// What the header says about the points: their count, the counts by return and the bounds.
struct LasStats {
  std::uint64_t n = 0;
  std::array<std::uint64_t, 15> by_return{};
  std::array<std::int64_t, 3> lo{0, 0, 0}, hi{0, 0, 0};
  void add(const LasPoints& p) {
    for (std::size_t k = 0; k < p.size(); ++k, ++n) {
      const std::int64_t c[3] = {p.x[k], p.y[k], p.z[k]};
      for (std::size_t a = 0; a < 3; ++a) {
        lo[a] = n == 0 ? c[a] : std::min(lo[a], c[a]);
        hi[a] = n == 0 ? c[a] : std::max(hi[a], c[a]);
      }
      const int r = p.return_number[k];
      if (r >= 1 && r <= 15) ++by_return[static_cast<std::size_t>(r - 1)];
    }
  }
};

// The LAS 1.4 header and the VLRs for points of `format` with `extra_size` extra bytes.
Result<std::string> las_head(const std::filesystem::path& file, const LasHeader& src, const std::vector<LasVlr>& given,
                             const std::vector<LasExtraBytes>& extra_bytes, int format, std::size_t extra_size, const LasStats& st) {
  if (las_point_size(format) == 0) return fail(Errc::invalid_argument, "{}: point format {} cannot be written", file.string(), format);
  std::size_t described = 0;
  for (const auto& e : extra_bytes) described += static_cast<std::size_t>(e.size());
  if (described > extra_size) {
    return fail(Errc::invalid_argument, "{}: the extra bytes fields need {} bytes a point, the points carry {}", file.string(), described, extra_size);
  }
  const std::size_t record = static_cast<std::size_t>(las_point_size(format)) + extra_size;
  if (record > 65535) return fail(Errc::invalid_argument, "{}: records of {} bytes are longer than LAS allows", file.string(), record);
  // VLRs: those given (not EVLRs, not a stale Extra Bytes or LASzip VLR), then the Extra Bytes VLR.
  std::vector<LasVlr> vlrs;
  for (const auto& v : given) {
    if (v.extended || (v.user_id == "LASF_Spec" && v.record_id == 4) || v.user_id == "laszip encoded") continue;
    if (v.data.size() > 65535) continue;
    vlrs.push_back(v);
  }
  if (!extra_bytes.empty()) vlrs.push_back(LasVlr{"LASF_Spec", 4, "Extra Bytes", extra_bytes_vlr(extra_bytes), false});
  std::size_t offset = 375;
  for (const auto& v : vlrs) offset += 54 + v.data.size();
  std::uint8_t h[375] = {};
  std::memcpy(h, "LASF", 4);
  put(h + 4, src.file_source_id);
  // Bit 4: WKT CRS (required for formats 6-10); bit 0 (GPS time type) kept from the source.
  put(h + 6, static_cast<std::uint16_t>((src.global_encoding & 1) | (format >= 6 ? 16 : (src.global_encoding & 16))));
  std::memcpy(h + 8, src.guid.data(), 16);
  h[24] = 1;
  h[25] = 4;
  put_string(h + 26, 32, src.system_identifier);
  put_string(h + 58, 32, src.generating_software);
  put(h + 90, src.creation_day);
  put(h + 92, src.creation_year);
  put(h + 94, std::uint16_t{375});
  put(h + 96, static_cast<std::uint32_t>(offset));
  put(h + 100, static_cast<std::uint32_t>(vlrs.size()));
  h[104] = static_cast<std::uint8_t>(format);
  put(h + 105, static_cast<std::uint16_t>(record));
  const bool legacy = format < 6 && st.n <= std::numeric_limits<std::uint32_t>::max();
  put(h + 107, static_cast<std::uint32_t>(legacy ? st.n : 0));
  for (int i = 0; i < 5; ++i) put(h + 111 + 4 * i, static_cast<std::uint32_t>(legacy ? st.by_return[static_cast<std::size_t>(i)] : 0));
  for (int a = 0; a < 3; ++a) {
    const auto ua = static_cast<std::size_t>(a);
    put(h + 131 + 8 * a, src.scale[ua]);
    put(h + 155 + 8 * a, src.offset[ua]);
    put(h + 179 + 16 * a, src.scale[ua] * static_cast<double>(st.hi[ua]) + src.offset[ua]);
    put(h + 187 + 16 * a, src.scale[ua] * static_cast<double>(st.lo[ua]) + src.offset[ua]);
  }
  put(h + 227, std::uint64_t{0});
  put(h + 235, std::uint64_t{0});
  put(h + 243, std::uint32_t{0});
  put(h + 247, st.n);
  for (int i = 0; i < 15; ++i) put(h + 255 + 8 * i, st.by_return[static_cast<std::size_t>(i)]);
  std::string buf(reinterpret_cast<const char*>(h), 375);
  for (const auto& v : vlrs) {
    std::uint8_t vh[54] = {};
    put_string(vh + 2, 16, v.user_id);
    put(vh + 18, v.record_id);
    put(vh + 20, static_cast<std::uint16_t>(v.data.size()));
    put_string(vh + 22, 32, v.description);
    buf.append(reinterpret_cast<const char*>(vh), 54);
    buf.append(reinterpret_cast<const char*>(v.data.data()), v.data.size());
  }
  return buf;
}

// Encodes the points of `p` and appends them to `out` in blocks.
Result<void> write_records(AtomicFile& out, const LasPoints& p, std::vector<std::uint8_t>& block) {
  const std::size_t record = static_cast<std::size_t>(las_point_size(p.format)) + p.extra_size;
  constexpr std::size_t kBlock = 1 << 15;
  block.resize(kBlock * record);
  for (std::size_t b = 0; b < p.size(); b += kBlock) {
    const std::size_t e = std::min(p.size(), b + kBlock);
    for (std::size_t k = b; k < e; ++k) encode_las_record(p, k, block.data() + (k - b) * record);
    LITHOSCAN_TRY(out.write({reinterpret_cast<const char*>(block.data()), (e - b) * record}));
  }
  return {};
}

}  // namespace

Result<void> write_las(const std::filesystem::path& file, const LasFile& las) {
  LasStats st;
  st.add(las.points);
  auto head = las_head(file, las.header, las.vlrs, las.extra_bytes, las.points.format, las.points.extra_size, st);
  if (!head) return fail(head.error());
  auto out = AtomicFile::create(file);
  if (!out) return fail(out.error());
  LITHOSCAN_TRY(out->write(*head));
  std::vector<std::uint8_t> block;
  LITHOSCAN_TRY(write_records(*out, las.points, block));
  return out->commit();
}

Result<std::uint64_t> copy_las(const std::filesystem::path& in, const std::filesystem::path& out_file) {
  // Pass 1: the counts and bounds for the header; pass 2: the records. One chunk in memory at a time.
  LasStats st;
  LasPoints chunk;
  {
    auto r = LasReader::open(in);
    if (!r) return fail(r.error());
    for (;;) {
      auto n = r->read(chunk);
      if (!n) return fail(n.error());
      if (*n == 0) break;
      st.add(chunk);
    }
  }
  auto r = LasReader::open(in);
  if (!r) return fail(r.error());
  const std::size_t extra_size = r->header().record_length - static_cast<std::size_t>(las_point_size(r->header().point_format));
  auto head = las_head(out_file, r->header(), r->vlrs(), r->extra_bytes(), r->header().point_format, extra_size, st);
  if (!head) return fail(head.error());
  auto out = AtomicFile::create(out_file);
  if (!out) return fail(out.error());
  LITHOSCAN_TRY(out->write(*head));
  std::vector<std::uint8_t> block;
  for (;;) {
    auto n = r->read(chunk);
    if (!n) return fail(n.error());
    if (*n == 0) break;
    LITHOSCAN_TRY(write_records(*out, chunk, block));
  }
  LITHOSCAN_TRY(out->commit());
  return st.n;
}

LasFile cloud_to_las(const PointCloud& cloud, const LasWriteOptions& options) {
  LasFile las;
  const std::size_t n = cloud.size();
  auto scalar = [&](const char* name) -> const std::vector<float>* {
    auto it = cloud.scalars.find(name);
    return it != cloud.scalars.end() && it->second.size() == n ? &it->second : nullptr;
  };
  const int format = scalar("nir") ? 8 : cloud.has_colors() ? 7 : 6;
  LasHeader& h = las.header;
  h.system_identifier = options.system_identifier;
  h.generating_software = options.generating_software;
  h.point_format = static_cast<std::uint8_t>(format);
  {
    // File creation: day of the year (1-366) and year, UTC.
    const std::time_t now = std::time(nullptr);
    std::tm t{};
    gmtime_r(&now, &t);
    h.creation_day = static_cast<std::uint16_t>(t.tm_yday + 1);
    h.creation_year = static_cast<std::uint16_t>(t.tm_year + 1900);
  }
  // Bounds, scale and offset.
  Eigen::Vector3d lo = Eigen::Vector3d::Zero(), hi = Eigen::Vector3d::Zero();
  bool first = true;
  for (const auto& q : cloud.points) {
    if (!q.allFinite()) continue;
    if (first) lo = hi = q, first = false;
    lo = lo.cwiseMin(q);
    hi = hi.cwiseMax(q);
  }
  std::array<double, 3> offset{};
  for (int a = 0; a < 3; ++a) offset[static_cast<std::size_t>(a)] = std::floor(lo[a]);
  if (options.offset) offset = *options.offset;
  double scale = options.scale.value_or(cloud.unit == "um" ? 1e-1 : 1e-4);
  if (!options.scale) {
    for (int a = 0; a < 3; ++a) {
      const double span = std::max(std::abs(hi[a] - offset[static_cast<std::size_t>(a)]), std::abs(lo[a] - offset[static_cast<std::size_t>(a)]));
      while (span / scale > 2.0e9) scale *= 10;
    }
  }
  h.scale = {scale, scale, scale};
  h.offset = offset;
  LasPoints& p = las.points;
  p.format = format;
  auto quant = [&](double v, int a) {
    const double q = std::round((v - offset[static_cast<std::size_t>(a)]) / scale);
    return static_cast<std::int32_t>(std::clamp(q, -2147483648.0, 2147483647.0));
  };
  p.x.resize(n), p.y.resize(n), p.z.resize(n);
  for (std::size_t k = 0; k < n; ++k) {
    const auto& q = cloud.points[k];
    p.x[k] = q.allFinite() ? quant(q.x(), 0) : 0;
    p.y[k] = q.allFinite() ? quant(q.y(), 1) : 0;
    p.z[k] = q.allFinite() ? quant(q.z(), 2) : 0;
  }
  auto to_u = [](float v, float hi_v) { return static_cast<std::uint32_t>(std::clamp(std::round(v), 0.0f, hi_v)); };
  p.intensity.resize(n);
  if (cloud.has_intensity()) {
    for (std::size_t k = 0; k < n; ++k) p.intensity[k] = static_cast<std::uint16_t>(to_u(cloud.intensity[k], 65535));
  }
  auto u8 = [&](const char* name, std::vector<std::uint8_t>& dst, float hi_v, std::uint8_t fill) {
    dst.assign(n, fill);
    if (const auto* s = scalar(name)) {
      for (std::size_t k = 0; k < n; ++k) dst[k] = static_cast<std::uint8_t>(to_u((*s)[k], hi_v));
    }
  };
  u8("return_number", p.return_number, 15, 1);
  u8("number_of_returns", p.number_of_returns, 15, 1);
  u8("classification", p.classification, 255, 0);
  u8("class_flags", p.class_flags, 15, 0);
  u8("scanner_channel", p.scanner_channel, 3, 0);
  u8("scan_direction", p.scan_direction, 1, 0);
  u8("edge_of_flight_line", p.edge_of_flight_line, 1, 0);
  u8("user_data", p.user_data, 255, 0);
  p.scan_angle.assign(n, 0);
  if (const auto* s = scalar("scan_angle_deg")) {
    for (std::size_t k = 0; k < n; ++k) {
      p.scan_angle[k] = static_cast<std::int16_t>(std::clamp(std::round((*s)[k] / 0.006f), -30000.0f, 30000.0f));
    }
  }
  p.point_source_id.assign(n, 0);
  if (const auto* s = scalar("point_source_id")) {
    for (std::size_t k = 0; k < n; ++k) p.point_source_id[k] = static_cast<std::uint16_t>(to_u((*s)[k], 65535));
  }
  p.gps_time = las_gps_time(cloud);
  if (format >= 7) {
    p.red.resize(n), p.green.resize(n), p.blue.resize(n);
    for (std::size_t k = 0; k < n; ++k) {
      // 8-bit colours spread over 16 bits (LAS stores 0-65535): v * 257 maps 255 to 65535 and back by >> 8.
      p.red[k] = static_cast<std::uint16_t>(cloud.colors[k][0] * 257);
      p.green[k] = static_cast<std::uint16_t>(cloud.colors[k][1] * 257);
      p.blue[k] = static_cast<std::uint16_t>(cloud.colors[k][2] * 257);
    }
  }
  if (format == 8) {
    p.nir.resize(n);
    const auto* s = scalar("nir");
    for (std::size_t k = 0; k < n; ++k) p.nir[k] = static_cast<std::uint16_t>(to_u((*s)[k], 65535));
  }
  // Every other scalar: a float extra bytes field.
  std::vector<const std::vector<float>*> extra_cols;
  for (const auto& [name, values] : cloud.scalars) {
    if (values.size() != n) continue;
    if (std::find_if(std::begin(kStandardNames), std::end(kStandardNames), [&](const char* s) { return name == s; }) != std::end(kStandardNames)) {
      continue;
    }
    LasExtraBytes e;
    e.data_type = 9;
    e.name = name.starts_with("extra_") && name.size() > 6 ? name.substr(6) : name;
    e.name = e.name.substr(0, 32);
    e.description = name == "deviation" ? "signed distance to design, m" : "";
    las.extra_bytes.push_back(e);
    extra_cols.push_back(&values);
  }
  p.extra_size = 4 * extra_cols.size();
  p.extra.resize(p.extra_size * n);
  for (std::size_t k = 0; k < n; ++k) {
    for (std::size_t j = 0; j < extra_cols.size(); ++j) std::memcpy(p.extra.data() + k * p.extra_size + 4 * j, &(*extra_cols[j])[k], 4);
  }
  if (!options.comments.empty()) {
    std::string text;
    for (const auto& c : options.comments) text += c + "\n";
    if (text.size() > 60000) text.resize(60000);
    las.vlrs.push_back(LasVlr{"lithoscan", 1, "comments", std::vector<std::uint8_t>(text.begin(), text.end()), false});
  }
  if (!options.crs_wkt.empty()) {
    // LAS 1.4 R15 2.5: the OGC Coordinate System WKT record (LASF_Projection, 2112), a null-terminated
    // string; the header's WKT bit (global encoding bit 4) is set for point formats 6-10.
    std::vector<std::uint8_t> wkt(options.crs_wkt.begin(), options.crs_wkt.end());
    wkt.push_back(0);
    las.vlrs.push_back(LasVlr{"LASF_Projection", 2112, "OGC coordinate system WKT", std::move(wkt), false});
  }
  if (cloud.unit != "m") {
    const std::string text = "unit: " + cloud.unit;
    las.vlrs.push_back(LasVlr{"lithoscan", 2, "unit", std::vector<std::uint8_t>(text.begin(), text.end()), false});
  }
  return las;
}

Result<void> write_las(const std::filesystem::path& file, const PointCloud& cloud, const LasWriteOptions& options) {
  return write_las(file, cloud_to_las(cloud, options));
}

}  // namespace lithoscan::formats
