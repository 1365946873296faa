# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmarks (Google Benchmark programs and timed runs); results go to BENCHMARKS.md with their commands.

# Trace extraction (processing/traces) on simulated slopes, scored against the scene's ground truth.
add_executable(bench_traces_slope traces_slope.cpp)
target_link_libraries(bench_traces_slope PRIVATE lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats CLI11::CLI11)
lithoscan_target_warnings(bench_traces_slope)
