# SPDX-License-Identifier: GPL-3.0-or-later
# simulators/modbus_controller: a libmodbus server with the register map of protocols/modbus (needs libmodbus).
lithoscan_module(sim_modbus_controller
  SOURCES src/controller.cpp
  PUBLIC_DEPS lithoscan::modbus_map
  PRIVATE_DEPS PkgConfig::LIBMODBUS)
add_executable(lithoscan-modbus-sim src/main.cpp)
target_link_libraries(lithoscan-modbus-sim PRIVATE lithoscan::sim_modbus_controller CLI11::CLI11)
lithoscan_target_warnings(lithoscan-modbus-sim)
