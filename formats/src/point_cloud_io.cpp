// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/point_cloud_io.hpp"

#include <algorithm>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/las.hpp"
#include "lithoscan/formats/ply.hpp"

namespace lithoscan::formats {
namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

// Removes the points whose coordinates are not finite, keeping every attribute in step.
void drop_non_finite(LoadedCloud& out) {
  auto& c = out.cloud;
  const std::size_t n = c.points.size();
  out.points_in_file = n;
  std::size_t bad = 0;
  for (const auto& p : c.points) {
    if (!p.allFinite()) ++bad;
  }
  out.dropped_non_finite = bad;
  if (bad == 0) return;
  out.file_index.clear();
  out.file_index.reserve(n - bad);
  std::size_t w = 0;
  const bool normals = c.has_normals(), colors = c.has_colors(), intensity = c.has_intensity();
  for (std::size_t i = 0; i < n; ++i) {
    if (!c.points[i].allFinite()) continue;
    out.file_index.push_back(static_cast<std::uint32_t>(i));
    c.points[w] = c.points[i];
    if (normals) c.normals[w] = c.normals[i];
    if (colors) c.colors[w] = c.colors[i];
    if (intensity) c.intensity[w] = c.intensity[i];
    for (auto& [name, values] : c.scalars) {
      if (values.size() == n) values[w] = values[i];
    }
    ++w;
  }
  c.points.resize(w);
  if (normals) c.normals.resize(w);
  if (colors) c.colors.resize(w);
  if (intensity) c.intensity.resize(w);
  for (auto& [name, values] : c.scalars) {
    if (values.size() == n) values.resize(w);
  }
}

// Parses a number with from_chars (locale-free, fast); accepts "nan", "inf" and a leading '+'.
bool parse_double(std::string_view token, double& v) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  const auto r = std::from_chars(token.data(), token.data() + token.size(), v);
  if (r.ec == std::errc() && r.ptr == token.data() + token.size()) return true;
  const std::string l = lower(std::string(token));
  if (l == "nan" || l == "-nan") {
    v = std::numeric_limits<double>::quiet_NaN();
    return true;
  }
  if (l == "inf" || l == "infinity") {
    v = std::numeric_limits<double>::infinity();
    return true;
  }
  if (l == "-inf" || l == "-infinity") {
    v = -std::numeric_limits<double>::infinity();
    return true;
  }
  return false;
}

void split_tokens(std::string_view line, std::vector<std::string_view>& tokens) {
  tokens.clear();
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == ',' || line[i] == ';' || line[i] == '\r')) ++i;
    std::size_t j = i;
    while (j < line.size() && !(line[j] == ' ' || line[j] == '\t' || line[j] == ',' || line[j] == ';' || line[j] == '\r')) ++j;
    if (j > i) tokens.push_back(line.substr(i, j - i));
    i = j;
  }
}

// Maps column names to roles: 0..2 xyz, 3..5 rgb, 6 intensity, 7..9 normals, -1 scalar.
int column_role(const std::string& name) {
  static const std::map<std::string, int> roles{
      {"x", 0}, {"y", 1}, {"z", 2}, {"r", 3}, {"red", 3}, {"g", 4}, {"green", 4}, {"b", 5}, {"blue", 5},
      {"i", 6}, {"intensity", 6}, {"scalar_intensity", 6}, {"reflectance", 6},
      {"nx", 7}, {"normal_x", 7}, {"ny", 8}, {"normal_y", 8}, {"nz", 9}, {"normal_z", 9}};
  const auto it = roles.find(lower(name));
  return it == roles.end() ? -1 : it->second;
}

struct Columns {
  std::vector<int> roles;          // per column
  std::vector<std::string> names;  // per column (scalars)
};

