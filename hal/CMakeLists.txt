# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_module(hal
  SOURCES src/property.cpp src/device.cpp src/roles.cpp src/camera.cpp src/optics.cpp src/registry.cpp src/microscope.cpp src/laser_scanner.cpp src/stage_calibration.cpp
  PUBLIC_DEPS lithoscan::core)
