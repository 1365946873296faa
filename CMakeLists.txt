# SPDX-License-Identifier: GPL-3.0-or-later
cmake_minimum_required(VERSION 3.25)
project(lithoscan VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "Instrument daemon for 3D imaging of rock")

set(CMAKE_CXX_STANDARD 23)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bin")
list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(LithoscanOptions)
include(LithoscanWarnings)
include(LithoscanSanitizers)

include(CTest)  # defines BUILD_TESTING (ON by default)

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(fmt REQUIRED)
find_package(spdlog REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(TIFF REQUIRED)
find_package(PNG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
# The processing back ends' packages, found here once with every component any folder uses: PCL's
# config file skips components already found in the calling scope and then leaves PCL_INCLUDE_DIRS and
# PCL_LIBRARIES empty, so a find in one subfolder (processing/) would starve a later one (bench/). Found
# at the top, their variables and imported targets are visible everywhere and later finds are no-ops.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc)
find_package(PCL 1.13 REQUIRED COMPONENTS common kdtree search surface filters features io)
find_package(CGAL 5.5 REQUIRED)
# The optional drivers' packages and LITHOSCAN_WITH_<NAME> options (drivers/ and simulators/ read them).
include(LithoscanDrivers)

add_subdirectory(core)
add_subdirectory(models)
add_subdirectory(formats)
add_subdirectory(protocols)
add_subdirectory(hal)
add_subdirectory(simulators)
add_subdirectory(drivers)
add_subdirectory(acquisition)
add_subdirectory(processing)
add_subdirectory(backends)
add_subdirectory(batch)
add_subdirectory(daemon)
add_subdirectory(cli)

if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
if(LITHOSCAN_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()

message(STATUS "Lithoscan ${PROJECT_VERSION}: drivers: ${LITHOSCAN_ENABLED_DRIVERS}")