Columns columns_by_count(std::size_t n, const std::vector<double>& first) {
  Columns c;
  c.roles.assign(n, -1);
  c.names.resize(n);
  for (std::size_t i = 0; i < n; ++i) c.names[i] = fmt::format("c{}", i);
  for (std::size_t i = 0; i < std::min<std::size_t>(3, n); ++i) c.roles[i] = static_cast<int>(i);
  auto looks_rgb = [&](std::size_t from) {
    for (std::size_t i = from; i < from + 3 && i < first.size(); ++i) {
      if (first[i] < 0 || first[i] > 255 || first[i] != std::floor(first[i])) return false;
    }
    return true;
  };
  if (n == 4) {
    c.roles[3] = 6;
  } else if (n == 6) {
    if (looks_rgb(3)) c.roles = {0, 1, 2, 3, 4, 5};
    else c.roles = {0, 1, 2, 7, 8, 9};
  } else if (n == 7) {
    c.roles = {0, 1, 2, 6, 3, 4, 5};  // Leica PTS: x y z intensity r g b
  } else if (n >= 9 && looks_rgb(3)) {
    c.roles[3] = 3, c.roles[4] = 4, c.roles[5] = 5, c.roles[6] = 7, c.roles[7] = 8, c.roles[8] = 9;
  }
  return c;
}

}  // namespace

// ---------------------------------------------------------------------------------------------------
// Column text

Result<LoadedCloud> read_xyz(const std::filesystem::path& file) {
  auto text = read_file(file);
  if (!text) return fail(text.error());
  const std::string_view data(*text);
  LoadedCloud out;
  out.format = lower(file.extension().string()).substr(file.extension().empty() ? 0 : 1);
  PointCloud& cloud = out.cloud;
  std::optional<Columns> cols;
  std::vector<std::string_view> tokens;
  std::vector<double> values;
  std::vector<std::vector<float>*> scalar_ptr;
  std::size_t pos = 0;
  int line_no = 0;
  bool first_data = true;
  while (pos < data.size()) {
    std::size_t end = data.find('\n', pos);
    if (end == std::string_view::npos) end = data.size();
    const std::string_view line = data.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    split_tokens(line, tokens);
    if (tokens.empty()) continue;
    if (tokens[0].starts_with("#") || tokens[0].starts_with("//")) {
      // CloudCompare writes its column names as "//X,Y,Z,R,G,B".
      std::string header(line);
      header.erase(0, header.find_first_not_of("#/ "));
      out.comments.push_back(header);
      if (!cols && tokens[0].starts_with("//")) {
        std::vector<std::string_view> names;
        split_tokens(header, names);
        double dummy = 0;
        if (names.size() >= 3 && !parse_double(names[0], dummy)) {
          Columns c;
          for (auto nm : names) {
            c.names.emplace_back(nm);
            c.roles.push_back(column_role(std::string(nm)));
          }
          cols = c;
        }
      }
      continue;
    }
    values.resize(tokens.size());
    bool numeric = true;
    for (std::size_t i = 0; i < tokens.size(); ++i) {
      if (!parse_double(tokens[i], values[i])) {
        numeric = false;
        break;
      }
    }
    if (first_data) {
      first_data = false;
      if (!numeric && !cols) {
        Columns c;
        for (auto nm : tokens) {
          c.names.emplace_back(nm);
          c.roles.push_back(column_role(std::string(nm)));
        }
        cols = c;
        continue;
      }
      if (numeric && tokens.size() == 1) continue;  // PTS: the point count
    }
    if (!numeric) {
      return fail(Errc::parse_error, "{}:{}: expected numbers, got '{}'", file.string(), line_no, std::string(line.substr(0, 80)));
    }
    if (!cols) cols = columns_by_count(tokens.size(), values);
    if (tokens.size() < cols->roles.size()) {
      return fail(Errc::parse_error, "{}:{}: expected {} columns, got {}", file.string(), line_no, cols->roles.size(), tokens.size());
    }
    if (cloud.points.empty()) {
      const auto& r = cols->roles;
      auto has = [&](int role) { return std::find(r.begin(), r.end(), role) != r.end(); };
      if (!has(0) || !has(1) || !has(2)) {
        return fail(Errc::parse_error, "{}: the columns do not include x, y and z", file.string());
      }
      scalar_ptr.assign(r.size(), nullptr);
      for (std::size_t i = 0; i < r.size(); ++i) {
        if (r[i] == -1) scalar_ptr[i] = &cloud.scalars[cols->names[i]];
      }
      out.points_in_file = 0;
    }
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    Rgb rgb{0, 0, 0};
    Eigen::Vector3f n = Eigen::Vector3f::Zero();
    float intensity = 0.0f;
    bool has_rgb = false, has_n = false, has_i = false;
    for (std::size_t i = 0; i < cols->roles.size(); ++i) {
      const double v = values[i];
      switch (cols->roles[i]) {
        case 0: case 1: case 2: p[cols->roles[i]] = v; break;
        case 3: case 4: case 5:
          rgb[static_cast<std::size_t>(cols->roles[i] - 3)] = static_cast<std::uint8_t>(std::clamp(std::lround(v), 0L, 255L));
          has_rgb = true;
          break;
        case 6: intensity = static_cast<float>(v); has_i = true; break;
        case 7: case 8: case 9: n[cols->roles[i] - 7] = static_cast<float>(v); has_n = true; break;
        default: scalar_ptr[i]->push_back(static_cast<float>(v)); break;
      }
    }
    cloud.points.push_back(p);
    if (has_rgb) cloud.colors.push_back(rgb);
    if (has_i) cloud.intensity.push_back(intensity);
    if (has_n) cloud.normals.push_back(n);
  }
  drop_non_finite(out);
  return out;
}

