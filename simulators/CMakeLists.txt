# SPDX-License-Identifier: GPL-3.0-or-later
add_subdirectory(confocal)
add_subdirectory(laser_scanner)

# The protocol peers of the real drivers, built with their driver's option (cmake/LithoscanDrivers.cmake)
# as their tests and benchmarks are: they share only the codec in protocols/ with the driver, never its code.
if(LITHOSCAN_WITH_MODBUS)  # ON only when libmodbus is found: the simulator is a libmodbus server
  add_subdirectory(modbus_controller)
endif()
if(LITHOSCAN_WITH_USB)
  add_subdirectory(apt_controller)
endif()
if(LITHOSCAN_WITH_UDP_LIDAR)
  add_subdirectory(vlp16)
endif()
