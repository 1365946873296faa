// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/ply.hpp"

#include <algorithm>
#include <atomic>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/parallel.hpp"

namespace lithoscan::formats {
namespace {

enum class Type { i8, u8, i16, u16, i32, u32, f32, f64 };

Result<Type> parse_type(const std::string& t) {
  if (t == "char" || t == "int8") return Type::i8;
  if (t == "uchar" || t == "uint8") return Type::u8;
  if (t == "short" || t == "int16") return Type::i16;
  if (t == "ushort" || t == "uint16") return Type::u16;
  if (t == "int" || t == "int32") return Type::i32;
  if (t == "uint" || t == "uint32") return Type::u32;
  if (t == "float" || t == "float32") return Type::f32;
  if (t == "double" || t == "float64") return Type::f64;
  return fail(Errc::parse_error, "unknown PLY type '{}'", t);
}

std::size_t type_size(Type t) {
  switch (t) {
    case Type::i8: case Type::u8: return 1;
    case Type::i16: case Type::u16: return 2;
    case Type::i32: case Type::u32: case Type::f32: return 4;
    case Type::f64: return 8;
  }
  return 0;
}

struct Property {
  std::string name;
  Type type = Type::f32;
  bool list = false;
  Type count_type = Type::u8;
};

struct Element {
  std::string name;
  std::uint64_t count = 0;
  std::vector<Property> properties;
};

enum class Encoding { ascii, little, big };

class Source {
 public:
  Source(std::string data, std::size_t pos, Encoding enc) : data_(std::move(data)), pos_(pos), enc_(enc) {
    if (enc_ == Encoding::ascii) text_.str(data_.substr(pos_));
  }
  Result<double> read(Type t) {
    if (enc_ == Encoding::ascii) {
      std::string token;
      if (!(text_ >> token)) return fail(Errc::parse_error, "unexpected end of ASCII data");
      char* end = nullptr;
      const double v = std::strtod(token.c_str(), &end);
      if (end == token.c_str()) return fail(Errc::parse_error, "'{}' is not a number", token);
      return v;
    }
    const std::size_t n = type_size(t);
    if (pos_ + n > data_.size()) return fail(Errc::parse_error, "unexpected end of binary data (file truncated?)");
    unsigned char b[8];
    std::memcpy(b, data_.data() + pos_, n);
    pos_ += n;
    const bool swap = (enc_ == Encoding::big) == (std::endian::native == std::endian::little);
    if (swap) std::reverse(b, b + n);
    switch (t) {
      case Type::i8: { std::int8_t v; std::memcpy(&v, b, 1); return v; }
      case Type::u8: return b[0];
      case Type::i16: { std::int16_t v; std::memcpy(&v, b, 2); return v; }
      case Type::u16: { std::uint16_t v; std::memcpy(&v, b, 2); return v; }
      case Type::i32: { std::int32_t v; std::memcpy(&v, b, 4); return v; }
      case Type::u32: { std::uint32_t v; std::memcpy(&v, b, 4); return v; }
      case Type::f32: { float v; std::memcpy(&v, b, 4); return static_cast<double>(v); }
      case Type::f64: { double v; std::memcpy(&v, b, 8); return v; }
    }
    return 0.0;
  }