// ---------------------------------------------------------------------------------------------------
// LZF

Result<std::vector<std::uint8_t>> lzf_decompress(std::span<const std::uint8_t> in, std::size_t expected_size) {
  std::vector<std::uint8_t> out;
  out.reserve(expected_size);
  std::size_t ip = 0;
  while (ip < in.size()) {
    const unsigned ctrl = in[ip++];
    if (ctrl < 32) {
      const std::size_t len = ctrl + 1;
      if (ip + len > in.size()) return fail(Errc::corrupted_data, "LZF: a literal run of {} bytes passes the end of the input", len);
      if (out.size() + len > expected_size) return fail(Errc::corrupted_data, "LZF: the output exceeds the declared {} bytes", expected_size);
      out.insert(out.end(), in.begin() + static_cast<std::ptrdiff_t>(ip), in.begin() + static_cast<std::ptrdiff_t>(ip + len));
      ip += len;
    } else {
      std::size_t len = ctrl >> 5;
      if (len == 7) {
        if (ip >= in.size()) return fail(Errc::corrupted_data, "LZF: truncated back reference");
        len += in[ip++];
      }
      if (ip >= in.size()) return fail(Errc::corrupted_data, "LZF: truncated back reference");
      const std::size_t offset = ((ctrl & 0x1fU) << 8) + in[ip++] + 1;
      len += 2;
      if (offset > out.size()) return fail(Errc::corrupted_data, "LZF: a back reference points {} bytes before the start", offset - out.size());
      if (out.size() + len > expected_size) return fail(Errc::corrupted_data, "LZF: the output exceeds the declared {} bytes", expected_size);
      std::size_t from = out.size() - offset;
      for (std::size_t k = 0; k < len; ++k) out.push_back(out[from + k]);  // may overlap: byte by byte
    }
  }
  if (out.size() != expected_size) {
    return fail(Errc::corrupted_data, "LZF: decompressed {} bytes, the header declares {}", out.size(), expected_size);
  }
  return out;
}

std::vector<std::uint8_t> lzf_compress(std::span<const std::uint8_t> in) {
  constexpr std::size_t kMaxOffset = 1 << 13;
  constexpr std::size_t kMaxLen = 264;  // 7 + 255 + 2
  constexpr int kHashBits = 16;
  std::vector<std::int64_t> table(std::size_t{1} << kHashBits, -1);
  std::vector<std::uint8_t> out;
  out.reserve(in.size() + in.size() / 32 + 16);
  std::size_t lit_start = 0;
  auto flush_literals = [&](std::size_t end) {
    while (lit_start < end) {
      const std::size_t run = std::min<std::size_t>(32, end - lit_start);
      out.push_back(static_cast<std::uint8_t>(run - 1));
      out.insert(out.end(), in.begin() + static_cast<std::ptrdiff_t>(lit_start), in.begin() + static_cast<std::ptrdiff_t>(lit_start + run));
      lit_start += run;
    }
  };
  std::size_t i = 0;
  while (i + 2 < in.size()) {
    const std::uint32_t key = (std::uint32_t{in[i]} << 16) | (std::uint32_t{in[i + 1]} << 8) | in[i + 2];
    const std::size_t h = (key * 2654435761U) >> (32 - kHashBits);
    const std::int64_t ref = table[h];
    table[h] = static_cast<std::int64_t>(i);
    if (ref >= 0 && i - static_cast<std::size_t>(ref) <= kMaxOffset && in[static_cast<std::size_t>(ref)] == in[i] &&
        in[static_cast<std::size_t>(ref) + 1] == in[i + 1] && in[static_cast<std::size_t>(ref) + 2] == in[i + 2]) {
      const auto r = static_cast<std::size_t>(ref);
      std::size_t len = 3;
      while (len < kMaxLen && i + len < in.size() && in[r + len] == in[i + len]) ++len;
      flush_literals(i);
      const std::size_t off = i - r - 1;
      const std::size_t l = len - 2;
      if (l < 7) {
        out.push_back(static_cast<std::uint8_t>((l << 5) | (off >> 8)));
      } else {
        out.push_back(static_cast<std::uint8_t>((7U << 5) | (off >> 8)));
        out.push_back(static_cast<std::uint8_t>(l - 7));
      }
      out.push_back(static_cast<std::uint8_t>(off & 0xff));
      i += len;
      lit_start = i;
    } else {
      ++i;
    }
  }
  flush_literals(in.size());
  return out;
}

