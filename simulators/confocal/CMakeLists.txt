# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_module(sim_confocal
  SOURCES src/phantom.cpp src/imaging.cpp src/backend.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::models)
lithoscan_register_backend(lithoscan_sim_confocal register_sim_confocal)
