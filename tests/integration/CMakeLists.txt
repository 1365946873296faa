# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_test(acquisition_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_acquisition.cpp
  DEPS lithoscan::acquisition lithoscan::backends TIFF::TIFF)
lithoscan_test(cli_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_cli.cpp
  DEPS lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(cli_integration_tests lithoscan)
lithoscan_test(laser_scan_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_laser_scan.cpp
  DEPS lithoscan::acquisition lithoscan::backends nlohmann_json::nlohmann_json)
lithoscan_test(tunnel_cli_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_tunnel_cli.cpp
  DEPS lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(tunnel_cli_integration_tests lithoscan)
lithoscan_test(traces_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_traces.cpp
  DEPS lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json)
lithoscan_test(traces_cli_tests LABEL integration TIMEOUT 900
  SOURCES test_traces_cli.cpp
  DEPS lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(traces_cli_tests lithoscan)
