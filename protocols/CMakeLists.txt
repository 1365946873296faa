# SPDX-License-Identifier: GPL-3.0-or-later
# Wire codecs shared by a driver and its simulator, one folder and one target each: pure functions and
# data, no I/O and no vendor library, so they are built whichever drivers are enabled. Their golden-byte
# tests against the published specs are in tests/hil (test_apt_protocol, test_modbus_map, test_vlp16_format).
add_subdirectory(apt)     # lithoscan::apt_protocol: drivers/usb, simulators/apt_controller
add_subdirectory(modbus)  # lithoscan::modbus_map: drivers/modbus, simulators/modbus_controller
add_subdirectory(vlp16)   # lithoscan::vlp16_format: drivers/udp_lidar, simulators/vlp16
