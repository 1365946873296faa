# SPDX-License-Identifier: GPL-3.0-or-later
# Trace extraction (processing/traces): the pipeline on simulated slopes scored against the ground truth,
# and its dominant stages beside their OpenCV ximgproc peers (rolling guidance filter, Guo-Hall thinning).
add_executable(bench_traces_slope bench_traces_slope.cpp)
target_link_libraries(bench_traces_slope PRIVATE lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats CLI11::CLI11)
lithoscan_target_warnings(bench_traces_slope)

find_package(benchmark REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc)
add_executable(bench_traces_stages bench_traces_stages.cpp)
target_link_libraries(bench_traces_stages PRIVATE lithoscan::traces_image benchmark::benchmark opencv_core opencv_imgproc opencv_ximgproc)
lithoscan_target_warnings(bench_traces_stages)
