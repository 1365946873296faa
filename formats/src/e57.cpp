// SPDX-License-Identifier: GPL-3.0-or-later
// E57 reader and writer (formats/e57.hpp), from ASTM E2807: 1024-byte pages whose last 4 bytes are the
// CRC-32C (big-endian) of the other 1020; "logical" offsets count only those 1020 bytes a page. The
// XML section describes the scans; each scan's points are a CompressedVector binary section of data
// packets, each holding one buffer per field of the record prototype, values bit-packed LSB first.
#include "lithoscan/formats/e57.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <span>

#include <fmt/format.h>
#include <pugixml.hpp>

#include "lithoscan/core/files.hpp"
#include "bytes.hpp"

namespace lithoscan::formats {
namespace {

constexpr std::uint64_t kPage = 1024, kPayload = 1020;

std::array<std::uint32_t, 256 * 8> make_crc_table() {
  std::array<std::uint32_t, 256 * 8> t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ ((c & 1U) ? 0x82F63B78U : 0U);
    t[i] = c;
  }
  for (std::size_t s = 1; s < 8; ++s) {
    for (std::size_t i = 0; i < 256; ++i) t[s * 256 + i] = (t[(s - 1) * 256 + i] >> 8) ^ t[t[(s - 1) * 256 + i] & 0xFF];
  }
  return t;
}
const auto kCrcTable = make_crc_table();

std::uint64_t to_logical(std::uint64_t physical) { return physical / kPage * kPayload + physical % kPage; }
std::uint64_t to_physical(std::uint64_t logical) { return logical / kPayload * kPage + logical % kPayload; }

using bytes::get;

}  // namespace

std::uint32_t crc32c(const std::uint8_t* p, std::size_t n) noexcept {
  std::uint32_t c = 0xFFFFFFFFU;
  while (n >= 8) {  // slicing by 8
    std::uint32_t lo, hi;
    std::memcpy(&lo, p, 4);
    std::memcpy(&hi, p + 4, 4);
    lo ^= c;
    c = kCrcTable[7 * 256 + (lo & 0xFF)] ^ kCrcTable[6 * 256 + ((lo >> 8) & 0xFF)] ^ kCrcTable[5 * 256 + ((lo >> 16) & 0xFF)] ^
        kCrcTable[4 * 256 + (lo >> 24)] ^ kCrcTable[3 * 256 + (hi & 0xFF)] ^ kCrcTable[2 * 256 + ((hi >> 8) & 0xFF)] ^
        kCrcTable[1 * 256 + ((hi >> 16) & 0xFF)] ^ kCrcTable[hi >> 24];
    p += 8;
    n -= 8;
  }
  while (n--) c = (c >> 8) ^ kCrcTable[(c ^ *p++) & 0xFF];
  return c ^ 0xFFFFFFFFU;
}

// The file seen through its pages: every page CRC-checked the first time it is read.
struct E57Reader::Impl {
  std::filesystem::path file;
  std::FILE* fp = nullptr;
  std::uint64_t size = 0, pages = 0;
  std::vector<bool> verified;
  std::vector<std::uint8_t> block;  // kBlockPages pages read at once
  std::uint64_t block_first = std::numeric_limits<std::uint64_t>::max();
  std::uint64_t block_count = 0;
  static constexpr std::uint64_t kBlockPages = 128;

  ~Impl() {
    if (fp) std::fclose(fp);
  }

  Result<const std::uint8_t*> page(std::uint64_t p) {
    if (p >= pages) return fail(Errc::parse_error, "{}: page {} is past the end of the file ({} pages)", file.string(), p, pages);
    if (p < block_first || p >= block_first + block_count) {
      block_first = p;
      block_count = std::min(kBlockPages, pages - p);
      block.resize(block_count * kPage);
      if (fseeko(fp, static_cast<off_t>(p * kPage), SEEK_SET) != 0 || std::fread(block.data(), 1, block.size(), fp) != block.size()) {
        return fail(Errc::io_error, "{}: could not read pages {} to {}", file.string(), p, p + block_count - 1);
      }
    }
    const std::uint8_t* d = block.data() + (p - block_first) * kPage;
    if (!verified[p]) {
      const std::uint32_t stored = (std::uint32_t{d[1020]} << 24) | (std::uint32_t{d[1021]} << 16) | (std::uint32_t{d[1022]} << 8) | d[1023];
      const std::uint32_t computed = crc32c(d, kPayload);
      if (stored != computed) {
        return fail(Errc::parse_error, "{}: page {} (bytes {} to {}) fails its CRC-32C check: stored {:08x}, computed {:08x} (corrupted file)",
                    file.string(), p, p * kPage, p * kPage + kPage - 1, stored, computed);
      }
      verified[p] = true;
    }
    return d;
  }

  // n bytes from logical offset `logical`.
  Result<void> read(std::uint64_t logical, std::size_t n, std::uint8_t* dst) {
    while (n > 0) {
      const std::uint64_t p = logical / kPayload, in = logical % kPayload;
      auto d = page(p);
      if (!d) return fail(d.error());
      const std::size_t take = static_cast<std::size_t>(std::min<std::uint64_t>(n, kPayload - in));
      std::memcpy(dst, *d + in, take);
      dst += take;
      n -= take;
      logical += take;
    }
    return {};
  }
  [[nodiscard]] std::uint64_t logical_size() const { return pages * kPayload; }
};

E57Reader::E57Reader(E57Reader&&) noexcept = default;
E57Reader& E57Reader::operator=(E57Reader&&) noexcept = default;
E57Reader::~E57Reader() = default;

