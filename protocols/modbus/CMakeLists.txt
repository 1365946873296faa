# SPDX-License-Identifier: GPL-3.0-or-later
# protocols/modbus: the YAML register map of a Modbus controller and its conversions (no I/O, no libmodbus).
lithoscan_module(modbus_map
  SOURCES src/register_map.cpp
  PUBLIC_DEPS lithoscan::core)