// ---------------------------------------------------------------------------------------------------
// PCD

namespace {

struct PcdField {
  std::string name;
  int size = 4;
  char type = 'F';
  int count = 1;
  std::size_t offset = 0;  // within a binary row
};

double pcd_value(const std::uint8_t* p, const PcdField& f) {
  switch (f.type) {
    case 'F':
      if (f.size == 4) { float v; std::memcpy(&v, p, 4); return static_cast<double>(v); }
      if (f.size == 8) { double v; std::memcpy(&v, p, 8); return v; }
      break;
    case 'U':
      if (f.size == 1) return p[0];
      if (f.size == 2) { std::uint16_t v; std::memcpy(&v, p, 2); return v; }
      if (f.size == 4) { std::uint32_t v; std::memcpy(&v, p, 4); return v; }
      if (f.size == 8) { std::uint64_t v; std::memcpy(&v, p, 8); return static_cast<double>(v); }
      break;
    case 'I':
      if (f.size == 1) { std::int8_t v; std::memcpy(&v, p, 1); return v; }
      if (f.size == 2) { std::int16_t v; std::memcpy(&v, p, 2); return v; }
      if (f.size == 4) { std::int32_t v; std::memcpy(&v, p, 4); return v; }
      if (f.size == 8) { std::int64_t v; std::memcpy(&v, p, 8); return static_cast<double>(v); }
      break;
    default: break;
  }
  return std::numeric_limits<double>::quiet_NaN();
}

std::uint32_t packed_rgb(const std::uint8_t* p, const PcdField& f) {
  std::uint32_t v = 0;
  std::memcpy(&v, p, 4);  // rgb as float or uint32: the same four bytes
  (void)f;
  return v;
}

// Role of a PCD field: 0..2 xyz, 3 packed rgb, 6 intensity, 7..9 normals, -1 scalar, -2 padding.
int pcd_role(const std::string& name) {
  if (name == "x") return 0;
  if (name == "y") return 1;
  if (name == "z") return 2;
  if (name == "rgb" || name == "rgba") return 3;
  if (name == "intensity") return 6;
  if (name == "normal_x") return 7;
  if (name == "normal_y") return 8;
  if (name == "normal_z") return 9;
  if (name == "_") return -2;
  return -1;
}

}  // namespace