 private:
  std::string data_;
  std::size_t pos_;
  Encoding enc_;
  std::istringstream text_;
};

// The axis (0, 1, 2) of a normal component's property, or -1.
int normal_axis(std::string_view n) {
  if (n == "nx" || n == "normal_x") return 0;
  if (n == "ny" || n == "normal_y") return 1;
  if (n == "nz" || n == "normal_z") return 2;
  return -1;
}

bool is_color(const std::string& n, int& channel) {
  static const char* names[3][3] = {{"red", "r", "diffuse_red"}, {"green", "g", "diffuse_green"}, {"blue", "b", "diffuse_blue"}};
  for (int c = 0; c < 3; ++c)
    for (const char* s : names[c])
      if (n == s) {
        channel = c;
        return true;
      }
  return false;
}

// A vertex index as a PLY file stores it (any numeric type): a whole number that fits uint32. A cast
// of a negative or huge value was undefined (found by tests/fuzz, regressions/ply/).
bool is_index(double v) { return v >= 0.0 && v < 4294967296.0 && v == std::floor(v); }

}  // namespace

Result<PlyData> read_ply(const std::filesystem::path& file) {
  auto contents = read_file(file);
  if (!contents) return fail(contents.error());
  const std::string& data = *contents;
  auto bad = [&](std::string_view why) { return fail(Errc::parse_error, "{}: {}", file.string(), why); };
  if (data.rfind("ply", 0) != 0) return bad("not a PLY file (no 'ply' magic)");
  const std::size_t header_end = data.find("end_header");
  if (header_end == std::string::npos) return bad("PLY header has no end_header");
  std::size_t body = data.find('\n', header_end);
  if (body == std::string::npos) return bad("PLY header is not terminated by a newline");
  ++body;
  std::istringstream header(data.substr(0, header_end));
  std::string line;
  std::vector<Element> elements;
  PlyData out;
  Encoding enc = Encoding::ascii;
  bool have_format = false;
  while (std::getline(header, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream ls(line);
    std::string word;
    ls >> word;
    if (word == "format") {
      std::string f;
      ls >> f;
      out.format = f;
      if (f == "ascii") enc = Encoding::ascii;
      else if (f == "binary_little_endian") enc = Encoding::little;
      else if (f == "binary_big_endian") enc = Encoding::big;
      else return bad(fmt::format("unknown PLY format '{}'", f));
      have_format = true;
    } else if (word == "comment" || word == "obj_info") {
      const auto rest = line.size() > word.size() + 1 ? line.substr(word.size() + 1) : std::string();
      out.comments.push_back(rest);
    } else if (word == "element") {
      Element e;
      std::string count;
      ls >> e.name >> count;
      // The count as digits only: ">> uint64" took "-1" for 2^64 - 1 (found by tests/fuzz).
      const auto r = std::from_chars(count.data(), count.data() + count.size(), e.count);
      if (!ls || count.empty() || r.ec != std::errc() || r.ptr != count.data() + count.size()) {
        return bad(fmt::format("malformed element line '{}'", line));
      }
      elements.push_back(e);
    } else if (word == "property") {
      if (elements.empty()) return bad("property before any element");
      Property p;
      std::string t;
      ls >> t;
      if (t == "list") {
        std::string ct, it;
        ls >> ct >> it >> p.name;
        auto c = parse_type(ct);
        auto i = parse_type(it);
        if (!c || !i) return bad(fmt::format("malformed list property '{}'", line));
        p.list = true;
        p.count_type = *c;
        p.type = *i;
      } else {
        ls >> p.name;
        auto ty = parse_type(t);
        if (!ty) return bad(ty.error().message);
        p.type = *ty;
      }
      elements.back().properties.push_back(p);
    }
  }
  if (!have_format) return bad("PLY header has no format line");
  for (const auto& c : out.comments) {
    if (c.rfind("unit", 0) == 0) {
      const auto colon = c.find_first_of(":= ");
      if (colon != std::string::npos) {
        std::string u = c.substr(colon + 1);
        u.erase(0, u.find_first_not_of(" :="));
        if (!u.empty()) out.vertices.unit = u.substr(0, u.find(' '));
      }
    }
  }
  // Every item of an element takes at least one byte per property (binary: its size; ascii: a digit and
  // a separator), so a count the rest of the file cannot hold is refused before anything is allocated;
  // an element without properties holds nothing to read. A header claiming 2^64 - 1 such items spun for
  // ever, and 2^31 vertices asked for 24 GB (found by tests/fuzz, regressions/ply/).
  const std::uint64_t body_bytes = data.size() - std::min(body, data.size());
  for (const auto& e : elements) {
    std::uint64_t min_item = 0;
    for (const auto& p : e.properties) {
      min_item += enc == Encoding::ascii ? 2 : type_size(p.list ? p.count_type : p.type);
    }
    if (min_item > 0 && e.count > body_bytes / min_item + 1) {
      return bad(fmt::format("element '{}' declares {} items; the {} bytes after the header hold at most {}", e.name, e.count,
                             body_bytes, body_bytes / min_item + 1));
    }
  }
  Source src(data, body, enc);
  for (const auto& e : elements) {
    if (e.properties.empty() && e.name != "vertex") continue;  // (a vertex element must have x, y, z: below)
    const bool vertex = e.name == "vertex";
    const bool face = e.name == "face";
    const bool edge = e.name == "edge";
    if (vertex && e.count > (1ULL << 31)) return bad("more than 2^31 vertices");
    int xi = -1, yi = -1, zi = -1;
    std::vector<int> color_channel(e.properties.size(), -1);
    bool float_colors = false;
    for (std::size_t i = 0; i < e.properties.size(); ++i) {
      const auto& n = e.properties[i].name;
      if (n == "x") xi = static_cast<int>(i);
      if (n == "y") yi = static_cast<int>(i);
      if (n == "z") zi = static_cast<int>(i);
      int ch = -1;
      if (is_color(n, ch)) {
        color_channel[i] = ch;
        if (e.properties[i].type == Type::f32 || e.properties[i].type == Type::f64) float_colors = true;
      }
    }
    if (vertex && (xi < 0 || yi < 0 || zi < 0)) return bad("vertex element lacks x, y or z");
    auto& cloud = out.vertices;
    bool has_normal = false, has_color = false, has_intensity = false;
    for (const auto& p : e.properties) {
      // Any one component makes normals (the others stay 0): a file with nz alone wrote into normals never
      // allocated (found by tests/fuzz, regressions/ply/).
      if (normal_axis(p.name) >= 0) has_normal = true;
      if (color_channel[static_cast<std::size_t>(&p - e.properties.data())] >= 0) has_color = true;
      if (p.name == "intensity" || p.name == "scalar_intensity" || p.name == "reflectance" || p.name == "scalar_Intensity") has_intensity = true;
    }
    if (vertex) {
      cloud.points.resize(e.count);
      if (has_normal) cloud.normals.assign(e.count, Eigen::Vector3f::Zero());
      if (has_color) cloud.colors.assign(e.count, Rgb{0, 0, 0});
      if (has_intensity) cloud.intensity.assign(e.count, 0.0f);
    }
    for (std::uint64_t k = 0; k < e.count; ++k) {
      std::vector<std::uint32_t> poly;
      for (std::size_t i = 0; i < e.properties.size(); ++i) {
        const auto& p = e.properties[i];
        if (p.list) {
          auto count = src.read(p.count_type);
          if (!count) return bad(fmt::format("{} {}: {}", e.name, k, count.error().message));
          // Written so that NaN fails too (a float count type is legal PLY; NaN reached the cast below: tests/fuzz).
          if (!(*count >= 0 && *count <= 1e6) || *count != std::trunc(*count)) return bad(fmt::format("{} {}: list of {} items", e.name, k, *count));
          poly.clear();
          for (int j = 0; j < static_cast<int>(*count); ++j) {
            auto v = src.read(p.type);
            if (!v) return bad(fmt::format("{} {}: {}", e.name, k, v.error().message));
            if (!is_index(*v)) return bad(fmt::format("{} {}: {} is not a vertex index", e.name, k, *v));
            poly.push_back(static_cast<std::uint32_t>(*v));
          }
          if (face && (p.name == "vertex_indices" || p.name == "vertex_index") && poly.size() >= 3) {
            for (std::size_t j = 1; j + 1 < poly.size(); ++j) out.faces.push_back({poly[0], poly[j], poly[j + 1]});
          }
          continue;
        }
        auto v = src.read(p.type);
        if (!v) return bad(fmt::format("{} {}: {}", e.name, k, v.error().message));
        if (vertex) {
          const auto idx = static_cast<std::size_t>(k);
          const auto& n = p.name;
          if (static_cast<int>(i) == xi) cloud.points[idx].x() = *v;
          else if (static_cast<int>(i) == yi) cloud.points[idx].y() = *v;
          else if (static_cast<int>(i) == zi) cloud.points[idx].z() = *v;
          else if (const int axis = normal_axis(n); axis >= 0) cloud.normals[idx][axis] = static_cast<float>(*v);
          else if (color_channel[i] >= 0) {
            const double c = float_colors ? *v * 255.0 : *v;
            cloud.colors[idx][static_cast<std::size_t>(color_channel[i])] = static_cast<std::uint8_t>(std::clamp(std::lround(c), 0L, 255L));
          } else if (n == "intensity" || n == "scalar_intensity" || n == "reflectance" || n == "scalar_Intensity") {
            cloud.intensity[idx] = static_cast<float>(*v);
          } else if (n != "alpha") {
            auto& s = cloud.scalars[n];
            if (s.size() != e.count) s.assign(e.count, 0.0f);
            s[idx] = static_cast<float>(*v);
          }
        } else if (edge) {
          if ((p.name == "vertex1" || p.name == "vertex2") && !is_index(*v)) {
            return bad(fmt::format("{} {}: {} is not a vertex index", e.name, k, *v));
          }
          if (p.name == "vertex1") poly.insert(poly.begin(), static_cast<std::uint32_t>(*v));
          if (p.name == "vertex2") poly.push_back(static_cast<std::uint32_t>(*v));
        }
      }
      if (edge && poly.size() == 2) out.edges.push_back({poly[0], poly[1]});
    }
  }
  const auto n = out.vertices.points.size();
  for (const auto& f : out.faces) {
    if (f[0] >= n || f[1] >= n || f[2] >= n) return bad("a face refers to a vertex that does not exist");
  }
  for (const auto& p : out.vertices.points) {
    if (!p.allFinite()) ++out.dropped_non_finite;
  }
  return out;
}

namespace {

struct Writer {
  std::string header;
  std::string body;
  bool ascii = false;

  template <class T>
  void put(T v) {
    if (ascii) {
      if constexpr (std::is_same_v<T, double>) body += fmt::format("{:.17g} ", v);
      else if constexpr (std::is_floating_point_v<T>) body += fmt::format("{:.9g} ", v);
      else body += fmt::format("{} ", static_cast<long long>(v));
      return;
    }
    const auto* b = reinterpret_cast<const char*>(&v);
    if constexpr (std::endian::native == std::endian::little) {
      body.append(b, sizeof(T));
    } else {
      for (std::size_t i = sizeof(T); i-- > 0;) body.push_back(b[i]);
    }
  }
  void end_row() {
    if (ascii) {
      if (!body.empty() && body.back() == ' ') body.back() = '\n';
      else body.push_back('\n');
    }
  }
};

bool needs_double(const std::vector<Eigen::Vector3d>& points) {
  for (const auto& p : points) {
    if (p.cwiseAbs().maxCoeff() > 1.0e4) return true;
  }
  return false;
}

void start_header(Writer& w, const PlyWriteOptions& o, const std::string& unit) {
  w.ascii = o.ascii;
  w.header = fmt::format("ply\nformat {} 1.0\ncomment unit: {}\ncomment written by lithoscan\n",
                         o.ascii ? "ascii" : "binary_little_endian", unit);
  for (const auto& c : o.comments) w.header += "comment " + c + "\n";
}

void vertex_header(Writer& w, std::size_t n, bool dbl, bool normals, bool colors, bool intensity,
                   const std::map<std::string, std::vector<float>>& scalars) {
  const char* t = dbl ? "double" : "float";
  w.header += fmt::format("element vertex {}\nproperty {} x\nproperty {} y\nproperty {} z\n", n, t, t, t);
  if (normals) w.header += "property float nx\nproperty float ny\nproperty float nz\n";
  if (colors) w.header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  if (intensity) w.header += "property float intensity\n";
  for (const auto& [name, values] : scalars) {
    if (values.size() == n) w.header += fmt::format("property float {}\n", name);
  }
}

void vertex_rows(Writer& w, const std::vector<Eigen::Vector3d>& pts, bool dbl, const std::vector<Eigen::Vector3f>* normals,
                 const std::vector<Rgb>* colors, const std::vector<float>* intensity,
                 const std::map<std::string, std::vector<float>>& scalars) {
  for (std::size_t i = 0; i < pts.size(); ++i) {
    if (dbl) {
      w.put(pts[i].x()); w.put(pts[i].y()); w.put(pts[i].z());
    } else {
      w.put(static_cast<float>(pts[i].x())); w.put(static_cast<float>(pts[i].y())); w.put(static_cast<float>(pts[i].z()));
    }
    if (normals) { w.put((*normals)[i].x()); w.put((*normals)[i].y()); w.put((*normals)[i].z()); }
    if (colors) { w.put((*colors)[i][0]); w.put((*colors)[i][1]); w.put((*colors)[i][2]); }
    if (intensity) w.put((*intensity)[i]);
    for (const auto& [name, values] : scalars) {
      if (values.size() == pts.size()) w.put(values[i]);
    }
    w.end_row();
  }
}

Result<void> finish(const std::filesystem::path& file, Writer& w) {
  w.header += "end_header\n";
  w.header.reserve(w.header.size() + w.body.size());
  w.header.append(w.body);
  w.body = std::string();  // the body's memory goes before the file is written
  return write_file_atomic(file, w.header);
}

}  // namespace

void round_to_stored_precision(PointCloud& cloud) {
  if (cloud.points.empty() || needs_double(cloud.points)) return;
  // Over the coordinates as one flat array (a Vector3d is three packed doubles). g++ 12 -O3 vectorised
  // the loop over points, in both p = p.cast<float>().cast<double>() and a loop over p[0..2], with a
  // scalar tail that rounded only z: a sector's last points kept their x and y unrounded, and live
  // processing saw other numbers than a re-run on the stored files (tested in test_ply.cpp).
  static_assert(sizeof(Eigen::Vector3d) == 3 * sizeof(double));
  double* d = cloud.points.data()->data();
  const std::size_t n = 3 * cloud.points.size();
  for (std::size_t i = 0; i < n; ++i) d[i] = static_cast<double>(static_cast<float>(d[i]));
}

Result<void> write_ply(const std::filesystem::path& file, const PointCloud& cloud, const PlyWriteOptions& options) {
  Writer w;
  start_header(w, options, cloud.unit);
  const bool dbl = needs_double(cloud.points);
  vertex_header(w, cloud.size(), dbl, cloud.has_normals(), cloud.has_colors(), cloud.has_intensity(), cloud.scalars);
  vertex_rows(w, cloud.points, dbl, cloud.has_normals() ? &cloud.normals : nullptr, cloud.has_colors() ? &cloud.colors : nullptr,
              cloud.has_intensity() ? &cloud.intensity : nullptr, cloud.scalars);
  return finish(file, w);
}

namespace {

// Binary little-endian mesh rows, filled in parallel into one buffer of at most kChunkRows rows that is
// written and reused (a marching-cubes model of 12 M faces is 318 MB: appending field by field took
// longer than writing and syncing the file, and one buffer of the whole file cost its size in memory and
// the time to touch that much fresh memory). Rows [0, count) of `size` bytes each go to `out` from
// `offset` on, `put_row(i, dest)` filling one.
constexpr std::size_t kChunkRows = std::size_t{1} << 20;
constexpr std::size_t kFaceRow = 13;  // uchar 3, three int32

template <class PutRow>
Result<void> put_rows(AtomicFile& out, std::uint64_t offset, std::size_t count, std::size_t size, PutRow&& put_row) {
  DirectBuffer buffer;  // placed for O_DIRECT (AtomicFile::write_at): the whole blocks skip the page cache
  for (std::size_t begin = 0; begin < count; begin += kChunkRows) {
    const std::size_t end = std::min(count, begin + kChunkRows);
    const std::uint64_t at = offset + begin * size;
    char* base = buffer.place(at, (end - begin) * size);
    parallel_for(begin, end, [&](std::size_t i) { put_row(i, base + (i - begin) * size); });
    LITHOSCAN_TRY(out.write_at(at, {base, (end - begin) * size}));
  }
  return {};
}

std::size_t vertex_row_size(bool dbl, bool normals, bool colors, std::size_t scalars) {
  return (dbl ? 24 : 12) + (normals ? 12 : 0) + (colors ? 3 : 0) + 4 * scalars;
}

// The mesh written in one pass (ASCII, or binary on a big-endian machine).
Result<void> write_mesh_rows(const std::filesystem::path& file, const TriangleMesh& mesh, const PlyWriteOptions& options) {
  Writer w;
  start_header(w, options, mesh.unit);
  const bool dbl = needs_double(mesh.vertices);
  const std::size_t n = mesh.vertices.size();
  const bool normals = mesh.normals.size() == n && n > 0;
  const bool colors = mesh.colors.size() == n && n > 0;
  vertex_header(w, n, dbl, normals, colors, false, mesh.scalars);
  w.header += fmt::format("element face {}\nproperty list uchar int vertex_indices\n", mesh.faces.size());
  if (!options.ascii) w.body.reserve(n * vertex_row_size(dbl, normals, colors, mesh.scalars.size()) + mesh.faces.size() * kFaceRow);
  vertex_rows(w, mesh.vertices, dbl, normals ? &mesh.normals : nullptr, colors ? &mesh.colors : nullptr, nullptr, mesh.scalars);
  for (const auto& f : mesh.faces) {
    w.put(std::uint8_t{3});
    w.put(static_cast<std::int32_t>(f[0]));
    w.put(static_cast<std::int32_t>(f[1]));
    w.put(static_cast<std::int32_t>(f[2]));
    w.end_row();
  }
  return finish(file, w);
}

}  // namespace

PlyMeshWriter::Layout PlyMeshWriter::layout_of(const TriangleMesh& mesh, bool normals, bool colors, bool scan_positions) {
  Layout l;
  l.vertices = mesh.vertices.size();
  l.faces = mesh.faces.size();
  l.dbl = scan_positions && needs_double(mesh.vertices);
  l.normals = normals && l.vertices > 0;
  l.colors = colors && l.vertices > 0;
  for (const auto& [name, values] : mesh.scalars) {
    if (values.size() == l.vertices) l.scalars.push_back(name);
  }
  return l;
}

PlyMeshWriter PlyMeshWriter::begin(const std::filesystem::path& file, const TriangleMesh& mesh, bool normals, bool colors,
                                   const PlyWriteOptions& options) {
  PlyMeshWriter w;
  w.file_ = file;
  w.options_ = options;
  if (options.ascii || std::endian::native != std::endian::little) return w;
  w.layout_ = layout_of(mesh, normals, colors);
  Writer h;
  start_header(h, options, mesh.unit);
  std::map<std::string, std::vector<float>> named;  // vertex_header wants the values only for their count
  for (const auto& name : w.layout_.scalars) named[name].resize(w.layout_.vertices);
  vertex_header(h, w.layout_.vertices, w.layout_.dbl, w.layout_.normals, w.layout_.colors, false, named);
  h.header += fmt::format("element face {}\nproperty list uchar int vertex_indices\nend_header\n", w.layout_.faces);
  w.header_ = std::move(h.header);
  if (auto r = w.write_faces(mesh); !r) {
    w.error_ = r.error();
    w.out_.reset();  // the temporary goes; finish() reports the error
  }
  return w;
}

Result<void> PlyMeshWriter::write_faces(const TriangleMesh& mesh) {
  auto out = AtomicFile::create(file_);
  if (!out) return fail(out.error());
  out_ = std::make_unique<AtomicFile>(std::move(*out));
  const std::uint64_t at =
      header_.size() + static_cast<std::uint64_t>(layout_.vertices) *
                           vertex_row_size(layout_.dbl, layout_.normals, layout_.colors, layout_.scalars.size());
  LITHOSCAN_TRY(put_rows(*out_, at, mesh.faces.size(), kFaceRow, [&](std::size_t i, char* d) {
    d[0] = 3;
    for (std::size_t k = 0; k < 3; ++k) {
      const auto v = static_cast<std::int32_t>(mesh.faces[i][k]);
      std::memcpy(d + 1 + 4 * k, &v, 4);
    }
  }));
  out_->start_writeback(at, static_cast<std::uint64_t>(mesh.faces.size()) * kFaceRow);
  return {};
}

Result<void> PlyMeshWriter::write_vertices(const TriangleMesh& mesh, bool* too_large) {
  LITHOSCAN_TRY(out_->write_at(0, header_));
  std::vector<const std::vector<float>*> scalars;
  for (const auto& name : layout_.scalars) scalars.push_back(&mesh.scalars.at(name));
  const bool dbl = layout_.dbl, normals = layout_.normals, colors = layout_.colors;
  std::atomic<bool> large{false};  // needs_double's test, made on the rows' way out
  auto r = put_rows(*out_, header_.size(), layout_.vertices, vertex_row_size(dbl, normals, colors, scalars.size()),
                  [&](std::size_t i, char* d) {
                    auto put = [&d](auto v) {
                      std::memcpy(d, &v, sizeof v);
                      d += sizeof v;
                    };
                    const auto& p = mesh.vertices[i];
                    for (Eigen::Index k = 0; k < 3; ++k) {
                      if (dbl) {
                        put(p[k]);
                      } else {
                        if (std::abs(p[k]) > 1.0e4) large.store(true, std::memory_order_relaxed);
                        put(static_cast<float>(p[k]));
                      }
                    }
                    for (Eigen::Index k = 0; normals && k < 3; ++k) put(mesh.normals[i][k]);
                    for (std::size_t k = 0; colors && k < 3; ++k) put(mesh.colors[i][k]);
                    for (const auto* sc : scalars) put((*sc)[i]);
                  });
  if (too_large) *too_large = large.load();
  return r;
}

Result<void> PlyMeshWriter::finish(const TriangleMesh& mesh) {
  if (options_.ascii || std::endian::native != std::endian::little) return write_mesh_rows(file_, mesh, options_);
  const std::size_t n = mesh.vertices.size();
  // Whether the positions still fit float rows is checked while the rows are written (a pass over the
  // vertices less: 25 ms at 12 M vertices, on the model's critical path); only rows begun in double are
  // checked first, since they might now fit float.
  const Layout now = layout_of(mesh, mesh.normals.size() == n, mesh.colors.size() == n, layout_.dbl);
  reused_ = now == layout_;
  if (reused_ && error_) return fail(*error_);
  auto write_again = [&]() -> Result<void> {
    // What begin() wrote does not fit: the temporary goes before a new one is made under the same name.
    out_.reset();
    auto again = begin(file_, mesh, now.normals, now.colors, options_);
    if (again.error_) return fail(*again.error_);
    *this = std::move(again);
    reused_ = false;
    return write_vertices(mesh);
  };
  if (!reused_) {
    LITHOSCAN_TRY(write_again());
  } else {
    bool too_large = false;
    LITHOSCAN_TRY(write_vertices(mesh, &too_large));
    if (too_large) LITHOSCAN_TRY(write_again());  // a vertex moved beyond 1e4 since begin(): double rows
  }
  auto out = std::move(out_);
  direct_bytes_ = out->direct_bytes();
  return out->commit();
}

Result<void> write_ply(const std::filesystem::path& file, const TriangleMesh& mesh, const PlyWriteOptions& options) {
  const std::size_t n = mesh.vertices.size();
  return PlyMeshWriter::begin(file, mesh, mesh.normals.size() == n, mesh.colors.size() == n, options).finish(mesh);
}

Result<void> write_ply(const std::filesystem::path& file, const Polylines& lines, const PlyWriteOptions& options) {
  Writer w;
  start_header(w, options, lines.unit);
  std::vector<Eigen::Vector3d> pts;
  std::map<std::string, std::vector<float>> scalars;
  auto& line_id = scalars["line"];
  std::vector<std::array<std::uint32_t, 2>> edges;
  const bool coloured = lines.colors.size() == lines.lines.size() && !lines.lines.empty();
  std::vector<Rgb> colors;
  for (std::size_t l = 0; l < lines.lines.size(); ++l) {
    const auto first = static_cast<std::uint32_t>(pts.size());
    for (std::size_t i = 0; i < lines.lines[l].size(); ++i) {
      pts.push_back(lines.lines[l][i]);
      line_id.push_back(static_cast<float>(l));
      if (coloured) colors.push_back(lines.colors[l]);
      if (i > 0) edges.push_back({static_cast<std::uint32_t>(first + i - 1), static_cast<std::uint32_t>(first + i)});
    }
  }
  const bool dbl = needs_double(pts);
  vertex_header(w, pts.size(), dbl, false, coloured, false, scalars);
  w.header += fmt::format("element edge {}\nproperty int vertex1\nproperty int vertex2\n", edges.size());
  vertex_rows(w, pts, dbl, nullptr, coloured ? &colors : nullptr, nullptr, scalars);
  for (const auto& e : edges) {
    w.put(static_cast<std::int32_t>(e[0]));
    w.put(static_cast<std::int32_t>(e[1]));
    w.end_row();
  }
  return finish(file, w);
}

Result<TriangleMesh> to_mesh(PlyData data) {
  if (data.faces.empty()) return fail(Errc::invalid_argument, "the PLY file has no faces");
  TriangleMesh m;
  m.unit = data.vertices.unit;
  m.vertices = std::move(data.vertices.points);
  m.normals = std::move(data.vertices.normals);
  m.colors = std::move(data.vertices.colors);
  m.scalars = std::move(data.vertices.scalars);
  m.faces = std::move(data.faces);
  return m;
}

}  // namespace lithoscan::formats
