# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::models: the domain models shared by simulators and processing, so that a simulator's ground
# truth and the measurement against it share one definition: the tunnel design (axis, profile), the
# analytic pore model and discontinuity orientations and spacing.
lithoscan_module(models
  SOURCES src/tunnel_design.cpp src/pore_model.cpp src/discontinuity.cpp src/station_poses.cpp
  PUBLIC_DEPS lithoscan::core Eigen3::Eigen
  PRIVATE_DEPS nlohmann_json::nlohmann_json)
# Tunnel axes from LandXML alignments, parsed with pugixml.
find_package(pugixml REQUIRED)
target_sources(lithoscan_models PRIVATE src/landxml.cpp)
target_link_libraries(lithoscan_models PRIVATE pugixml::pugixml)
