# SPDX-License-Identifier: GPL-3.0-or-later
# Simulated laser scanner scenes. sim_slope: the rock-slope scene (a ScanScene) with ground-truth traces;
# its header sits in src/ (the scene factory and the tests include it from there).
lithoscan_module(sim_slope
  SOURCES src/slope_scene.cpp
  PUBLIC_DEPS lithoscan::core Eigen3::Eigen
  PRIVATE_DEPS lithoscan::formats nlohmann_json::nlohmann_json fmt::fmt)
target_include_directories(lithoscan_sim_slope PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/src")
