# SPDX-License-Identifier: GPL-3.0-or-later
# drivers/apt: a Thorlabs APT xy stage, two single-axis motor controllers on serial ports (issue 21).
# The serial transport is drivers/usb's, the APT codec protocols/apt's (shared with simulators/apt_controller).
lithoscan_module(drv_apt
  SOURCES src/apt_axis.cpp src/apt_stage.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::apt_protocol lithoscan::drv_usb)
lithoscan_register_backend(lithoscan_drv_apt register_apt_stage)
