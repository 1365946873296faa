# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::daemon: the run store (SQLite), the run executor, processing wiring and the HTTP API;
# lithoscand: the executable.
find_package(SQLite3 REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET GLOBAL libsystemd)

lithoscan_module(daemon
  SOURCES src/config.cpp src/alerts.cpp src/retention.cpp src/store.cpp src/hub.cpp src/manager.cpp src/api_json.cpp src/live_view.cpp src/live_mode.cpp src/metrics.cpp src/console.cpp src/api.cpp src/connection_pool.cpp src/watchdog.cpp src/offload.cpp
  PUBLIC_DEPS lithoscan::acquisition lithoscan::processing_runner lithoscan::batch nlohmann_json::nlohmann_json
  PRIVATE_DEPS lithoscan::backends lithoscan::processing_summary lithoscan::formats SQLite::SQLite3 PkgConfig::HTTPLIB PkgConfig::SYSTEMD)

# The operator console (console/): its files are compiled into the daemon, so lithoscand serves them
# with nothing beside it and nothing fetched at run time.
file(GLOB_RECURSE LITHOSCAN_CONSOLE_FILES CONFIGURE_DEPENDS
  "${PROJECT_SOURCE_DIR}/console/*.html" "${PROJECT_SOURCE_DIR}/console/*.js" "${PROJECT_SOURCE_DIR}/console/*.css"
  "${PROJECT_SOURCE_DIR}/console/*.svg")
add_custom_command(OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/console_assets.cpp"
  COMMAND "${CMAKE_COMMAND}" -DOUTPUT=${CMAKE_CURRENT_BINARY_DIR}/console_assets.cpp -DBASE=${PROJECT_SOURCE_DIR}/console
          "-DFILES=${LITHOSCAN_CONSOLE_FILES}" -P "${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake"
  DEPENDS ${LITHOSCAN_CONSOLE_FILES} "${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake"
  COMMENT "Embedding the operator console" VERBATIM)
target_sources(lithoscan_daemon PRIVATE "${CMAKE_CURRENT_BINARY_DIR}/console_assets.cpp")
target_include_directories(lithoscan_daemon PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/src")

add_executable(lithoscand src/main.cpp)
target_link_libraries(lithoscand PRIVATE lithoscan::daemon lithoscan::processing_steps CLI11::CLI11)
target_include_directories(lithoscand PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/src")
lithoscan_target_warnings(lithoscand)
install(TARGETS lithoscand RUNTIME DESTINATION bin)
