# SPDX-License-Identifier: GPL-3.0-or-later
# Project-wide options (all prefixed LITHOSCAN_).
option(LITHOSCAN_WERROR "Treat warnings as errors on Lithoscan's own targets" ON)
option(LITHOSCAN_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(LITHOSCAN_BUILD_BENCHMARKS "Build the benchmarks in bench/" ON)
option(LITHOSCAN_UNIT_TESTS_ONLY "Build only the unit tests and the modules they need (sanitizer CI job)" OFF)
# Unity builds: each target's sources compiled a few at a time in one translation unit, so the heavy
# headers (CLI11, nlohmann/json, Eigen, spdlog, gtest) are parsed once a batch instead of once a file
# (docs/build.md, "Build time"). A source that cannot share a unit sets SKIP_UNITY_BUILD_INCLUSION.
option(LITHOSCAN_UNITY_BUILD "Compile each target's sources in batches (unity build)" ON)
set(LITHOSCAN_UNITY_BATCH 8 CACHE STRING "Sources per unity translation unit")
if(LITHOSCAN_UNITY_BUILD)
  set(CMAKE_UNITY_BUILD ON)
  set(CMAKE_UNITY_BUILD_BATCH_SIZE ${LITHOSCAN_UNITY_BATCH})
endif()

find_program(LITHOSCAN_CCACHE ccache)
if(LITHOSCAN_CCACHE AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_C_COMPILER_LAUNCHER "${LITHOSCAN_CCACHE}")
  set(CMAKE_CXX_COMPILER_LAUNCHER "${LITHOSCAN_CCACHE}")
endif()

set(LITHOSCAN_ENABLED_DRIVERS "" CACHE INTERNAL "")
set(LITHOSCAN_BACKEND_REGISTRARS "" CACHE INTERNAL "")

# lithoscan_register_backend(<target> <function>): <function> is `void fn(lithoscan::hal::Registry&)`
# in namespace lithoscan::backends, defined by <target>; the backends library calls every one.
function(lithoscan_register_backend target function)
  set(LITHOSCAN_BACKEND_REGISTRARS "${LITHOSCAN_BACKEND_REGISTRARS};${target}:${function}" CACHE INTERNAL "")
endfunction()