namespace {

double number(const pugi::xml_node& n, double fallback = 0.0) {
  if (!n) return fallback;
  const char* t = n.child_value();
  if (!t || !*t) return fallback;
  char* end = nullptr;
  const double v = std::strtod(t, &end);
  return end == t ? fallback : v;
}

// A String element's value: every character-data child, as a value may span several CDATA sections
// (a "]]>" inside the text ends one and starts the next).
std::string text(const pugi::xml_node& n) {
  std::string s;
  if (!n) return s;
  for (auto c : n.children()) {
    if (c.type() == pugi::node_pcdata || c.type() == pugi::node_cdata) s += c.value();
  }
  return s;
}

Result<std::int64_t> int_attr(const pugi::xml_node& n, const char* name, std::int64_t fallback, const std::string& where) {
  const auto a = n.attribute(name);
  if (!a) return fallback;
  errno = 0;
  char* end = nullptr;
  const long long v = std::strtoll(a.value(), &end, 10);
  if (end == a.value() || *end != 0 || errno == ERANGE) return fail(Errc::parse_error, "{}: {} {}=\"{}\" is not an integer", where, n.name(), name, a.value());
  return static_cast<std::int64_t>(v);
}

}  // namespace

Result<E57Reader> E57Reader::open(const std::filesystem::path& file) {
  E57Reader r;
  r.impl_ = std::make_unique<Impl>();
  Impl& f = *r.impl_;
  f.file = file;
  const std::string name = file.string();
  std::error_code ec;
  f.size = std::filesystem::file_size(file, ec);
  if (ec) return fail(Errc::not_found, "{}: {}", name, ec.message());
  auto bad = [&](std::string why) { return fail(Errc::parse_error, "{}: {}", name, why); };
  if (f.size < kPage) return bad(fmt::format("{} bytes is too short for an E57 file (one 1024-byte page at least)", f.size));
  f.fp = std::fopen(name.c_str(), "rb");
  if (!f.fp) return fail(Errc::io_error, "{}: cannot open: {}", name, std::strerror(errno));
  std::uint8_t raw[48];
  if (std::fread(raw, 1, 48, f.fp) != 48) return fail(Errc::io_error, "{}: cannot read the file header", name);
  if (std::memcmp(raw, "ASTM-E57", 8) != 0) return bad("not an E57 file (the signature is not 'ASTM-E57')");
  r.major_ = get<std::uint32_t>(raw + 8);
  r.minor_ = get<std::uint32_t>(raw + 12);
  const auto physical_length = get<std::uint64_t>(raw + 16);
  const auto xml_offset = get<std::uint64_t>(raw + 24);
  const auto xml_length = get<std::uint64_t>(raw + 32);
  const auto page_size = get<std::uint64_t>(raw + 40);
  if (r.major_ != 1) return bad(fmt::format("E57 version {}.{} is not supported (1.x)", r.major_, r.minor_));
  if (page_size != kPage) return bad(fmt::format("page size {} (E57 pages are 1024 bytes)", page_size));
  if (physical_length != f.size) return bad(fmt::format("the header gives a file length of {} bytes, the file has {} (truncated?)", physical_length, f.size));
  if (f.size % kPage != 0) return bad(fmt::format("{} bytes is not a whole number of 1024-byte pages (truncated?)", f.size));
  f.pages = f.size / kPage;
  f.verified.assign(f.pages, false);
  // Page 0 holds the header: its CRC is checked before anything else is believed.
  if (auto p0 = f.page(0); !p0) return fail(p0.error());
  if (xml_offset % kPage >= kPayload || xml_offset >= f.size) return bad(fmt::format("the XML section offset {} is outside the file", xml_offset));
  const std::uint64_t xml_logical = to_logical(xml_offset);
  if (xml_length == 0 || xml_length > f.logical_size() - xml_logical) {
    return bad(fmt::format("the XML section of {} bytes at offset {} passes the end of the file", xml_length, xml_offset));
  }
  std::string xml(static_cast<std::size_t>(xml_length), '\0');
  LITHOSCAN_TRY(f.read(xml_logical, xml.size(), reinterpret_cast<std::uint8_t*>(xml.data())));
  pugi::xml_document doc;
  const auto parsed = doc.load_buffer(xml.data(), xml.size());
  if (!parsed) return bad(fmt::format("the XML section does not parse: {} at byte {}", parsed.description(), parsed.offset));
  const auto root = doc.child("e57Root");
  if (!root) return bad("the XML section has no e57Root element");
  r.library_ = text(root.child("e57LibraryVersion"));
  r.coordinate_metadata_ = text(root.child("coordinateMetadata"));
  for (auto img : root.child("images2D").children("vectorChild")) {
    (void)img;
    ++r.images_;
  }
  std::size_t index = 0;
  for (auto scan_node : root.child("data3D").children("vectorChild")) {
    const std::string where = fmt::format("{}: scan {}", name, index);
    E57Scan s;
    s.guid = text(scan_node.child("guid"));
    s.name = text(scan_node.child("name"));
    s.description = text(scan_node.child("description"));
    if (auto pose = scan_node.child("pose")) {
      s.has_pose = true;
      const auto q = pose.child("rotation");
      if (q) {
        s.rotation = Eigen::Quaterniond(number(q.child("w"), 1.0), number(q.child("x")), number(q.child("y")), number(q.child("z")));
        if (!(std::abs(s.rotation.norm() - 1.0) < 1e-6)) {
          return fail(Errc::parse_error, "{}: the pose rotation quaternion has norm {} (must be 1)", where, s.rotation.norm());
        }
        s.rotation.normalize();
      }
      const auto t = pose.child("translation");
      s.translation = Eigen::Vector3d(number(t.child("x")), number(t.child("y")), number(t.child("z")));
      if (!s.translation.allFinite()) return fail(Errc::parse_error, "{}: the pose translation is not finite", where);
    }
    if (auto cl = scan_node.child("colorLimits")) {
      s.color_limits = std::pair{number(cl.child("colorRedMinimum")), number(cl.child("colorRedMaximum"), 255.0)};
    }
    if (auto il = scan_node.child("intensityLimits")) {
      s.intensity_limits = std::pair{number(il.child("intensityMinimum")), number(il.child("intensityMaximum"), 1.0)};
    }
    const auto points = scan_node.child("points");
    if (!points || std::string(points.attribute("type").value()) != "CompressedVector") {
      return fail(Errc::parse_error, "{}: no points CompressedVector", where);
    }
    auto offset = int_attr(points, "fileOffset", -1, where);
    auto count = int_attr(points, "recordCount", -1, where);
    if (!offset) return fail(offset.error());
    if (!count) return fail(count.error());
    if (*offset < 0 || *count < 0) return fail(Errc::parse_error, "{}: points lacks fileOffset or recordCount", where);
    s.section_offset = static_cast<std::uint64_t>(*offset);
    s.records = static_cast<std::uint64_t>(*count);
    for (auto fnode : points.child("prototype").children()) {
      E57Field fd;
      fd.name = fnode.name();
      fd.type = fnode.attribute("type").value();
      if (fd.type == "Float") {
        fd.single = std::string(fnode.attribute("precision").value()) == "single";
        fd.bits = fd.single ? 32 : 64;
      } else if (fd.type == "Integer" || fd.type == "ScaledInteger") {
        auto lo = int_attr(fnode, "minimum", std::numeric_limits<std::int64_t>::min(), where);
        auto hi = int_attr(fnode, "maximum", std::numeric_limits<std::int64_t>::max(), where);
        if (!lo) return fail(lo.error());
        if (!hi) return fail(hi.error());
        if (*hi < *lo) return fail(Errc::parse_error, "{}: field {} has maximum {} below minimum {}", where, fd.name, *hi, *lo);
        fd.minimum = *lo;
        fd.maximum = *hi;
        const std::uint64_t range = static_cast<std::uint64_t>(*hi) - static_cast<std::uint64_t>(*lo);
        fd.bits = range == 0 ? 0 : 64 - std::countl_zero(range);
        if (fd.type == "ScaledInteger") {
          fd.scale = fnode.attribute("scale").as_double(1.0);
          fd.offset = fnode.attribute("offset").as_double(0.0);
        }
      } else {
        return fail(Errc::parse_error, "{}: field {} of type '{}' is not supported in points (Float, Integer, ScaledInteger)", where, fd.name, fd.type);
      }
      s.fields.push_back(fd);
    }
    auto has = [&](const char* n) { return std::any_of(s.fields.begin(), s.fields.end(), [&](const E57Field& x) { return x.name == n; }); };
    if (has("cartesianX") && has("cartesianY") && has("cartesianZ")) {
      s.spherical = false;
    } else if (has("sphericalRange") && has("sphericalAzimuth") && has("sphericalElevation")) {
      s.spherical = true;
    } else {
      return fail(Errc::parse_error, "{}: the points have neither cartesianX/Y/Z nor sphericalRange/Azimuth/Elevation", where);
    }
    if (!s.color_limits) {
      for (const auto& fd : s.fields) {
        if (fd.name == "colorRed" && fd.type != "Float") s.color_limits = std::pair{double(fd.minimum), double(fd.maximum)};
      }
    }
    // The compressed vector section header: id 1, its length, where its data packets start.
    if (s.section_offset % kPage >= kPayload || s.section_offset + 32 > f.size) {
      return fail(Errc::parse_error, "{}: the points section offset {} is outside the file", where, s.section_offset);
    }
    std::uint8_t h[32];
    LITHOSCAN_TRY(f.read(to_logical(s.section_offset), 32, h));
    const std::uint64_t section_length = get<std::uint64_t>(h + 8), data_offset = get<std::uint64_t>(h + 16);
    if (h[0] != 1) {
      return fail(Errc::parse_error, "{}: invalid compressed vector header at offset {}: section id {} (1 expected)", where, s.section_offset, h[0]);
    }
    const std::uint64_t start = to_logical(s.section_offset);
    if (section_length < 32 || section_length > f.logical_size() - start) {
      return fail(Errc::parse_error, "{}: invalid compressed vector header: its length {} passes the end of the file", where, section_length);
    }
    if (s.records > 0 && (data_offset % kPage >= kPayload || to_logical(data_offset) < start + 32 || to_logical(data_offset) >= start + section_length)) {
      return fail(Errc::parse_error, "{}: invalid compressed vector header: data offset {} is outside its section", where, data_offset);
    }
    // The packed values must fit in the section: bounds the record count by the file size.
    long double bits = 0;
    for (const auto& fd : s.fields) bits += fd.bits;
    if (s.records > 0 && bits == 0) return fail(Errc::parse_error, "{}: {} records whose fields hold no bits", where, s.records);
    if (static_cast<long double>(s.records) * bits / 8 > static_cast<long double>(section_length)) {
      return fail(Errc::parse_error, "{}: {} records of {} bits do not fit in the {}-byte points section (a wrong recordCount, or truncated)", where,
                  s.records, static_cast<double>(bits), section_length);
    }
    r.scans_.push_back(std::move(s));
    ++index;
  }
  return r;
}

