// SPDX-License-Identifier: GPL-3.0-or-later
// CloudStream (tiler.hpp): the tiler's inputs, one chunk in memory at a time. LAS/LAZ through
// formats::LasReader, E57 a scan at a time through formats::E57Reader, binary PLY vertices read here in
// chunks (the header as the PLY description defines it: "element vertex N", scalar "property TYPE
// NAME"), everything else (ASCII PLY, PCD, text) through formats::read_point_cloud, a file at a time.
#include <algorithm>
#include <bit>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <optional>
#include <sstream>

#include <fmt/format.h>

#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"
#include "lithoscan/processing/tunnel/tiler.hpp"

namespace lithoscan::processing::tunnel {

namespace tiler_input {

// A binary PLY file's vertex element, read a chunk of rows at a time.
struct PlyVertexStream {
  std::FILE* fp = nullptr;
  std::uint64_t count = 0, read = 0;
  std::size_t row = 0;                      // bytes a row
  int off[4] = {-1, -1, -1, -1};            // x y z intensity: byte offset in the row
  char type[4] = {0, 0, 0, 0};              // 'f' float, 'd' double, or an integer code below
  int size[4] = {0, 0, 0, 0};
  bool swap = false;
  std::vector<unsigned char> buffer;
  ~PlyVertexStream() {
    if (fp) std::fclose(fp);
  }
};

// Type codes: 'b' int8, 'B' uint8, 'h' int16, 'H' uint16, 'i' int32, 'I' uint32, 'f' float32, 'd' float64.
bool ply_type(const std::string& t, char& code, int& bytes) {
  static const std::pair<const char*, std::pair<char, int>> kTypes[] = {
      {"char", {'b', 1}},   {"int8", {'b', 1}},    {"uchar", {'B', 1}}, {"uint8", {'B', 1}},    {"short", {'h', 2}},
      {"int16", {'h', 2}},  {"ushort", {'H', 2}},  {"uint16", {'H', 2}}, {"int", {'i', 4}},     {"int32", {'i', 4}},
      {"uint", {'I', 4}},   {"uint32", {'I', 4}},  {"float", {'f', 4}}, {"float32", {'f', 4}}, {"double", {'d', 8}},
      {"float64", {'d', 8}}};
  for (const auto& [name, v] : kTypes) {
    if (t == name) {
      code = v.first;
      bytes = v.second;
      return true;
    }
  }
  return false;
}

double ply_value(const unsigned char* p, char code, int bytes, bool swap) {
  unsigned char b[8];
  std::memcpy(b, p, static_cast<std::size_t>(bytes));
  if (swap) std::reverse(b, b + bytes);
  switch (code) {
    case 'b': { std::int8_t v; std::memcpy(&v, b, 1); return v; }
    case 'B': return b[0];
    case 'h': { std::int16_t v; std::memcpy(&v, b, 2); return v; }
    case 'H': { std::uint16_t v; std::memcpy(&v, b, 2); return v; }
    case 'i': { std::int32_t v; std::memcpy(&v, b, 4); return v; }
    case 'I': { std::uint32_t v; std::memcpy(&v, b, 4); return v; }
    case 'f': { float v; std::memcpy(&v, b, 4); return static_cast<double>(v); }
    default: { double v; std::memcpy(&v, b, 8); return v; }
  }
}

// Opens `file` as a binary PLY whose first element is the vertices with scalar properties only.
// Returns null (not an error) when the file is another kind of PLY: the caller reads it whole.
Result<std::unique_ptr<PlyVertexStream>> open_binary_ply(const std::filesystem::path& file) {
  auto s = std::make_unique<PlyVertexStream>();
  s->fp = std::fopen(file.c_str(), "rb");
  if (!s->fp) return fail(Errc::io_error, "{}: cannot open: {}", file.string(), std::strerror(errno));
  std::string header;
  char line[4096];
  bool binary = false, vertex_first = false, in_vertex = false, seen_element = false;
  while (std::fgets(line, sizeof line, s->fp)) {
    std::string l(line);
    while (!l.empty() && (l.back() == '\n' || l.back() == '\r')) l.pop_back();
    if (header.empty() && l != "ply") return std::unique_ptr<PlyVertexStream>{};
    header += l + "\n";
    std::istringstream in(l);
    std::string word;
    in >> word;
    if (word == "format") {
      std::string f;
      in >> f;
      binary = f == "binary_little_endian" || f == "binary_big_endian";
      s->swap = (f == "binary_big_endian") == (std::endian::native == std::endian::little);
    } else if (word == "element") {
      std::string name;
      std::uint64_t n = 0;
      in >> name >> n;
      if (!seen_element) {
        vertex_first = name == "vertex";
        s->count = n;
      }
      in_vertex = !seen_element && vertex_first;
      seen_element = true;
    } else if (word == "property" && in_vertex) {
      std::string t, name;
      in >> t >> name;
      char code = 0;
      int bytes = 0;
      if (t == "list" || !ply_type(t, code, bytes)) return std::unique_ptr<PlyVertexStream>{};
      int k = -1;
      if (name == "x") k = 0;
      if (name == "y") k = 1;
      if (name == "z") k = 2;
      if (name == "intensity" || name == "scalar_intensity" || name == "reflectance" || name == "scalar_Intensity") k = 3;
      if (k >= 0) {
        s->off[k] = static_cast<int>(s->row);
        s->type[k] = code;
        s->size[k] = bytes;
      }
      s->row += static_cast<std::size_t>(bytes);
    } else if (word == "end_header") {
      break;
    }
    if (header.size() > (1 << 20)) return std::unique_ptr<PlyVertexStream>{};
  }
  if (!binary || !vertex_first || s->off[0] < 0 || s->off[1] < 0 || s->off[2] < 0 || s->row == 0) return std::unique_ptr<PlyVertexStream>{};
  const long body = std::ftell(s->fp);
  std::error_code ec;
  const auto size = std::filesystem::file_size(file, ec);
  if (!ec && static_cast<std::uint64_t>(body) + s->count * s->row > size) {
    return fail(Errc::parse_error, "{}: the header declares {} vertices of {} bytes, the file is {} bytes (truncated?)", file.string(), s->count,
                s->row, size);
  }
  return s;
}

}  // namespace tiler_input

struct CloudStream::Impl {
  std::vector<std::filesystem::path> files;
  std::size_t chunk = 0, next_file = 0;
  std::uint64_t in_files = 0, dropped = 0;
  std::vector<std::string> formats;
  // The open file: one of these.
  std::optional<formats::LasReader> las;
  formats::LasPoints las_points;
  std::optional<formats::E57Reader> e57;
  std::size_t e57_scan = 0;
  std::unique_ptr<tiler_input::PlyVertexStream> ply;
  PointCloud whole;  // a file read at once (or an E57 scan), handed out from `whole_pos`
  std::size_t whole_pos = 0;
  bool whole_open = false;

