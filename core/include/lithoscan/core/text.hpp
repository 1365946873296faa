// SPDX-License-Identifier: GPL-3.0-or-later
// Checks on text that comes from outside: plans, profiles, request bodies.
#pragma once

#include <cstddef>
#include <optional>
#include <string_view>

namespace lithoscan {

// The offset of the first byte of `text` that is not part of well-formed UTF-8 (RFC 3629: no overlong
// forms, no surrogates, nothing above U+10FFFF), or nullopt. Plans, profiles and request bodies are
// refused at that byte (parse_config, the API): a name kept and later written as JSON must be UTF-8.
std::optional<std::size_t> first_invalid_utf8(std::string_view text);

}  // namespace lithoscan