Result<LoadedCloud> read_pcd(const std::filesystem::path& file) {
  auto contents = read_file(file);
  if (!contents) return fail(contents.error());
  const std::string& data = *contents;
  auto bad = [&](int line, std::string_view why) {
    return line > 0 ? fail(Errc::parse_error, "{}:{}: {}", file.string(), line, why) : fail(Errc::parse_error, "{}: {}", file.string(), why);
  };
  std::vector<PcdField> fields;
  std::uint64_t width = 0, height = 1, points = 0;
  bool have_points = false;
  std::string encoding;
  std::size_t pos = 0;
  int line_no = 0;
  LoadedCloud out;
  while (pos < data.size() && encoding.empty()) {
    std::size_t end = data.find('\n', pos);
    if (end == std::string::npos) end = data.size();
    std::string line = data.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;
    if (line[0] == '#') {
      out.comments.push_back(line.substr(1));
      continue;
    }
    std::istringstream ls(line);
    std::string key;
    ls >> key;
    std::vector<std::string> words;
    for (std::string w; ls >> w;) words.push_back(w);
    if (key == "VERSION" || key == "VIEWPOINT") continue;
    if (key == "FIELDS" || key == "COLUMNS") {
      fields.clear();
      for (const auto& w : words) fields.push_back({w, 4, 'F', 1, 0});
    } else if (key == "SIZE" || key == "TYPE" || key == "COUNT") {
      if (words.size() != fields.size()) return bad(line_no, fmt::format("{} lists {} values for {} fields", key, words.size(), fields.size()));
      for (std::size_t i = 0; i < words.size(); ++i) {
        if (key == "TYPE") {
          if (words[i].size() != 1 || std::string("FUI").find(words[i][0]) == std::string::npos) {
            return bad(line_no, fmt::format("unknown TYPE '{}' (F, U or I)", words[i]));
          }
          fields[i].type = words[i][0];
        } else {
          int v = 0;
          const auto r = std::from_chars(words[i].data(), words[i].data() + words[i].size(), v);
          if (r.ec != std::errc() || v <= 0 || (key == "SIZE" && v != 1 && v != 2 && v != 4 && v != 8)) {
            return bad(line_no, fmt::format("invalid {} '{}'", key, words[i]));
          }
          (key == "SIZE" ? fields[i].size : fields[i].count) = v;
        }
      }
    } else if (key == "WIDTH" || key == "HEIGHT" || key == "POINTS") {
      std::uint64_t v = 0;
      if (words.size() != 1 || std::from_chars(words[0].data(), words[0].data() + words[0].size(), v).ec != std::errc()) {
        return bad(line_no, fmt::format("invalid {} line", key));
      }
      if (key == "WIDTH") width = v;
      if (key == "HEIGHT") height = v;
      if (key == "POINTS") {
        points = v;
        have_points = true;
      }
    } else if (key == "DATA") {
      if (words.size() != 1) return bad(line_no, "DATA needs one of ascii, binary, binary_compressed");
      encoding = words[0];
      if (encoding != "ascii" && encoding != "binary" && encoding != "binary_compressed") {
        return bad(line_no, fmt::format("unknown DATA encoding '{}'", encoding));
      }
    } else {
      return bad(line_no, fmt::format("unknown header line '{}' (is this a PCD file?)", line.substr(0, 40)));
    }
  }
  if (encoding.empty()) return bad(0, "the PCD header has no DATA line");
  if (fields.empty()) return bad(0, "the PCD header has no FIELDS line");
  if (!have_points) points = width * height;
  if (points > (1ULL << 31)) return bad(0, "more than 2^31 points");
  out.format = "pcd/" + encoding;
  std::size_t row = 0;
  for (auto& f : fields) {
    f.offset = row;
    row += static_cast<std::size_t>(f.size) * static_cast<std::size_t>(f.count);
  }
  int xi = -1, yi = -1, zi = -1;
  for (std::size_t i = 0; i < fields.size(); ++i) {
    const int r = pcd_role(fields[i].name);
    // A packed colour is four bytes (float or uint32); read as four from a smaller field it ran past the
    // data (found by tests/fuzz, regressions/pcd/).
    if (r == 3 && fields[i].size != 4) {
      return bad(0, fmt::format("field '{}' has SIZE {}: a packed colour takes 4 bytes", fields[i].name, fields[i].size));
    }
    if (r == 0) xi = static_cast<int>(i);
    if (r == 1) yi = static_cast<int>(i);
    if (r == 2) zi = static_cast<int>(i);
  }
  if (xi < 0 || yi < 0 || zi < 0) return bad(0, "the PCD fields do not include x, y and z");

  // The declared count must fit in the data before anything is sized by it (a header that lies about
  // its points must not allocate them): ascii needs at least two bytes a value ("0 "), binary `row`
  // bytes a point, binary_compressed a ratio LZF cannot exceed (a 3-byte back reference gives at most
  // 264 bytes).
  {
    const std::uint64_t left = data.size() > pos ? data.size() - pos : 0;
    const std::uint64_t values = static_cast<std::uint64_t>(fields.size());
    const std::uint64_t most = encoding == "ascii" ? (left + 1) / (2 * values)
                               : encoding == "binary" ? (row == 0 ? 0 : left / row)
                                                      : (row == 0 ? 0 : (left * 88 + 64) / row);
    if (points > most) {
      return bad(0, fmt::format("the header declares {} points; the {} bytes of {} data after it can hold at most {}", points, left, encoding,
                                most));
    }
  }
  PointCloud& c = out.cloud;
  const auto n = static_cast<std::size_t>(points);
  c.points.resize(n);
  bool has_rgb = false, has_i = false, has_n = false;
  std::vector<std::vector<float>*> scalar(fields.size(), nullptr);
  for (std::size_t i = 0; i < fields.size(); ++i) {
    const int r = pcd_role(fields[i].name);
    has_rgb |= r == 3;
    has_i |= r == 6;
    has_n |= r >= 7;
    if (r == -1) {
      auto& s = c.scalars[fields[i].name];
      s.resize(n);
      scalar[i] = &s;
    }
  }
  if (has_rgb) c.colors.resize(n);
  if (has_i) c.intensity.resize(n);
  if (has_n) c.normals.assign(n, Eigen::Vector3f::Zero());

  // value(point k, field i, element 0) from a byte pointer
  auto store = [&](std::size_t k, std::size_t i, const std::uint8_t* p) {
    const PcdField& f = fields[i];
    const int r = pcd_role(f.name);
    if (r == -2) return;
    if (r == 3) {
      const std::uint32_t v = packed_rgb(p, f);
      c.colors[k] = Rgb{static_cast<std::uint8_t>((v >> 16) & 0xff), static_cast<std::uint8_t>((v >> 8) & 0xff),
                        static_cast<std::uint8_t>(v & 0xff)};
      return;
    }
    const double v = pcd_value(p, f);
    if (r >= 0 && r <= 2) c.points[k][r] = v;
    else if (r == 6) c.intensity[k] = static_cast<float>(v);
    else if (r >= 7) c.normals[k][r - 7] = static_cast<float>(v);
    else scalar[i]->at(k) = static_cast<float>(v);
  };

  const auto* bytes = reinterpret_cast<const std::uint8_t*>(data.data());
  if (encoding == "ascii") {
    std::vector<std::string_view> tokens;
    std::size_t k = 0;
    const std::string_view view(data);
    std::uint8_t buf[8];
    std::size_t values_per_point = 0;
    for (const auto& f : fields) values_per_point += static_cast<std::size_t>(f.count);
    while (pos < data.size() && k < n) {
      std::size_t end = view.find('\n', pos);
      if (end == std::string_view::npos) end = view.size();
      const std::string_view line = view.substr(pos, end - pos);
      pos = end + 1;
      ++line_no;
      split_tokens(line, tokens);
      if (tokens.empty()) continue;
      std::size_t t = 0;
      for (std::size_t i = 0; i < fields.size(); ++i) {
        const auto& f = fields[i];
        for (int e = 0; e < f.count; ++e, ++t) {
          if (t >= tokens.size()) return bad(line_no, fmt::format("expected {} values, got {}", values_per_point, tokens.size()));
          if (e > 0) continue;  // multi-element fields keep their first element
          double v = 0;
          if (!parse_double(tokens[t], v)) return bad(line_no, fmt::format("'{}' is not a number", std::string(tokens[t])));
          if (f.type != 'F') {
            // An integer field's value must fit its type (a cast of -3 to U2, or of NaN, is undefined;
            // found by tests/fuzz, regressions/pcd/).
            const int bits = 8 * f.size;
            const double lo = f.type == 'U' ? 0.0 : -std::ldexp(1.0, bits - 1);
            const double hi = f.type == 'U' ? std::ldexp(1.0, bits) : std::ldexp(1.0, bits - 1);
            if (!(v > lo - 1.0 && v < hi)) {
              return bad(line_no, fmt::format("'{}' does not fit field '{}' ({} {})", std::string(tokens[t]), f.name, f.type, f.size));
            }
          }
          // Re-encode the value in the field's binary type so that one store() serves all encodings.
          if (f.type == 'F' && f.size == 4) { const float x = static_cast<float>(v); std::memcpy(buf, &x, 4); }
          else if (f.type == 'F') std::memcpy(buf, &v, 8);
          else if (f.type == 'U' && f.size == 4) { const auto x = static_cast<std::uint32_t>(v); std::memcpy(buf, &x, 4); }
          else if (f.type == 'U' && f.size == 2) { const auto x = static_cast<std::uint16_t>(v); std::memcpy(buf, &x, 2); }
          else if (f.type == 'U' && f.size == 1) buf[0] = static_cast<std::uint8_t>(v);
          else if (f.type == 'U') { const auto x = static_cast<std::uint64_t>(v); std::memcpy(buf, &x, 8); }
          else if (f.size == 4) { const auto x = static_cast<std::int32_t>(v); std::memcpy(buf, &x, 4); }
          else if (f.size == 2) { const auto x = static_cast<std::int16_t>(v); std::memcpy(buf, &x, 2); }
          else if (f.size == 1) { const auto x = static_cast<std::int8_t>(v); std::memcpy(buf, &x, 1); }
          else { const auto x = static_cast<std::int64_t>(v); std::memcpy(buf, &x, 8); }
          store(k, i, buf);
        }
      }
      ++k;
    }
    if (k != n) return bad(0, fmt::format("the header declares {} points, the data holds {}", n, k));
  } else if (encoding == "binary") {
    if (pos + n * row > data.size()) {
      return bad(0, fmt::format("binary data holds {} bytes, {} points of {} bytes need {} (truncated?)", data.size() - std::min(pos, data.size()),
                                n, row, n * row));
    }
    for (std::size_t k = 0; k < n; ++k) {
      const std::uint8_t* r = bytes + pos + k * row;
      for (std::size_t i = 0; i < fields.size(); ++i) store(k, i, r + fields[i].offset);
    }
  } else {
    if (pos + 8 > data.size()) return bad(0, "binary_compressed data lacks its size header");
    std::uint32_t compressed = 0, uncompressed = 0;
    std::memcpy(&compressed, bytes + pos, 4);
    std::memcpy(&uncompressed, bytes + pos + 4, 4);
    if (pos + 8 + compressed > data.size()) return bad(0, fmt::format("binary_compressed data declares {} bytes, the file holds {}", compressed, data.size() - pos - 8));
    if (uncompressed != n * row) {
      return bad(0, fmt::format("binary_compressed data declares {} bytes uncompressed; {} points of {} bytes need {}", uncompressed, n, row, n * row));
    }
    auto raw = lzf_decompress({bytes + pos + 8, compressed}, uncompressed);
    if (!raw) return bad(0, raw.error().message);
    // Column-major: every point's first field, then every point's second field, ...
    std::size_t block = 0;
    for (std::size_t i = 0; i < fields.size(); ++i) {
      const std::size_t stride = static_cast<std::size_t>(fields[i].size) * static_cast<std::size_t>(fields[i].count);
      for (std::size_t k = 0; k < n; ++k) store(k, i, raw->data() + block + k * stride);
      block += stride * n;
    }
  }
  drop_non_finite(out);
  return out;
}