  void close() {
    las.reset();
    e57.reset();
    ply.reset();
    whole = PointCloud{};
    whole_pos = 0;
    whole_open = false;
  }

  Result<void> open_next() {
    close();
    const auto& f = files[next_file++];
    std::string ext = f.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    if (ext == ".las" || ext == ".laz") {
      auto r = formats::LasReader::open(f);
      if (!r) return fail(r.error());
      const auto& h = r->header();
      formats.push_back(fmt::format("{}/{}.{}/{}", h.compressed ? "laz" : "las", h.version_major, h.version_minor, h.point_format));
      las.emplace(std::move(*r));
      return {};
    }
    if (ext == ".e57") {
      auto r = formats::E57Reader::open(f);
      if (!r) return fail(r.error());
      formats.push_back(fmt::format("e57/{}.{}", r->version_major(), r->version_minor()));
      e57.emplace(std::move(*r));
      e57_scan = 0;
      return {};
    }
    if (ext == ".ply") {
      auto r = tiler_input::open_binary_ply(f);
      if (!r) return fail(r.error());
      if (*r) {
        formats.push_back((*r)->swap == (std::endian::native == std::endian::little) ? "ply/binary_big_endian" : "ply/binary_little_endian");
        ply = std::move(*r);
        return {};
      }
    }
    auto loaded = formats::read_point_cloud(f);
    if (!loaded) return fail(loaded.error());
    formats.push_back(loaded->format);
    in_files += loaded->points_in_file;
    dropped += loaded->dropped_non_finite;
    whole = std::move(loaded->cloud);
    whole_open = true;
    return {};
  }

