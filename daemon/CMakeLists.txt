# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::daemon: the run store (SQLite), the run executor, processing wiring and the HTTP API;
# lithoscand: the executable.
find_package(SQLite3 REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)

lithoscan_module(daemon
  SOURCES src/config.cpp src/store.cpp src/hub.cpp src/manager.cpp src/api_json.cpp src/live_view.cpp src/metrics.cpp src/api.cpp
  PUBLIC_DEPS lithoscan::acquisition lithoscan::processing_runner nlohmann_json::nlohmann_json
  PRIVATE_DEPS lithoscan::backends lithoscan::processing_summary lithoscan::formats SQLite::SQLite3 PkgConfig::HTTPLIB)

add_executable(lithoscand src/main.cpp)
target_link_libraries(lithoscand PRIVATE lithoscan::daemon lithoscan::processing_steps CLI11::CLI11)
lithoscan_target_warnings(lithoscand)
install(TARGETS lithoscand RUNTIME DESTINATION bin)
