# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::models: the domain models shared by simulators and processing, so that a simulator's ground
# truth and the measurement against it share one definition: the tunnel design (axis, profile) and the
# analytic pore model.
lithoscan_module(models
  SOURCES src/tunnel_design.cpp src/pore_model.cpp
  PUBLIC_DEPS lithoscan::core
  PRIVATE_DEPS nlohmann_json::nlohmann_json)
