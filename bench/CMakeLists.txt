# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmarks (Google Benchmark programs; the end-to-end runs and peers are scripts): results in BENCHMARKS.md.
find_package(benchmark REQUIRED)

add_executable(bench_confocal bench_confocal.cpp)
target_link_libraries(bench_confocal PRIVATE lithoscan::confocal lithoscan::sim_confocal benchmark::benchmark)
lithoscan_target_warnings(bench_confocal)
