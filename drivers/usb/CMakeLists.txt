# SPDX-License-Identifier: GPL-3.0-or-later
# drivers/usb: the Thorlabs APT focus drive over the FTDI bulk interface (libusb-1.0-0-dev) or serial.
# The APT framing (lithoscan::apt_protocol) is in protocols/apt, shared with simulators/apt_controller.
lithoscan_module(drv_usb
  SOURCES src/serial.cpp src/usb.cpp src/apt_focus.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::apt_protocol
  PRIVATE_DEPS PkgConfig::LIBUSB)
lithoscan_register_backend(lithoscan_drv_usb register_apt)