namespace {

std::uint64_t get_bits(const std::uint8_t* p, std::uint64_t bit, int w) {
  std::uint64_t v = 0;
  int got = 0;
  const std::uint8_t* q = p + bit / 8;
  int sh = static_cast<int>(bit % 8);
  while (got < w) {
    const std::uint64_t b = static_cast<std::uint64_t>(*q++) >> sh;
    v |= b << got;
    got += 8 - sh;
    sh = 0;
  }
  return w >= 64 ? v : v & ((std::uint64_t{1} << w) - 1);
}

}  // namespace

static bool at0_empty(const PointCloud& c) { return c.points.empty(); }

Result<std::uint64_t> E57Reader::read_scan(std::size_t index, PointCloud& cloud) {
  if (index >= scans_.size()) return fail(Errc::invalid_argument, "{}: there is no scan {} ({} scans)", impl_->file.string(), index, scans_.size());
  const E57Scan& s = scans_[index];
  Impl& f = *impl_;
  const std::string where = fmt::format("{}: scan {}", f.file.string(), index);
  if (s.records == 0) return std::uint64_t{0};
  std::uint8_t h[32];
  LITHOSCAN_TRY(f.read(to_logical(s.section_offset), 32, h));
  const std::uint64_t section_end = to_logical(s.section_offset) + get<std::uint64_t>(h + 8);
  std::uint64_t pos = to_logical(get<std::uint64_t>(h + 16));
  const std::size_t nf = s.fields.size();
  struct Stream {
    std::vector<std::uint8_t> bytes;
    std::uint64_t bit = 0;  // consumed bits from bytes[0]
  };
  std::vector<Stream> streams(nf);
  std::vector<std::uint8_t> packet;
  auto next_packet = [&]() -> Result<void> {
    for (;;) {
      if (pos + 4 > section_end) return fail(Errc::parse_error, "{}: the points section ends before its {} records (truncated)", where, s.records);
      std::uint8_t ph[4];
      LITHOSCAN_TRY(f.read(pos, 4, ph));
      const std::size_t len = std::size_t{get<std::uint16_t>(ph + 2)} + 1;
      if (pos + len > section_end) return fail(Errc::parse_error, "{}: a data packet of {} bytes at {} passes the end of its section", where, len, pos);
      if (ph[0] == 1) {
        packet.resize(len);
        LITHOSCAN_TRY(f.read(pos, len, packet.data()));
        pos += len;
        if (len < 6) return fail(Errc::parse_error, "{}: a data packet of {} bytes is too short", where, len);
        const std::size_t count = get<std::uint16_t>(packet.data() + 4);
        if (count != nf) return fail(Errc::parse_error, "{}: a data packet holds {} byte streams for {} fields", where, count, nf);
        std::size_t at = 6 + 2 * count;
        if (at > len) return fail(Errc::parse_error, "{}: a data packet's stream table passes its end", where);
        for (std::size_t i = 0; i < count; ++i) {
          const std::size_t bl = get<std::uint16_t>(packet.data() + 6 + 2 * i);
          if (at + bl > len) return fail(Errc::parse_error, "{}: byte stream {} of a data packet passes its end", where, i);
          streams[i].bytes.insert(streams[i].bytes.end(), packet.begin() + static_cast<std::ptrdiff_t>(at), packet.begin() + static_cast<std::ptrdiff_t>(at + bl));
          at += bl;
        }
        return {};
      }
      if (ph[0] != 0 && ph[0] != 2) return fail(Errc::parse_error, "{}: unknown packet type {} at logical offset {}", where, ph[0], pos);
      pos += len;  // index and empty packets
    }
  };
  // Field roles.
  int xi = -1, yi = -1, zi = -1, inv = -1, ii = -1, ri = -1, gi = -1, bi = -1, ci = -1, iinv = -1, nx = -1, ny = -1, nz = -1;
  for (std::size_t i = 0; i < nf; ++i) {
    const auto& n = s.fields[i].name;
    const int k = static_cast<int>(i);
    if (n == (s.spherical ? "sphericalRange" : "cartesianX")) xi = k;
    else if (n == (s.spherical ? "sphericalAzimuth" : "cartesianY")) yi = k;
    else if (n == (s.spherical ? "sphericalElevation" : "cartesianZ")) zi = k;
    else if (n == (s.spherical ? "sphericalInvalidState" : "cartesianInvalidState")) inv = k;
    else if (n == "intensity") ii = k;
    else if (n == "colorRed") ri = k;
    else if (n == "colorGreen") gi = k;
    else if (n == "colorBlue") bi = k;
    else if (n == "isColorInvalid") ci = k;
    else if (n == "isIntensityInvalid") iinv = k;
    else if (n == "nor:normalX") nx = k;
    else if (n == "nor:normalY") ny = k;
    else if (n == "nor:normalZ") nz = k;
  }
  const bool has_normals = nx >= 0 && ny >= 0 && nz >= 0;
  const bool keep_normals = has_normals && (at0_empty(cloud) || cloud.has_normals());
  if (!keep_normals) cloud.normals.clear();
  const bool colour = ri >= 0 && gi >= 0 && bi >= 0;
  const std::size_t at = cloud.points.size();
  const bool first = at == 0;
  // A cloud gets colour / intensity only when every scan appended to it has them.
  const bool keep_colour = colour && (first || cloud.has_colors());
  const bool keep_intensity = ii >= 0 && (first || cloud.has_intensity());
  if (!keep_colour) cloud.colors.clear();
  if (!keep_intensity) cloud.intensity.clear();
  std::vector<std::vector<float>*> scalar(nf, nullptr);
  for (std::size_t i = 0; i < nf; ++i) {
    const int k = static_cast<int>(i);
    if (k == xi || k == yi || k == zi || k == inv || k == ii || k == ri || k == gi || k == bi) continue;
    if (has_normals && (k == nx || k == ny || k == nz)) continue;
    // Our own extension's scalars get their names back; other extensions keep their prefix.
    const std::string& fname = s.fields[i].name;
    auto& v = cloud.scalars[fname.starts_with("lithoscan:") ? fname.substr(10) : fname];
    if (v.size() != at) continue;  // not in every earlier scan: dropped
    scalar[i] = &v;
  }
  for (auto it = cloud.scalars.begin(); it != cloud.scalars.end();) {
    const bool ours = std::any_of(scalar.begin(), scalar.end(), [&](auto* p) { return p == &it->second; });
    it = ours ? std::next(it) : cloud.scalars.erase(it);
  }
  const double clo = s.color_limits ? s.color_limits->first : 0.0, chi = s.color_limits ? s.color_limits->second : 255.0;
  const double cscale = chi > clo ? 255.0 / (chi - clo) : 1.0;
  std::uint64_t dropped = 0;
  std::vector<double> values(nf);
  constexpr std::uint64_t kBatch = 1 << 14;
  for (std::uint64_t done = 0; done < s.records;) {
    const std::uint64_t batch = std::min(kBatch, s.records - done);
    for (std::size_t i = 0; i < nf; ++i) {
      const std::uint64_t need = streams[i].bit + batch * static_cast<std::uint64_t>(s.fields[i].bits);
      while (streams[i].bytes.size() * 8 < need) LITHOSCAN_TRY(next_packet());
    }
    for (std::uint64_t k = 0; k < batch; ++k) {
      for (std::size_t i = 0; i < nf; ++i) {
        const E57Field& fd = s.fields[i];
        Stream& st = streams[i];
        if (fd.type == "Float") {
          const std::uint8_t* p = st.bytes.data() + st.bit / 8;
          values[i] = fd.single ? static_cast<double>(get<float>(p)) : get<double>(p);
        } else {
          const std::uint64_t raw = fd.bits == 0 ? 0 : get_bits(st.bytes.data(), st.bit, fd.bits);
          const auto v = static_cast<std::int64_t>(static_cast<std::uint64_t>(fd.minimum) + raw);
          values[i] = fd.type == "ScaledInteger" ? static_cast<double>(v) * fd.scale + fd.offset : static_cast<double>(v);
        }
        st.bit += static_cast<std::uint64_t>(fd.bits);
      }
      Eigen::Vector3d p(values[static_cast<std::size_t>(xi)], values[static_cast<std::size_t>(yi)], values[static_cast<std::size_t>(zi)]);
      if (s.spherical) {
        const double rr = p[0], az = p[1], el = p[2];
        p = Eigen::Vector3d(rr * std::cos(el) * std::cos(az), rr * std::cos(el) * std::sin(az), rr * std::sin(el));
      }
      if ((inv >= 0 && values[static_cast<std::size_t>(inv)] >= 2) || !p.allFinite()) {
        ++dropped;
        continue;
      }
      if (s.has_pose) p = s.rotation * p + s.translation;
      cloud.points.push_back(p);
      if (keep_normals) {
        cloud.normals.emplace_back(static_cast<float>(values[static_cast<std::size_t>(nx)]), static_cast<float>(values[static_cast<std::size_t>(ny)]),
                                   static_cast<float>(values[static_cast<std::size_t>(nz)]));
      }
      if (keep_intensity) cloud.intensity.push_back(static_cast<float>(values[static_cast<std::size_t>(ii)]));
      if (keep_colour) {
        auto c8 = [&](int i) {
          return static_cast<std::uint8_t>(std::clamp(std::lround((values[static_cast<std::size_t>(i)] - clo) * cscale), 0L, 255L));
        };
        cloud.colors.push_back(Rgb{c8(ri), c8(gi), c8(bi)});
      }
      for (std::size_t i = 0; i < nf; ++i) {
        if (scalar[i]) scalar[i]->push_back(static_cast<float>(values[i]));
      }
    }
    (void)ci, (void)iinv;
    // Drop the consumed whole bytes of each stream.
    for (auto& st : streams) {
      const std::size_t whole = static_cast<std::size_t>(st.bit / 8);
      st.bytes.erase(st.bytes.begin(), st.bytes.begin() + static_cast<std::ptrdiff_t>(whole));
      st.bit -= whole * 8;
    }
    done += batch;
  }
  return dropped;
}

