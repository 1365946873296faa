# SPDX-License-Identifier: GPL-3.0-or-later
# drivers/udp_lidar: Velodyne VLP-16 data packets over UDP as a hal::LaserScanner (sockets only).
# The packet format (lithoscan::vlp16_format) is in protocols/vlp16, shared with simulators/vlp16.
lithoscan_module(drv_udp_lidar
  SOURCES src/vlp16_scanner.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::vlp16_format)
lithoscan_register_backend(lithoscan_drv_udp_lidar register_udp_lidar)
