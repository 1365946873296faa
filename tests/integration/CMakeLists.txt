# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_test(acquisition_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_acquisition.cpp
  DEPS lithoscan::acquisition lithoscan::backends TIFF::TIFF)
lithoscan_test(cli_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_cli.cpp
  DEPS lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(cli_integration_tests lithoscan)
lithoscan_test(reconstruct_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_reconstruct.cpp
  DEPS lithoscan::confocal lithoscan::sim_confocal lithoscan::hal)
lithoscan_test(reconstruct_cli_tests LABEL integration TIMEOUT 900
  SOURCES test_reconstruct_cli.cpp
  DEPS lithoscan::formats TIFF::TIFF nlohmann_json::nlohmann_json)
add_dependencies(reconstruct_cli_tests lithoscan)