Result<void> E57Reader::verify_all_pages() {
  for (std::uint64_t p = 0; p < impl_->pages; ++p) {
    if (impl_->verified[p]) continue;
    auto d = impl_->page(p);
    if (!d) return fail(d.error());
  }
  return {};
}

Result<LoadedCloud> read_e57(const std::filesystem::path& file, std::optional<std::size_t> scan) {
  auto reader = E57Reader::open(file);
  if (!reader) return fail(reader.error());
  LoadedCloud out;
  out.format = fmt::format("e57/{}.{}", reader->version_major(), reader->version_minor());
  const auto& scans = reader->scans();
  if (scans.empty()) return fail(Errc::parse_error, "{}: the E57 file holds no scans (no data3D entries)", file.string());
  if (scan && *scan >= scans.size()) return fail(Errc::invalid_argument, "{}: --scan {} does not exist (scans 0 to {})", file.string(), *scan, scans.size() - 1);
  std::uint64_t records = 0;
  for (std::size_t i = 0; i < scans.size(); ++i) {
    if (scan && i != *scan) continue;
    records += scans[i].records;
  }
  if (records == 0) return fail(Errc::parse_error, "{}: the E57 file holds no points ({} scans of 0 records)", file.string(), scan ? 1 : scans.size());
  // The counts were checked against their sections in open(); a record of a few bits could still claim
  // 8 points a byte, so the reservation stops at a point a byte (the vectors grow beyond it if need be).
  std::error_code ec;
  const auto size = std::filesystem::file_size(file, ec);
  out.cloud.points.reserve(static_cast<std::size_t>(std::min<std::uint64_t>(records, ec ? 0 : size)));
  for (std::size_t i = 0; i < scans.size(); ++i) {
    if (scan && i != *scan) continue;
    auto dropped = reader->read_scan(i, out.cloud);
    if (!dropped) return fail(dropped.error());
    out.dropped_non_finite += *dropped;
    out.comments.push_back(fmt::format("scan {}: {} '{}', {} records{}", i, scans[i].guid, scans[i].name, scans[i].records,
                                       scans[i].has_pose ? ", pose applied" : ""));
  }
  LITHOSCAN_TRY(reader->verify_all_pages());
  out.points_in_file = records;
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Writer: streamed page by page (a scan's packets are encoded 64 KiB at a time); every offset is
// computed before the first byte is written, so nothing needs patching afterwards.

namespace {

// The fields a cloud is written with and the sizes that follow from them.
struct ScanFields {
  bool colour = false, intensity = false, normals = false;
  std::vector<std::pair<std::string, const std::vector<float>*>> extra;  // lithoscan:NAME
  std::vector<int> bytes;                                                // a value, per field
  std::size_t record_bytes = 0, per_packet = 0;
  std::uint64_t section_length = 0;                                      // logical, header included
};

ScanFields scan_fields(const PointCloud& cloud) {
  ScanFields f;
  const std::size_t n = cloud.size();
  f.colour = cloud.has_colors();
  f.intensity = cloud.has_intensity();
  f.normals = cloud.has_normals();
  // x y z double; intensity float; r g b 8-bit integers; normals as the E57 surface-normals extension
  // (nor:normalX ...); other scalars as single Floats in a lithoscan extension, names reduced to XML
  // name characters.
  f.bytes = {8, 8, 8};
  if (f.intensity) f.bytes.push_back(4);
  if (f.colour) f.bytes.insert(f.bytes.end(), {1, 1, 1});
  if (f.normals) f.bytes.insert(f.bytes.end(), {4, 4, 4});
  for (const auto& [sname, values] : cloud.scalars) {
    if (values.size() != n) continue;
    std::string x = sname;
    for (auto& ch : x) {
      if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-' || ch == '.')) ch = '_';
    }
    if (x.empty() || std::isdigit(static_cast<unsigned char>(x[0])) || x[0] == '-' || x[0] == '.') x = "_" + x;
    f.extra.emplace_back("lithoscan:" + x, &values);
    f.bytes.push_back(4);
  }
  for (int b : f.bytes) f.record_bytes += static_cast<std::size_t>(b);
  const std::size_t nf = f.bytes.size();
  f.per_packet = (65536 - 6 - 2 * nf - 8) / f.record_bytes;
  f.section_length = 32;
  for (std::size_t b = 0; b < n; b += f.per_packet) {
    const std::size_t m = std::min(n, b + f.per_packet) - b;
    f.section_length += (6 + 2 * nf + m * f.record_bytes + 3) / 4 * 4;
  }
  return f;
}

// The scan's <vectorChild> element.
std::string scan_xml(const PointCloud& cloud, const E57WriteOptions& options, const ScanFields& f, std::size_t index, std::uint64_t section_start) {
  const std::size_t n = cloud.size();
  // cartesianBounds are in the scan's own frame (before the pose), as E57 defines them.
  Eigen::Vector3d lo = cloud.points[0], hi = cloud.points[0];
  for (const auto& p : cloud.points) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
  const Eigen::Quaterniond q = options.rotation.normalized();
  const Eigen::Vector3d& t = options.translation;
  std::string scan_name = options.name;
  for (std::size_t at; (at = scan_name.find("]]>")) != std::string::npos;) scan_name.replace(at, 3, "]] >");  // keeps the CDATA closed
  std::string xml = fmt::format(
      "    <vectorChild type=\"Structure\">\n"
      "      <guid type=\"String\"><![CDATA[lithoscan-scan-{}-{:016x}]]></guid>\n      <name type=\"String\"><![CDATA[{}]]></name>\n"
      "      <cartesianBounds type=\"Structure\"><xMinimum type=\"Float\">{:.17g}</xMinimum><xMaximum type=\"Float\">{:.17g}</xMaximum>"
      "<yMinimum type=\"Float\">{:.17g}</yMinimum><yMaximum type=\"Float\">{:.17g}</yMaximum><zMinimum type=\"Float\">{:.17g}</zMinimum>"
      "<zMaximum type=\"Float\">{:.17g}</zMaximum></cartesianBounds>\n"
      "      <pose type=\"Structure\"><rotation type=\"Structure\"><w type=\"Float\">{:.17g}</w><x type=\"Float\">{:.17g}</x><y type=\"Float\">{:.17g}</y>"
      "<z type=\"Float\">{:.17g}</z></rotation><translation type=\"Structure\"><x type=\"Float\">{:.17g}</x><y type=\"Float\">{:.17g}</y><z type=\"Float\">{:.17g}</z>"
      "</translation></pose>\n",
      index, n * 31 + 7, scan_name, lo.x(), hi.x(), lo.y(), hi.y(), lo.z(), hi.z(), q.w(), q.x(), q.y(), q.z(), t.x(), t.y(), t.z());
  if (f.colour) {
    xml += "      <colorLimits type=\"Structure\"><colorRedMinimum type=\"Integer\">0</colorRedMinimum><colorRedMaximum type=\"Integer\">255</colorRedMaximum>"
           "<colorGreenMinimum type=\"Integer\">0</colorGreenMinimum><colorGreenMaximum type=\"Integer\">255</colorGreenMaximum>"
           "<colorBlueMinimum type=\"Integer\">0</colorBlueMinimum><colorBlueMaximum type=\"Integer\">255</colorBlueMaximum></colorLimits>\n";
  }
  xml += fmt::format("      <points type=\"CompressedVector\" fileOffset=\"{}\" recordCount=\"{}\">\n        <prototype type=\"Structure\">\n",
                     to_physical(section_start), n);
  xml += options.spherical ? "          <sphericalRange type=\"Float\"/>\n          <sphericalAzimuth type=\"Float\"/>\n          <sphericalElevation type=\"Float\"/>\n"
                           : "          <cartesianX type=\"Float\"/>\n          <cartesianY type=\"Float\"/>\n          <cartesianZ type=\"Float\"/>\n";
  if (f.intensity) xml += "          <intensity type=\"Float\" precision=\"single\"/>\n";
  if (f.colour) {
    xml += "          <colorRed type=\"Integer\" minimum=\"0\" maximum=\"255\"/>\n          <colorGreen type=\"Integer\" minimum=\"0\" maximum=\"255\"/>\n"
           "          <colorBlue type=\"Integer\" minimum=\"0\" maximum=\"255\"/>\n";
  }
  if (f.normals) {
    xml += "          <nor:normalX type=\"Float\" precision=\"single\"/>\n          <nor:normalY type=\"Float\" precision=\"single\"/>\n"
           "          <nor:normalZ type=\"Float\" precision=\"single\"/>\n";
  }
  for (const auto& [xname, values] : f.extra) xml += fmt::format("          <{} type=\"Float\" precision=\"single\"/>\n", xname);
  xml += "        </prototype>\n        <codecs type=\"Vector\" allowHeterogeneousChildren=\"1\"/>\n      </points>\n    </vectorChild>\n";
  return xml;
}

// Logical bytes in, 1024-byte pages with their CRC-32C out, a megabyte at a time.
class PageSink {
 public:
  explicit PageSink(AtomicFile& out) : out_(out) { page_.reserve(kPayload); }
  [[nodiscard]] std::uint64_t position() const noexcept { return written_; }
  Result<void> write(const void* data, std::size_t n) {
    const auto* p = static_cast<const char*>(data);
    while (n > 0) {
      const std::size_t take = std::min<std::size_t>(n, kPayload - page_.size());
      page_.append(p, take);
      p += take;
      n -= take;
      written_ += take;
      if (page_.size() == kPayload) LITHOSCAN_TRY(flush_page());
    }
    return {};
  }
  // Pads the last page with spaces (XML whitespace) and writes everything out.
  Result<void> finish() {
    if (!page_.empty()) {
      page_.append(kPayload - page_.size(), ' ');
      LITHOSCAN_TRY(flush_page());
    }
    if (!physical_.empty()) LITHOSCAN_TRY(out_.write(physical_));
    physical_.clear();
    return {};
  }

 private:
  Result<void> flush_page() {
    const std::uint32_t c = crc32c(reinterpret_cast<const std::uint8_t*>(page_.data()), kPayload);
    physical_ += page_;
    const char be[4] = {static_cast<char>(c >> 24), static_cast<char>(c >> 16), static_cast<char>(c >> 8), static_cast<char>(c)};
    physical_.append(be, 4);
    page_.clear();
    if (physical_.size() >= (1U << 20)) {
      LITHOSCAN_TRY(out_.write(physical_));
      physical_.clear();
    }
    return {};
  }
  AtomicFile& out_;
  std::string page_, physical_;
  std::uint64_t written_ = 0;
};

Result<void> write_scan(PageSink& sink, const PointCloud& cloud, const E57WriteOptions& options, const ScanFields& f, std::uint64_t section_start) {
  const std::size_t n = cloud.size(), nf = f.bytes.size();
  std::uint8_t header[32] = {};
  header[0] = 1;
  std::memcpy(header + 8, &f.section_length, 8);
  const std::uint64_t data_physical = to_physical(section_start + 32);
  std::memcpy(header + 16, &data_physical, 8);
  LITHOSCAN_TRY(sink.write(header, 32));
  std::string packet;
  auto put = [&](auto v) { packet.append(reinterpret_cast<const char*>(&v), sizeof v); };
  for (std::size_t b = 0; b < n; b += f.per_packet) {
    const std::size_t e = std::min(n, b + f.per_packet), m = e - b;
    const std::size_t len = 6 + 2 * nf + m * f.record_bytes, padded = (len + 3) / 4 * 4;
    packet.clear();
    packet.push_back(1);
    packet.push_back(0);
    put(static_cast<std::uint16_t>(padded - 1));
    put(static_cast<std::uint16_t>(nf));
    for (int bpf : f.bytes) put(static_cast<std::uint16_t>(m * static_cast<std::size_t>(bpf)));
    for (int a = 0; a < 3; ++a) {
      for (std::size_t k = b; k < e; ++k) {
        const Eigen::Vector3d& p = cloud.points[k];
        if (!options.spherical) {
          put(p[a]);
        } else {
          const double range = p.norm();
          put(a == 0 ? range : a == 1 ? std::atan2(p.y(), p.x()) : (range > 0 ? std::asin(std::clamp(p.z() / range, -1.0, 1.0)) : 0.0));
        }
      }
    }
    if (f.intensity) {
      for (std::size_t k = b; k < e; ++k) put(cloud.intensity[k]);
    }
    if (f.colour) {
      for (std::size_t c = 0; c < 3; ++c) {
        for (std::size_t k = b; k < e; ++k) packet.push_back(static_cast<char>(cloud.colors[k][c]));
      }
    }
    if (f.normals) {
      for (int a = 0; a < 3; ++a) {
        for (std::size_t k = b; k < e; ++k) put(cloud.normals[k][a]);
      }
    }
    for (const auto& [xname, values] : f.extra) {
      for (std::size_t k = b; k < e; ++k) put((*values)[k]);
    }
    packet.append(padded - len, '\0');
    LITHOSCAN_TRY(sink.write(packet.data(), packet.size()));
  }
  return {};
}

}  // namespace

// Text for a CDATA section: "]]>" cannot appear inside one, so it is split over two sections.
static std::string e57_cdata_escape(const std::string& in) {
  std::string out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (in.compare(i, 3, "]]>") == 0) {
      out += "]]]]><![CDATA[>";
      i += 2;
    } else {
      out += in[i];
    }
  }
  return out;
}

Result<void> write_e57(const std::filesystem::path& file, std::span<const E57ScanToWrite> scans) {
  if (scans.empty()) return fail(Errc::invalid_argument, "{}: an E57 file needs at least one scan", file.string());
  std::size_t total = 0;
  for (std::size_t i = 0; i < scans.size(); ++i) {
    if (!scans[i].cloud || scans[i].cloud->empty()) return fail(Errc::invalid_argument, "{}: scan {} has no points", file.string(), i);
    total += scans[i].cloud->size();
  }
  // Plan: where every section goes, then the XML that names those places.
  std::vector<ScanFields> fields;
  std::vector<std::uint64_t> starts;
  std::uint64_t cursor = 48;
  for (const auto& sc : scans) {
    fields.push_back(scan_fields(*sc.cloud));
    starts.push_back(cursor);
    cursor += fields.back().section_length;
  }
  std::string xml = fmt::format(
      "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      "<e57Root type=\"Structure\" xmlns=\"http://www.astm.org/COMMIT/E57/2010-e57-v1.0\""
      " xmlns:nor=\"http://www.libe57.org/E57_NOR_surface_normals.txt\" xmlns:lithoscan=\"https://lithoscan.org/e57/scalars/1.0\">\n"
      "  <formatName type=\"String\"><![CDATA[ASTM E57 3D Imaging Data File]]></formatName>\n"
      "  <guid type=\"String\"><![CDATA[lithoscan-{:016x}]]></guid>\n"
      "  <versionMajor type=\"Integer\">1</versionMajor>\n  <versionMinor type=\"Integer\">0</versionMinor>\n"
      "  <e57LibraryVersion type=\"String\"><![CDATA[lithoscan]]></e57LibraryVersion>\n"
      "  <coordinateMetadata type=\"String\"><![CDATA[{}]]></coordinateMetadata>\n"
      "  <data3D type=\"Vector\" allowHeterogeneousChildren=\"1\">\n",
      total, e57_cdata_escape(scans.empty() ? std::string() : scans[0].options.coordinate_metadata));
  for (std::size_t i = 0; i < scans.size(); ++i) xml += scan_xml(*scans[i].cloud, scans[i].options, fields[i], i, starts[i]);
  xml += "  </data3D>\n  <images2D type=\"Vector\" allowHeterogeneousChildren=\"1\"/>\n</e57Root>\n";
  const std::uint64_t xml_start = cursor;
  const std::uint64_t logical_total = (xml_start + xml.size() + kPayload - 1) / kPayload * kPayload;
  std::uint8_t header[48] = {};
  std::memcpy(header, "ASTM-E57", 8);
  const std::uint32_t major = 1, minor = 0;
  const std::uint64_t physical_length = logical_total / kPayload * kPage, xml_physical = to_physical(xml_start), xml_length = xml.size(), page = kPage;
  std::memcpy(header + 8, &major, 4);
  std::memcpy(header + 12, &minor, 4);
  std::memcpy(header + 16, &physical_length, 8);
  std::memcpy(header + 24, &xml_physical, 8);
  std::memcpy(header + 32, &xml_length, 8);
  std::memcpy(header + 40, &page, 8);
  auto out = AtomicFile::create(file);
  if (!out) return fail(out.error());
  PageSink sink(*out);
  LITHOSCAN_TRY(sink.write(header, 48));
  for (std::size_t i = 0; i < scans.size(); ++i) {
    if (sink.position() != starts[i]) return fail(Errc::internal, "{}: E57 writer: scan {} at {}, planned at {}", file.string(), i, sink.position(), starts[i]);
    LITHOSCAN_TRY(write_scan(sink, *scans[i].cloud, scans[i].options, fields[i], starts[i]));
  }
  if (sink.position() != xml_start) return fail(Errc::internal, "{}: E57 writer: XML at {}, planned at {}", file.string(), sink.position(), xml_start);
  LITHOSCAN_TRY(sink.write(xml.data(), xml.size()));
  LITHOSCAN_TRY(sink.finish());
  return out->commit();
}

Result<void> write_e57(const std::filesystem::path& file, const PointCloud& cloud, const E57WriteOptions& options) {
  const E57ScanToWrite one{&cloud, options};
  return write_e57(file, std::span<const E57ScanToWrite>(&one, 1));
}

}  // namespace lithoscan::formats