  // Moves up to `chunk` points of `whole` into `out`.
  void hand_out(PointCloud& out) {
    const std::size_t e = std::min(whole.size(), whole_pos + chunk);
    out.points.assign(whole.points.begin() + static_cast<std::ptrdiff_t>(whole_pos), whole.points.begin() + static_cast<std::ptrdiff_t>(e));
    if (whole.has_intensity()) {
      out.intensity.assign(whole.intensity.begin() + static_cast<std::ptrdiff_t>(whole_pos),
                           whole.intensity.begin() + static_cast<std::ptrdiff_t>(e));
    }
    whole_pos = e;
  }

  // One chunk of the open file into `out`; false when the file is exhausted.
  Result<bool> read_open(PointCloud& out) {
    if (las) {
      auto n = las->read(las_points, chunk);
      if (!n) return fail(n.error());
      if (*n == 0) return false;
      PointCloud c;
      formats::append_to_cloud(las_points, las->header(), las->extra_bytes(), c);
      in_files += *n;
      out.points = std::move(c.points);
      out.intensity = std::move(c.intensity);
      return true;
    }
    if (e57) {
      while (whole_pos >= whole.size()) {
        if (e57_scan >= e57->scans().size()) return false;
        whole = PointCloud{};
        whole_pos = 0;
        const auto records = e57->scans()[e57_scan].records;
        auto d = e57->read_scan(e57_scan++, whole);
        if (!d) return fail(d.error());
        in_files += records;
        dropped += *d;
      }
      hand_out(out);
      return true;
    }
    if (ply) {
      auto& s = *ply;
      if (s.read >= s.count) return false;
      const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(chunk, s.count - s.read));
      s.buffer.resize(n * s.row);
      if (std::fread(s.buffer.data(), s.row, n, s.fp) != n) {
        return fail(Errc::parse_error, "{}: unexpected end of binary data after {} of {} vertices (file truncated?)", files[next_file - 1].string(),
                    s.read, s.count);
      }
      s.read += n;
      in_files += n;
      const bool has_i = s.off[3] >= 0;
      for (std::size_t i = 0; i < n; ++i) {
        const unsigned char* row = s.buffer.data() + i * s.row;
        const Eigen::Vector3d p(tiler_input::ply_value(row + s.off[0], s.type[0], s.size[0], s.swap),
                                tiler_input::ply_value(row + s.off[1], s.type[1], s.size[1], s.swap),
                                tiler_input::ply_value(row + s.off[2], s.type[2], s.size[2], s.swap));
        if (!p.allFinite()) {
          ++dropped;
          continue;
        }
        out.points.push_back(p);
        if (has_i) out.intensity.push_back(static_cast<float>(tiler_input::ply_value(row + s.off[3], s.type[3], s.size[3], s.swap)));
      }
      return true;
    }
    if (whole_open) {
      if (whole_pos >= whole.size()) return false;
      hand_out(out);
      return true;
    }
    return false;
  }
};

Result<CloudStream> CloudStream::open(std::vector<std::filesystem::path> files, std::size_t chunk) {
  std::error_code ec;
  for (const auto& f : files) {
    if (!std::filesystem::is_regular_file(f, ec)) return fail(Errc::not_found, "{}: no such file", f.string());
  }
  if (files.empty()) return fail(Errc::invalid_argument, "no input cloud");
  CloudStream s;
  s.impl_ = std::make_unique<Impl>();
  s.impl_->files = std::move(files);
  s.impl_->chunk = std::max<std::size_t>(1, chunk);
  return s;
}

CloudStream::CloudStream(CloudStream&&) noexcept = default;
CloudStream& CloudStream::operator=(CloudStream&&) noexcept = default;
CloudStream::~CloudStream() = default;

Result<bool> CloudStream::next(PointCloud& chunk) {
  auto& im = *impl_;
  chunk.points.clear();
  chunk.intensity.clear();
  for (;;) {
    const bool open = im.las || im.e57 || im.ply || im.whole_open;
    if (open) {
      auto r = im.read_open(chunk);
      if (!r) return fail(r.error());
      if (*r) {
        if (chunk.points.empty()) continue;  // a chunk of only non-finite points
        return true;
      }
      im.close();
    }
    if (im.next_file >= im.files.size()) return false;
    LITHOSCAN_TRY(im.open_next());
  }
}

std::uint64_t CloudStream::points_in_files() const noexcept { return impl_->in_files; }
std::uint64_t CloudStream::dropped_non_finite() const noexcept { return impl_->dropped; }
const std::vector<std::string>& CloudStream::formats() const noexcept { return impl_->formats; }

}  // namespace lithoscan::processing::tunnel
