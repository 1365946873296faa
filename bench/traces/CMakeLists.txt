# SPDX-License-Identifier: GPL-3.0-or-later
# Trace extraction (processing/traces): the pipeline on simulated slopes scored against the ground truth,
# and its dominant stages beside their OpenCV ximgproc peers (rolling guidance filter, Guo-Hall thinning).
add_executable(bench_traces_slope bench_traces_slope.cpp)
target_link_libraries(bench_traces_slope PRIVATE lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats CLI11::CLI11)
lithoscan_target_warnings(bench_traces_slope)

find_package(benchmark REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc)
add_executable(bench_traces_stages bench_traces_stages.cpp)
target_link_libraries(bench_traces_stages PRIVATE lithoscan::processing_traces_image benchmark::benchmark opencv_core opencv_imgproc opencv_ximgproc)
lithoscan_target_warnings(bench_traces_stages)

# Stage 1 beside PCL's greedy projection triangulation (PCL only here: a peer, never in the product).
find_package(PCL 1.13 QUIET COMPONENTS common features kdtree search surface)
if(PCL_FOUND)
  add_executable(bench_traces_triangulation bench_traces_triangulation.cpp)
  target_include_directories(bench_traces_triangulation SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(bench_traces_triangulation PRIVATE ${PCL_DEFINITIONS})
  target_link_libraries(bench_traces_triangulation PRIVATE lithoscan::processing_traces lithoscan::sim_slope ${PCL_LIBRARIES} CLI11::CLI11 nlohmann_json::nlohmann_json)
  lithoscan_target_warnings(bench_traces_triangulation)
else()
  message(STATUS "bench_traces_triangulation skipped: PCL not found (tools/install-deps.sh installs it)")
endif()