Result<void> write_pcd(const std::filesystem::path& file, const PointCloud& cloud, PcdEncoding encoding) {
  struct Column {
    std::string name;
    char type;
    std::function<void(std::size_t, std::uint8_t*)> put;
  };
  std::vector<Column> cols;
  for (int a = 0; a < 3; ++a) {
    cols.push_back({std::string(1, "xyz"[a]), 'F', [&, a](std::size_t k, std::uint8_t* o) {
                      const float v = static_cast<float>(cloud.points[k][a]);
                      std::memcpy(o, &v, 4);
                    }});
  }
  if (cloud.has_colors()) {
    cols.push_back({"rgb", 'U', [&](std::size_t k, std::uint8_t* o) {
                      const auto& c = cloud.colors[k];
                      const std::uint32_t v = (std::uint32_t{c[0]} << 16) | (std::uint32_t{c[1]} << 8) | c[2];
                      std::memcpy(o, &v, 4);
                    }});
  }
  if (cloud.has_intensity()) {
    cols.push_back({"intensity", 'F', [&](std::size_t k, std::uint8_t* o) { std::memcpy(o, &cloud.intensity[k], 4); }});
  }
  if (cloud.has_normals()) {
    for (int a = 0; a < 3; ++a) {
      cols.push_back({fmt::format("normal_{}", "xyz"[a]), 'F', [&, a](std::size_t k, std::uint8_t* o) {
                        const float v = cloud.normals[k][a];
                        std::memcpy(o, &v, 4);
                      }});
    }
  }
  for (const auto& [name, values] : cloud.scalars) {
    if (values.size() != cloud.size()) continue;
    const auto* v = &values;
    cols.push_back({name, 'F', [v](std::size_t k, std::uint8_t* o) { std::memcpy(o, &(*v)[k], 4); }});
  }
  const std::size_t n = cloud.size();
  std::string header = "# .PCD v0.7 - Point Cloud Data file format (written by lithoscan; unit: " + cloud.unit + ")\nVERSION 0.7\nFIELDS";
  for (const auto& c : cols) header += " " + c.name;
  header += "\nSIZE";
  for (std::size_t i = 0; i < cols.size(); ++i) header += " 4";
  header += "\nTYPE";
  for (const auto& c : cols) header += fmt::format(" {}", c.type);
  header += "\nCOUNT";
  for (std::size_t i = 0; i < cols.size(); ++i) header += " 1";
  header += fmt::format("\nWIDTH {}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {}\n", n, n,
                        encoding == PcdEncoding::ascii ? "ascii" : encoding == PcdEncoding::binary ? "binary" : "binary_compressed");
  std::string body;
  const std::size_t row = 4 * cols.size();
  if (encoding == PcdEncoding::ascii) {
    std::uint8_t b[4];
    for (std::size_t k = 0; k < n; ++k) {
      for (std::size_t i = 0; i < cols.size(); ++i) {
        cols[i].put(k, b);
        if (cols[i].type == 'U') {
          std::uint32_t v;
          std::memcpy(&v, b, 4);
          body += fmt::format("{}{}", i ? " " : "", v);
        } else {
          float v;
          std::memcpy(&v, b, 4);
          body += fmt::format("{}{:.9g}", i ? " " : "", v);
        }
      }
      body += '\n';
    }
  } else if (encoding == PcdEncoding::binary) {
    body.resize(n * row);
    auto* o = reinterpret_cast<std::uint8_t*>(body.data());
    for (std::size_t k = 0; k < n; ++k) {
      for (std::size_t i = 0; i < cols.size(); ++i) cols[i].put(k, o + k * row + 4 * i);
    }
  } else {
    std::vector<std::uint8_t> raw(n * row);
    for (std::size_t i = 0; i < cols.size(); ++i) {
      for (std::size_t k = 0; k < n; ++k) cols[i].put(k, raw.data() + i * 4 * n + 4 * k);
    }
    const auto packed = lzf_compress(raw);
    const auto cs = static_cast<std::uint32_t>(packed.size());
    const auto us = static_cast<std::uint32_t>(raw.size());
    body.resize(8);
    std::memcpy(body.data(), &cs, 4);
    std::memcpy(body.data() + 4, &us, 4);
    body.append(reinterpret_cast<const char*>(packed.data()), packed.size());
  }
  return write_file_atomic(file, header + body);
}

