# SPDX-License-Identifier: GPL-3.0-or-later
# The bounded edge collapse beside CGAL's Lindstrom-Turk edge collapse (BENCHMARKS.md, "Decimation"). CGAL
# only in peer_cgal.cpp.
find_package(CGAL QUIET)
if(CGAL_FOUND)
  add_executable(bench_decimate bench_decimate.cpp peer_cgal.cpp)
  set_target_properties(bench_decimate PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bench")
  target_link_libraries(bench_decimate PRIVATE lithoscan::processing_mesh lithoscan::processing_metrics lithoscan::models lithoscan::formats
    fmt::fmt nlohmann_json::nlohmann_json CGAL::CGAL)
  lithoscan_target_warnings(bench_decimate)
else()
  message(STATUS "bench_decimate skipped: CGAL not found (tools/install-deps.sh installs it)")
endif()
