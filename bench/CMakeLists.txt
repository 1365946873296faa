# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmarks (Google Benchmark). Results and the commands that reproduce them go to BENCHMARKS.md.
find_package(benchmark REQUIRED)
# The benchmarks and their peers (PCL, CGAL) are compiled one file a unit: each bench keeps its own
# small helpers, and they are not part of `make test`'s build (docs/build.md).
set(CMAKE_UNITY_BUILD OFF)

function(lithoscan_benchmark name)
  cmake_parse_arguments(B "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${B_SOURCES})
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_link_libraries(${name} PRIVATE benchmark::benchmark ${B_DEPS})
  lithoscan_target_warnings(${name})
endfunction()

lithoscan_benchmark(bench_acquisition SOURCES bench_acquisition.cpp
  DEPS lithoscan::acquisition lithoscan::backends)

# lithoscand under load: a timed run against a real daemon (it reuses the tests' daemon launcher).
if(TARGET lithoscan_test_support)
  add_executable(bench_daemon bench_daemon.cpp)
  set_target_properties(bench_daemon PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_include_directories(bench_daemon PRIVATE "${PROJECT_SOURCE_DIR}/tests/integration")
  target_link_libraries(bench_daemon PRIVATE lithoscan_test_support lithoscan::core PkgConfig::HTTPLIB nlohmann_json::nlohmann_json yaml-cpp)
  target_compile_definitions(bench_daemon PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
  add_dependencies(bench_daemon lithoscand lithoscan)
  lithoscan_target_warnings(bench_daemon)
  # /healthz with hundreds of idle connections, event streams and pollers open (BENCHMARKS.md, "Clients"),
  # and console-like stream clients' cost to a z-stack (bench_frame_clients).
  foreach(bench bench_clients bench_frame_clients)
    add_executable(${bench} ${bench}.cpp)
    set_target_properties(${bench} PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
    target_include_directories(${bench} PRIVATE "${PROJECT_SOURCE_DIR}/tests/integration")
    target_link_libraries(${bench} PRIVATE lithoscan_test_support lithoscan::core PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
    target_compile_definitions(${bench} PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
    add_dependencies(${bench} lithoscand)
    lithoscan_target_warnings(${bench})
  endforeach()
  # How fast the instrument is safe: stop-all on the simulators and the Modbus controller, kill -9 +
  # lithoscan safe-state (BENCHMARKS.md, "Safe state").
  if(TARGET lithoscan::sim_modbus_controller AND LITHOSCAN_WITH_ARAVIS)
    add_executable(bench_safe_state bench_safe_state.cpp)
    set_target_properties(bench_safe_state PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
    target_include_directories(bench_safe_state PRIVATE "${PROJECT_SOURCE_DIR}/tests/integration")
    target_link_libraries(bench_safe_state PRIVATE lithoscan_test_support lithoscan::sim_modbus_controller PkgConfig::HTTPLIB
      nlohmann_json::nlohmann_json)
    target_compile_definitions(bench_safe_state PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
    add_dependencies(bench_safe_state lithoscand lithoscan)
    lithoscan_target_warnings(bench_safe_state)
  endif()
  # The hand-off latencies of a run alone and beside neighbour processes (BENCHMARKS.md, lithoscand
  # under load: the throughput investigation).
  add_executable(bench_wakeup bench_wakeup.cpp)
  set_target_properties(bench_wakeup PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_link_libraries(bench_wakeup PRIVATE lithoscan::core fmt::fmt Threads::Threads)
  lithoscan_target_warnings(bench_wakeup)
  # What a first touch of memory costs, with huge pages and without (BENCHMARKS.md, "One arena").
  add_executable(bench_fresh_memory bench_fresh_memory.cpp)
  set_target_properties(bench_fresh_memory PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_link_libraries(bench_fresh_memory PRIVATE fmt::fmt)
  lithoscan_target_warnings(bench_fresh_memory)
endif()

lithoscan_benchmark(bench_confocal SOURCES bench_confocal.cpp
  DEPS lithoscan::processing_confocal lithoscan::sim_confocal)
# The decimation's blocks and refusal limit on one mesh.ply (issue 23; bench/confocal/run.sh decimate).
add_executable(bench_decimate_blocks confocal/bench_decimate_blocks.cpp)
set_target_properties(bench_decimate_blocks PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
target_link_libraries(bench_decimate_blocks PRIVATE lithoscan::processing_mesh lithoscan::formats fmt::fmt nlohmann_json::nlohmann_json)
lithoscan_target_warnings(bench_decimate_blocks)

add_subdirectory(drivers)  # driver benchmarks and their peers (bench/drivers/run.sh)
add_subdirectory(tunnel)
add_subdirectory(traces)

# LAS read and LAZ decode speed (formats/las.hpp, laz.hpp).
lithoscan_benchmark(bench_formats SOURCES bench_formats.cpp DEPS lithoscan::formats PkgConfig::BLOSC)
target_compile_definitions(bench_formats PRIVATE LITHOSCAN_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_subdirectory(sets)
add_subdirectory(decimate)  # the bounded edge collapse beside CGAL (bench/decimate/run.sh)
# Multi-station registration (issue 22) beside PCL's ICP and GICP on the same pairs (PCL only here).
find_package(PCL 1.13 QUIET COMPONENTS common filters registration search kdtree)
if(PCL_FOUND)
  add_executable(bench_register bench_register.cpp)
  set_target_properties(bench_register PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_include_directories(bench_register SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(bench_register PRIVATE ${PCL_DEFINITIONS})
  target_link_libraries(bench_register PRIVATE lithoscan::processing_register lithoscan::sim_laser_scanner lithoscan::models ${PCL_LIBRARIES})
  lithoscan_target_warnings(bench_register)
  # GCC 12 at -O3 reports Eigen's SSE loads of a Vector3f inside PCL's GICP as out of bounds (a false positive).
  target_compile_options(bench_register PRIVATE -Wno-array-bounds)
else()
  message(STATUS "bench_register skipped: PCL not found (tools/install-deps.sh installs it)")
endif()