// ---------------------------------------------------------------------------------------------------

Result<LoadedCloud> read_point_cloud(const std::filesystem::path& file, const CloudReadOptions& options) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return fail(Errc::not_found, "{}: no such file", file.string());
  if (std::filesystem::is_directory(file, ec)) return fail(Errc::invalid_argument, "{}: is a folder, not a point cloud file", file.string());
  const std::string ext = lower(file.extension().string());
  Result<LoadedCloud> r = fail(Errc::internal, "unreachable");
  if (ext == ".ply") {
    auto ply = read_ply(file);
    if (!ply) return fail(ply.error());
    LoadedCloud out;
    out.format = "ply/" + ply->format;
    out.comments = ply->comments;
    const bool unit_given = std::any_of(ply->comments.begin(), ply->comments.end(), [](const std::string& c) { return c.rfind("unit", 0) == 0; });
    out.cloud = std::move(ply->vertices);
    if (!unit_given) out.cloud.unit = options.default_unit;
    drop_non_finite(out);
    return out;
  }
  if (ext == ".las" || ext == ".laz") return read_las(file);
  if (ext == ".e57") return read_e57(file);
  if (ext == ".pcd") r = read_pcd(file);
  else if (ext == ".xyz" || ext == ".pts" || ext == ".txt" || ext == ".csv" || ext == ".asc") r = read_xyz(file);
  else {
    return fail(Errc::invalid_argument, "{}: unknown point cloud format '{}' (supported: .ply, .pcd, .las, .laz, .e57, .xyz, .pts, .txt, .csv, .asc)",
                file.string(), ext.empty() ? std::string("no extension") : ext);
  }
  if (r) r->cloud.unit = options.default_unit;
  return r;
}

}  // namespace lithoscan::formats
