# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_module(acquisition
  SOURCES src/plan.cpp src/documents.cpp src/engine.cpp src/laser_scan.cpp src/laser_scan_plan.cpp src/run_control.cpp src/live.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::formats nlohmann_json::nlohmann_json)

# The built-in simulated profile, compiled from config/sim-confocal.yaml so that the two never differ.
file(READ "${PROJECT_SOURCE_DIR}/config/sim-confocal.yaml" LITHOSCAN_SIM_CONFOCAL_PROFILE)
configure_file(builtin_profile.cpp.in "${CMAKE_CURRENT_BINARY_DIR}/builtin_profile.cpp" @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/config/sim-confocal.yaml")
target_sources(lithoscan_acquisition PRIVATE src/instrument.cpp "${CMAKE_CURRENT_BINARY_DIR}/builtin_profile.cpp")
