# SPDX-License-Identifier: GPL-3.0-or-later
# drivers/modbus: register-mapped controllers over Modbus TCP/RTU through libmodbus (libmodbus-dev).
# The register map (lithoscan::modbus_map) is in protocols/modbus, shared with simulators/modbus_controller.
lithoscan_module(drv_modbus
  SOURCES src/link.cpp src/backend.cpp
  PUBLIC_DEPS lithoscan::hal lithoscan::modbus_map
  PRIVATE_DEPS PkgConfig::LIBMODBUS)
lithoscan_register_backend(lithoscan_drv_modbus register_modbus)
