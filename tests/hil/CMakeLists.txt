# SPDX-License-Identifier: GPL-3.0-or-later
# Driver tests against real protocol peers (label hil: `ctest -L hil`). A test whose peer cannot run
# here skips (GTEST_SKIP) with a message saying what it needs. Tests that need neither network nor
# devices (protocol framing, register maps) carry the label unit as well, so the sanitizer job runs them.

# Pure protocol tests (also in the unit-tests-only build).
if(LITHOSCAN_WITH_MODBUS)
  lithoscan_test(modbus_map_tests LABEL hil unit SOURCES test_modbus_map.cpp DEPS lithoscan::modbus_map)
endif()

if(LITHOSCAN_WITH_UDP_LIDAR)
  lithoscan_test(vlp16_format_tests LABEL hil unit SOURCES test_vlp16_format.cpp DEPS lithoscan::vlp16_format)
endif()

if(LITHOSCAN_WITH_USB)
  lithoscan_test(apt_protocol_tests LABEL hil unit SOURCES test_apt_protocol.cpp DEPS lithoscan::apt_protocol)
endif()

if(LITHOSCAN_UNIT_TESTS_ONLY)
  return()
endif()

if(LITHOSCAN_WITH_ARAVIS)
  lithoscan_test(aravis_hil_tests LABEL hil TIMEOUT 300
    SOURCES test_aravis_fake.cpp
    DEPS lithoscan::drv_aravis PkgConfig::ARAVIS)
  lithoscan_test(aravis_gige_hil_tests LABEL hil TIMEOUT 300
    SOURCES test_aravis_gige.cpp
    DEPS lithoscan::drv_aravis PkgConfig::ARAVIS)
endif()

if(LITHOSCAN_WITH_MODBUS)
  lithoscan_test(modbus_hil_tests LABEL hil TIMEOUT 300
    SOURCES test_modbus.cpp
    DEPS lithoscan::drv_modbus lithoscan::sim_modbus_controller)
  # The xy stage on a Modbus controller (config/modbus/example-stage.yaml).
  lithoscan_test(modbus_stage_hil_tests LABEL hil TIMEOUT 120
    SOURCES test_modbus_stage.cpp
    DEPS lithoscan::drv_modbus lithoscan::sim_modbus_controller)
endif()

# The camera confocal profile end to end (the CLI against the fake camera and the Modbus simulator).
if(LITHOSCAN_WITH_ARAVIS AND LITHOSCAN_WITH_MODBUS)
  lithoscan_test(camera_confocal_tests LABEL hil integration TIMEOUT 600
    SOURCES test_camera_confocal.cpp
    DEPS lithoscan::sim_modbus_controller lithoscan::formats nlohmann_json::nlohmann_json)
  add_dependencies(camera_confocal_tests lithoscan)
endif()

if(LITHOSCAN_WITH_UDP_LIDAR)
  lithoscan_test(udp_lidar_hil_tests LABEL hil TIMEOUT 300
    SOURCES test_udp_lidar.cpp
    DEPS lithoscan::drv_udp_lidar lithoscan::sim_vlp16 lithoscan::formats)
  # The lidar into live tunnel processing through the CLI (lithoscan scan --tunnel).
  lithoscan_test(lidar_tunnel_tests LABEL hil integration TIMEOUT 300
    SOURCES test_lidar_tunnel.cpp
    DEPS lithoscan::formats nlohmann_json::nlohmann_json)
  target_compile_definitions(lidar_tunnel_tests PRIVATE LITHOSCAN_VLP16_SIM="$<TARGET_FILE:lithoscan-vlp16-sim>")
  add_dependencies(lidar_tunnel_tests lithoscan lithoscan-vlp16-sim)
endif()

if(LITHOSCAN_WITH_USB)
  lithoscan_test(apt_hil_tests LABEL hil TIMEOUT 300
    SOURCES test_apt_usb.cpp
    DEPS lithoscan::drv_usb lithoscan::sim_apt_controller)
  # The apt xy stage against two simulated controllers on pseudo-terminals (seconds).
  lithoscan_test(apt_stage_tests LABEL hil integration TIMEOUT 120
    SOURCES test_apt_stage.cpp
    DEPS lithoscan::drv_apt lithoscan::sim_apt_controller lithoscan::acquisition lithoscan::backends)
endif()

if(LITHOSCAN_WITH_V4L2)
  lithoscan_test(v4l2_hil_tests LABEL hil TIMEOUT 120
    SOURCES test_v4l2.cpp
    DEPS lithoscan::drv_v4l2)
endif()

# The fail-safe state on the Modbus controller's registers: stop-all, SIGTERM, kill -9 + lithoscan safe-state.
if(LITHOSCAN_WITH_ARAVIS AND LITHOSCAN_WITH_MODBUS)
  lithoscan_test(safe_state_modbus_tests LABEL hil integration TIMEOUT 300
    SOURCES test_safe_state_modbus.cpp
    DEPS lithoscan::sim_modbus_controller PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
  target_include_directories(safe_state_modbus_tests PRIVATE ${PROJECT_SOURCE_DIR}/tests/integration)
  target_compile_definitions(safe_state_modbus_tests PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
  add_dependencies(safe_state_modbus_tests lithoscan lithoscand)
endif()
