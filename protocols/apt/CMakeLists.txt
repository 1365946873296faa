# SPDX-License-Identifier: GPL-3.0-or-later
# protocols/apt: the Thorlabs APT host-controller messages and the FTDI bulk-IN framing (no I/O).
lithoscan_module(apt_protocol
  SOURCES src/apt_protocol.cpp
  PUBLIC_DEPS lithoscan::core)
