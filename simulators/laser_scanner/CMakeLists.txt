# SPDX-License-Identifier: GPL-3.0-or-later
# Simulated laser scanning: scenes (scene_factory.cpp maps `scene: {type: ...}` to one), the
# sim-laser-scanner back end that casts rays into them, and the replay back end for recorded clouds.
lithoscan_module(sim_laser_scanner
  SOURCES src/scene_factory.cpp src/tunnel_scene.cpp src/primitives.cpp src/backend.cpp src/replay.cpp src/stations.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::models
  PRIVATE_DEPS lithoscan::formats lithoscan::sim_slope nlohmann_json::nlohmann_json)
lithoscan_register_backend(lithoscan_sim_laser_scanner register_sim_laser_scanner)
lithoscan_register_backend(lithoscan_sim_laser_scanner register_replay_scanner)

# Simulated laser scanner scenes. sim_slope: the rock-slope scene (a ScanScene) with ground-truth traces;
# its header sits in src/ (the scene factory and the tests include it from there).
lithoscan_module(sim_slope
  SOURCES src/slope_scene.cpp
  PUBLIC_DEPS lithoscan::core lithoscan::models Eigen3::Eigen
  PRIVATE_DEPS lithoscan::formats nlohmann_json::nlohmann_json fmt::fmt)
target_include_directories(lithoscan_sim_slope PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/src")

# GCC 12 bug 105329: at -O3 it reports `cloud.unit = "m"` (std::string's inlined memcpy) as overlapping
# by ~2^63 bytes, a false positive; which translation units it hits depends on what else they include
# (these two since yaml-cpp left core/config.hpp). LithoscanWarnings.cmake turns it off under the sanitizers.
set_source_files_properties(src/backend.cpp src/slope_scene.cpp PROPERTIES COMPILE_OPTIONS "-Wno-restrict")
