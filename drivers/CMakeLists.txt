# SPDX-License-Identifier: GPL-3.0-or-later
# Real back ends, one folder each. A driver that needs a library is an option LITHOSCAN_WITH_<NAME>
# (cmake/LithoscanDrivers.cmake), ON when its Debian package is found; each enabled driver appends its
# name to LITHOSCAN_ENABLED_DRIVERS (printed at the end of the configure step) and registers its back
# end. The codecs a driver shares with its simulator are in protocols/, the simulators in simulators/.

function(lithoscan_enable_driver name)
  set(drivers ${LITHOSCAN_ENABLED_DRIVERS})
  list(APPEND drivers ${name})
  set(LITHOSCAN_ENABLED_DRIVERS "${drivers}" CACHE INTERNAL "")
endfunction()

# The camera-scan-head adapter needs no package: it drives whichever hal::Camera the profile names.
add_subdirectory(camera_scan)

if(LITHOSCAN_WITH_ARAVIS)
  add_subdirectory(aravis)
  lithoscan_enable_driver(aravis)
endif()
if(LITHOSCAN_WITH_MODBUS)
  add_subdirectory(modbus)
  lithoscan_enable_driver(modbus)
endif()
if(LITHOSCAN_WITH_V4L2)
  add_subdirectory(v4l2)
  lithoscan_enable_driver(v4l2)
endif()
if(LITHOSCAN_WITH_USB)
  add_subdirectory(usb)
  lithoscan_enable_driver(usb)
  add_subdirectory(apt)  # the APT xy stage, on drivers/usb's serial transport
  lithoscan_enable_driver(apt)
endif()
if(LITHOSCAN_WITH_UDP_LIDAR)
  add_subdirectory(udp_lidar)
  lithoscan_enable_driver(udp_lidar)
endif()
