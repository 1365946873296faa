// SPDX-License-Identifier: GPL-3.0-or-later
// YAML configuration (instrument profiles, plans, designs) with errors that name the file, the line
// and the key: "plan.yaml:7: zstack.step_um: expected a number, got 'fast'". Plans submitted to the
// daemon as JSON go through the same reader (JSON is valid YAML flow syntax).
// ConfigNode is a cheap handle (it shares the parsed document); not thread-safe to mutate, safe to read.
#pragma once

#include <cstdint>
#include <filesystem>
#include <initializer_list>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "lithoscan/core/error.hpp"

// yaml-cpp stays out of this header (it reaches most translation units): only config.cpp includes it.
namespace YAML {
class Node;
}  // namespace YAML

namespace lithoscan {

class ConfigNode {
 public:
  ConfigNode();
  ConfigNode(YAML::Node node, std::shared_ptr<const std::string> source, std::string path);

  // "plan.yaml:7: zstack.step_um" (line is 1-based; omitted when unknown).
  [[nodiscard]] std::string where() const;
  [[nodiscard]] const std::string& path() const noexcept { return path_; }
  [[nodiscard]] const std::string& source() const noexcept { return *source_; }
  [[nodiscard]] int line() const noexcept;  // 1-based, 0 when unknown

  [[nodiscard]] bool defined() const noexcept;
  [[nodiscard]] bool is_map() const noexcept;
  [[nodiscard]] bool is_sequence() const noexcept;
  [[nodiscard]] bool is_scalar() const noexcept;
  [[nodiscard]] bool has(std::string_view key) const;
  [[nodiscard]] std::size_t size() const noexcept;
  [[nodiscard]] std::vector<std::string> keys() const;

  // Children. A missing required key is an error naming the parent's line.
  [[nodiscard]] Result<ConfigNode> child(std::string_view key) const;
  [[nodiscard]] std::optional<ConfigNode> optional_child(std::string_view key) const;
  [[nodiscard]] ConfigNode element(std::size_t index) const;  // sequences
  [[nodiscard]] Result<std::vector<ConfigNode>> elements() const;  // fails unless a sequence

  // Scalars. T: bool, int, std::int64_t, std::uint32_t, double (finite only), std::string.
  template <class T>
  [[nodiscard]] Result<T> as() const;
  template <class T>
  [[nodiscard]] Result<T> get(std::string_view key) const {
    auto c = child(key);
    if (!c) return std::unexpected(c.error());
    return c->as<T>();
  }
  template <class T>
  [[nodiscard]] Result<T> get_or(std::string_view key, T fallback) const {
    auto c = optional_child(key);
    if (!c) return fallback;
    return c->as<T>();
  }
  // A scalar or a sequence of scalars (a lone scalar is a one-element list).
  template <class T>
  [[nodiscard]] Result<std::vector<T>> as_list() const;

  // Fails on the first key not in `known`, listing the known ones.
  [[nodiscard]] Result<void> check_keys(std::initializer_list<std::string_view> known) const;
  [[nodiscard]] Result<void> check_keys(const std::vector<std::string>& known) const;

  // An error located at this node.
  [[nodiscard]] Error error(Errc code, std::string_view message) const;

  [[nodiscard]] const YAML::Node& yaml() const noexcept;

 private:
  struct Node;  // the yaml-cpp node and its parent's mark (config.cpp), shared by copies
  std::shared_ptr<Node> node_;
  std::shared_ptr<const std::string> source_ = std::make_shared<const std::string>("<config>");
  std::string path_;
};

template <> Result<std::string> ConfigNode::as<std::string>() const;
template <> Result<bool> ConfigNode::as<bool>() const;
template <> Result<double> ConfigNode::as<double>() const;
template <> Result<std::int64_t> ConfigNode::as<std::int64_t>() const;
template <> Result<int> ConfigNode::as<int>() const;
template <> Result<std::uint32_t> ConfigNode::as<std::uint32_t>() const;
extern template Result<std::vector<std::string>> ConfigNode::as_list<std::string>() const;
extern template Result<std::vector<double>> ConfigNode::as_list<double>() const;
extern template Result<std::vector<int>> ConfigNode::as_list<int>() const;
extern template Result<std::vector<std::int64_t>> ConfigNode::as_list<std::int64_t>() const;

// Optional numeric keys with limits, read in one go: each key present is read into its target and must
// lie in [lo, hi] ("slope.yaml:4: width_m: 900 is out of range (0.5 to 500)"); absent keys keep the target.
struct RangedKey {
  std::string_view name;
  double* target;
  double lo, hi;
};
Result<void> read_ranged(const ConfigNode& node, std::initializer_list<RangedKey> keys);

// Parses a YAML (or JSON) file; a syntax error names the file, line and column.
Result<ConfigNode> load_config_file(const std::filesystem::path& file);
// Parses text; `source_name` appears in messages in place of a file name.
Result<ConfigNode> parse_config(std::string_view text, std::string_view source_name);

}  // namespace lithoscan
