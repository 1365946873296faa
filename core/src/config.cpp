// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/config.hpp"
#include "lithoscan/core/text.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>

#include <fmt/ranges.h>
#include <yaml-cpp/yaml.h>

namespace lithoscan {
namespace {

std::string scalar_text(const YAML::Node& n) {
  if (n.IsScalar()) return n.Scalar();
  if (n.IsMap()) return "a map";
  if (n.IsSequence()) return "a list";
  return "nothing";
}

}  // namespace

struct ConfigNode::Node {
  YAML::Node node;
  YAML::Mark parent_mark = YAML::Mark::null_mark();
};

ConfigNode::ConfigNode() : node_(std::make_shared<Node>()) {}

ConfigNode::ConfigNode(YAML::Node node, std::shared_ptr<const std::string> source, std::string path)
    : node_(std::make_shared<Node>(Node{std::move(node), YAML::Mark::null_mark()})),
      source_(std::move(source)),
      path_(std::move(path)) {}

bool ConfigNode::defined() const noexcept { return node_->node.IsDefined() && !node_->node.IsNull(); }
bool ConfigNode::is_map() const noexcept { return node_->node.IsMap(); }
bool ConfigNode::is_sequence() const noexcept { return node_->node.IsSequence(); }
bool ConfigNode::is_scalar() const noexcept { return node_->node.IsScalar(); }
std::size_t ConfigNode::size() const noexcept { return node_->node.size(); }
const YAML::Node& ConfigNode::yaml() const noexcept { return node_->node; }

int ConfigNode::line() const noexcept {
  YAML::Mark m = YAML::Mark::null_mark();
  if (node_->node.IsDefined()) m = node_->node.Mark();
  if (m.is_null()) m = node_->parent_mark;
  return m.is_null() ? 0 : m.line + 1;
}

std::string ConfigNode::where() const {
  const int l = line();
  const std::string key = path_.empty() ? std::string("(top level)") : path_;
  if (l > 0) return fmt::format("{}:{}: {}", *source_, l, key);
  return fmt::format("{}: {}", *source_, key);
}

Error ConfigNode::error(Errc code, std::string_view message) const {
  return Error{code, fmt::format("{}: {}", where(), message)};
}

bool ConfigNode::has(std::string_view key) const {
  if (!yaml().IsMap()) return false;
  const auto c = yaml()[std::string(key)];
  return c.IsDefined() && !c.IsNull();
}

std::vector<std::string> ConfigNode::keys() const {
  std::vector<std::string> out;
  if (!yaml().IsMap()) return out;
  for (const auto& kv : yaml()) out.push_back(kv.first.Scalar());
  return out;
}

Result<ConfigNode> ConfigNode::child(std::string_view key) const {
  const std::string child_path = path_.empty() ? std::string(key) : fmt::format("{}.{}", path_, key);
  if (!yaml().IsMap()) {
    if (!defined()) return fail(error(Errc::parse_error, fmt::format("missing section (needs key '{}')", key)));
    return fail(error(Errc::parse_error, fmt::format("expected a map with key '{}', got {}", key, scalar_text(yaml()))));
  }
  auto c = yaml()[std::string(key)];
  if (!c.IsDefined() || c.IsNull()) {
    return fail(error(Errc::parse_error, fmt::format("missing key '{}'", key)));
  }
  ConfigNode out(c, source_, child_path);
  out.node_->parent_mark = yaml().Mark();
  return out;
}

std::optional<ConfigNode> ConfigNode::optional_child(std::string_view key) const {
  if (!has(key)) return std::nullopt;
  ConfigNode out(yaml()[std::string(key)], source_, path_.empty() ? std::string(key) : fmt::format("{}.{}", path_, key));
  out.node_->parent_mark = yaml().Mark();
  return out;
}

ConfigNode ConfigNode::element(std::size_t index) const {
  ConfigNode out(yaml()[index], source_, fmt::format("{}[{}]", path_, index));
  out.node_->parent_mark = yaml().Mark();
  return out;
}

Result<std::vector<ConfigNode>> ConfigNode::elements() const {
  if (!yaml().IsSequence()) return fail(error(Errc::parse_error, fmt::format("expected a list, got {}", scalar_text(yaml()))));
  std::vector<ConfigNode> out;
  out.reserve(yaml().size());
  for (std::size_t i = 0; i < yaml().size(); ++i) out.push_back(element(i));
  return out;
}

template <>
Result<std::string> ConfigNode::as<std::string>() const {
  if (!yaml().IsScalar()) return fail(error(Errc::parse_error, fmt::format("expected text, got {}", scalar_text(yaml()))));
  return yaml().Scalar();
}

template <>
Result<bool> ConfigNode::as<bool>() const {
  bool v = false;
  if (!yaml().IsScalar() || !YAML::convert<bool>::decode(yaml(), v)) {
    return fail(error(Errc::parse_error, fmt::format("expected true or false, got '{}'", scalar_text(yaml()))));
  }
  return v;
}

template <>
Result<double> ConfigNode::as<double>() const {
  double v = 0;
  if (!yaml().IsScalar() || !YAML::convert<double>::decode(yaml(), v)) {
    return fail(error(Errc::parse_error, fmt::format("expected a number, got '{}'", scalar_text(yaml()))));
  }
  if (!std::isfinite(v)) {
    return fail(error(Errc::parse_error, fmt::format("expected a finite number, got '{}'", scalar_text(yaml()))));
  }
  return v;
}

template <>
Result<std::int64_t> ConfigNode::as<std::int64_t>() const {
  long long v = 0;
  if (!yaml().IsScalar() || !YAML::convert<long long>::decode(yaml(), v)) {
    return fail(error(Errc::parse_error, fmt::format("expected a whole number, got '{}'", scalar_text(yaml()))));
  }
  return static_cast<std::int64_t>(v);
}

template <>
Result<int> ConfigNode::as<int>() const {
  auto v = as<std::int64_t>();
  if (!v) return std::unexpected(v.error());
  if (*v < std::numeric_limits<int>::min() || *v > std::numeric_limits<int>::max()) {
    return fail(error(Errc::parse_error, fmt::format("{} is out of range", *v)));
  }
  return static_cast<int>(*v);
}

template <>
Result<std::uint32_t> ConfigNode::as<std::uint32_t>() const {
  auto v = as<std::int64_t>();
  if (!v) return std::unexpected(v.error());
  if (*v < 0 || *v > std::numeric_limits<std::uint32_t>::max()) {
    return fail(error(Errc::parse_error, fmt::format("{} is out of range (0 to {})", *v,
                                                     std::numeric_limits<std::uint32_t>::max())));
  }
  return static_cast<std::uint32_t>(*v);
}

template <class T>
Result<std::vector<T>> ConfigNode::as_list() const {
  std::vector<T> out;
  if (yaml().IsScalar()) {
    auto v = as<T>();
    if (!v) return std::unexpected(v.error());
    out.push_back(*v);
    return out;
  }
  auto items = elements();
  if (!items) return std::unexpected(items.error());
  for (const auto& item : *items) {
    auto v = item.as<T>();
    if (!v) return std::unexpected(v.error());
    out.push_back(*v);
  }
  return out;
}

template Result<std::vector<std::string>> ConfigNode::as_list<std::string>() const;
template Result<std::vector<double>> ConfigNode::as_list<double>() const;
template Result<std::vector<int>> ConfigNode::as_list<int>() const;
template Result<std::vector<std::int64_t>> ConfigNode::as_list<std::int64_t>() const;

Result<void> ConfigNode::check_keys(std::initializer_list<std::string_view> known) const {
  std::vector<std::string> k(known.begin(), known.end());
  return check_keys(k);
}

Result<void> ConfigNode::check_keys(const std::vector<std::string>& known) const {
  if (!yaml().IsMap()) return {};
  for (const auto& kv : yaml()) {
    const std::string key = kv.first.Scalar();
    bool ok = false;
    for (const auto& k : known) ok = ok || k == key;
    if (!ok) {
      ConfigNode at(kv.first, source_, path_.empty() ? key : fmt::format("{}.{}", path_, key));
      return fail(at.error(Errc::parse_error, fmt::format("unknown key (known keys: {})", fmt::join(known, ", "))));
    }
  }
  return {};
}

std::optional<std::size_t> first_invalid_utf8(std::string_view text) {
  const auto* b = reinterpret_cast<const unsigned char*>(text.data());
  const std::size_t n = text.size();
  std::size_t i = 0;
  while (i < n) {
    const unsigned c = b[i];
    if (c < 0x80) {
      ++i;
      continue;
    }
    std::size_t len = 0;
    unsigned lo = 0x80, hi = 0xBF;  // the allowed range of the second byte
    if (c >= 0xC2 && c <= 0xDF) {
      len = 2;
    } else if (c >= 0xE0 && c <= 0xEF) {
      len = 3;
      if (c == 0xE0) lo = 0xA0;  // overlong
      if (c == 0xED) hi = 0x9F;  // surrogates
    } else if (c >= 0xF0 && c <= 0xF4) {
      len = 4;
      if (c == 0xF0) lo = 0x90;  // overlong
      if (c == 0xF4) hi = 0x8F;  // above U+10FFFF
    } else {
      return i;
    }
    if (i + len > n || b[i + 1] < lo || b[i + 1] > hi) return i;
    for (std::size_t k = 2; k < len; ++k) {
      if (b[i + k] < 0x80 || b[i + k] > 0xBF) return i;
    }
    i += len;
  }
  return std::nullopt;
}

Result<ConfigNode> parse_config(std::string_view text, std::string_view source_name) {
  auto source = std::make_shared<const std::string>(source_name);
  if (auto bad = first_invalid_utf8(text)) {
    const auto before = text.substr(0, *bad);
    const auto line = std::count(before.begin(), before.end(), '\n') + 1;
    const auto column = *bad - (before.rfind('\n') == std::string_view::npos ? 0 : before.rfind('\n') + 1) + 1;
    return fail(Errc::parse_error, "{}:{}:{}: not UTF-8 (byte 0x{:02X} at offset {})", source_name, line, column,
                static_cast<unsigned char>(text[*bad]), *bad);
  }
  try {
    YAML::Node root = YAML::Load(std::string(text));
    return ConfigNode(root, source, "");
  } catch (const YAML::Exception& e) {
    const int line = e.mark.is_null() ? 0 : e.mark.line + 1;
    const int column = e.mark.is_null() ? 0 : e.mark.column + 1;
    return fail(Errc::parse_error, "{}:{}:{}: malformed YAML: {}", source_name, line, column, e.msg);
  }
}

Result<ConfigNode> load_config_file(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return fail(Errc::not_found, "{}: cannot open the file", file.string());
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return fail(Errc::io_error, "{}: read failed", file.string());
  return parse_config(text.str(), file.string());
}

Result<void> read_ranged(const ConfigNode& node, std::initializer_list<RangedKey> keys) {
  for (const auto& k : keys) {
    auto c = node.optional_child(k.name);
    if (!c) continue;
    auto v = c->as<double>();
    if (!v) return fail(v.error());
    if (*v < k.lo || *v > k.hi) return fail(c->error(Errc::invalid_argument, fmt::format("{} is out of range ({} to {})", *v, k.lo, k.hi)));
    *k.target = *v;
  }
  return {};
}

}  // namespace lithoscan
