# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing: the consumer contract shared by every processing back end (header only).
# Back ends live in subfolders (image/, confocal/, mesh/, metrics/, tunnel/, traces/, sets/); each is its own
# library target so that PCL- and CGAL-heavy code stays in few translation units.
add_library(lithoscan_processing INTERFACE)
add_library(lithoscan::processing ALIAS lithoscan_processing)
target_include_directories(lithoscan_processing INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}/include")
target_link_libraries(lithoscan_processing INTERFACE lithoscan::core nlohmann_json::nlohmann_json)

add_subdirectory(summary)
# OpenCV, PCL and CGAL are found once in the top-level CMakeLists.txt (see there why).

add_subdirectory(image)
add_subdirectory(mesh)
add_subdirectory(metrics)
# PCL and CGAL code (lithoscan::processing_mesh_cgal, lithoscan::processing_confocal) is used by the CLI and the integration
# tests only; the sanitizer job builds the unit-tests target, which needs none of it.
add_subdirectory(confocal)
add_subdirectory(tunnel)
add_subdirectory(traces)
add_subdirectory(sets)
add_subdirectory(stitch)
add_subdirectory(register)
add_subdirectory(runner)
