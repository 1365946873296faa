# SPDX-License-Identifier: GPL-3.0-or-later
# The optional drivers' packages and options. A driver that needs a library is an option
# LITHOSCAN_WITH_<NAME>, ON when its Debian package is found (pkg-config). Decided here, before any
# folder is added, because two folders follow them: drivers/ builds the enabled drivers and simulators/
# the protocol peers of the same drivers (each simulator shares only its codec in protocols/ with its
# driver, and the Modbus one needs libmodbus too).
pkg_check_modules(ARAVIS IMPORTED_TARGET GLOBAL aravis-0.8)
pkg_check_modules(LIBMODBUS IMPORTED_TARGET GLOBAL libmodbus)
pkg_check_modules(LIBV4L2 IMPORTED_TARGET GLOBAL libv4l2)
pkg_check_modules(LIBUSB IMPORTED_TARGET GLOBAL libusb-1.0)

option(LITHOSCAN_WITH_ARAVIS "GenICam cameras through Aravis (libaravis-dev)" ${ARAVIS_FOUND})
option(LITHOSCAN_WITH_MODBUS "Modbus TCP/RTU controllers through libmodbus (libmodbus-dev)" ${LIBMODBUS_FOUND})
option(LITHOSCAN_WITH_V4L2 "V4L2 cameras through libv4l2 (libv4l-dev)" ${LIBV4L2_FOUND})
option(LITHOSCAN_WITH_USB "Thorlabs APT focus drive over USB (libusb-1.0-0-dev) and serial" ${LIBUSB_FOUND})
option(LITHOSCAN_WITH_UDP_LIDAR "Velodyne VLP-16 lidar over UDP (no extra package)" ON)

foreach(pair ARAVIS:ARAVIS MODBUS:LIBMODBUS V4L2:LIBV4L2 USB:LIBUSB)
  string(REPLACE ":" ";" parts "${pair}")
  list(GET parts 0 option)
  list(GET parts 1 package)
  if(LITHOSCAN_WITH_${option} AND NOT ${package}_FOUND)
    message(FATAL_ERROR "LITHOSCAN_WITH_${option} is ON but its package was not found (tools/install-deps.sh installs it)")
  endif()
endforeach()
