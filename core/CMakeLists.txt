# SPDX-License-Identifier: GPL-3.0-or-later
configure_file(version.hpp.in "${CMAKE_CURRENT_BINARY_DIR}/generated/lithoscan/core/version.hpp" @ONLY)

lithoscan_module(core
  SOURCES src/error.cpp src/frame.cpp src/huge_pages.cpp src/log.cpp src/config.cpp src/files.cpp src/geometry.cpp src/step_spec.cpp src/process.cpp src/crash_point.cpp src/memory.cpp
  PUBLIC_DEPS fmt::fmt spdlog::spdlog Eigen3::Eigen Threads::Threads
  PRIVATE_DEPS yaml-cpp)
target_include_directories(lithoscan_core PUBLIC "${CMAKE_CURRENT_BINARY_DIR}/generated")
