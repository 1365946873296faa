# SPDX-License-Identifier: GPL-3.0-or-later
# protocols/vlp16: the Velodyne VLP-16 data packet decoder (no I/O).
lithoscan_module(vlp16_format
  SOURCES src/vlp16.cpp
  PUBLIC_DEPS lithoscan::core)
