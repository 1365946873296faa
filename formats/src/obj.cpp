// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/obj.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <string_view>
#include <vector>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"

namespace lithoscan::formats {
namespace {

std::vector<std::string_view> split_ws(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    const std::size_t b = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > b) out.push_back(line.substr(b, i - b));
  }
  return out;
}

bool to_double(std::string_view s, double& v) {
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  return r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(v);
}

}  // namespace

Result<TriangleMesh> read_obj(const std::filesystem::path& file) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) return fail(Errc::not_found, "{}: no such file", file.string());
  auto text = read_file(file);
  if (!text) return fail(text.error());
  TriangleMesh mesh;
  mesh.unit = "m";
  std::vector<Rgb> colours;
  bool all_coloured = true;
  std::string_view rest(*text);
  int number = 0;
  auto bad = [&](const std::string& what) { return fail(Errc::parse_error, "{}:{}: {}", file.string(), number, what); };
  while (!rest.empty()) {
    ++number;
    const std::size_t nl = rest.find('\n');
    std::string_view line = rest.substr(0, nl);
    rest = nl == std::string_view::npos ? std::string_view{} : rest.substr(nl + 1);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    const auto tok = split_ws(line);
    if (tok.empty() || tok[0][0] == '#') continue;
    if (tok[0] == "v") {
      if (tok.size() != 4 && tok.size() != 7 && tok.size() != 5) return bad("a vertex needs x y z (and optionally r g b)");
      double v[6] = {0, 0, 0, 0, 0, 0};
      const std::size_t n = tok.size() == 5 ? 3 : tok.size() - 1;  // x y z w: w ignored
      for (std::size_t k = 0; k < n; ++k) {
        if (!to_double(tok[k + 1], v[k])) return bad(fmt::format("'{}' is not a finite number", tok[k + 1]));
      }
      mesh.vertices.emplace_back(v[0], v[1], v[2]);
      if (n == 6) {
        const bool unit = v[3] <= 1.0 && v[4] <= 1.0 && v[5] <= 1.0;
        Rgb c{};
        for (int k = 0; k < 3; ++k) {
          const double x = unit ? v[3 + k] * 255.0 : v[3 + k];
          c[static_cast<std::size_t>(k)] = static_cast<std::uint8_t>(std::lround(std::clamp(x, 0.0, 255.0)));
        }
        colours.push_back(c);
      } else {
        all_coloured = false;
      }
    } else if (tok[0] == "f") {
      if (tok.size() < 4) return bad("a face needs at least three vertices");
      std::vector<std::uint32_t> idx;
      for (std::size_t k = 1; k < tok.size(); ++k) {
        const std::string_view ref = tok[k].substr(0, tok[k].find('/'));
        long long i = 0;
        const auto r = std::from_chars(ref.data(), ref.data() + ref.size(), i);
        if (r.ec != std::errc() || r.ptr != ref.data() + ref.size() || i == 0) return bad(fmt::format("'{}' is not a vertex index", tok[k]));
        const long long n = static_cast<long long>(mesh.vertices.size());
        const long long zero_based = i > 0 ? i - 1 : n + i;
        if (zero_based < 0 || zero_based >= n) return bad(fmt::format("vertex {} does not exist (there are {} so far)", i, n));
        idx.push_back(static_cast<std::uint32_t>(zero_based));
      }
      for (std::size_t k = 1; k + 1 < idx.size(); ++k) mesh.faces.push_back({idx[0], idx[k], idx[k + 1]});
    }
  }
  if (all_coloured && colours.size() == mesh.vertices.size()) mesh.colors = std::move(colours);
  return mesh;
}

}  // namespace lithoscan::formats
