// SPDX-License-Identifier: GPL-3.0-or-later
// Memory budget checks of the trace pipeline (memory.cpp).
#pragma once

#include <cstdint>
#include <string>

#include "lithoscan/core/error.hpp"

namespace lithoscan::processing::traces {

// Fails with invalid_argument when `bytes` exceed `limit` (0: three quarters of the available memory).
Result<void> check_memory(std::uint64_t bytes, std::uint64_t limit, const std::string& what);

}  // namespace lithoscan::processing::traces
