# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmarks (Google Benchmark programs and timed runs); results go to BENCHMARKS.md with their commands.

# Trace extraction (processing/traces) on simulated slopes, scored against the scene's ground truth.
add_executable(bench_traces_slope traces_slope.cpp)
target_link_libraries(bench_traces_slope PRIVATE lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats CLI11::CLI11)
lithoscan_target_warnings(bench_traces_slope)

# The dominant stages beside their OpenCV ximgproc peers (rolling guidance filter, Guo-Hall thinning).
find_package(benchmark REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc)
add_executable(bench_traces_stages traces_stages.cpp)
target_link_libraries(bench_traces_stages PRIVATE lithoscan::processing_traces benchmark::benchmark opencv_core opencv_imgproc opencv_ximgproc)
lithoscan_target_warnings(bench_traces_stages)
