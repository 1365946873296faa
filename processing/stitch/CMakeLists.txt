# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_stitch: stitching of tile scans (issue 21): 3D phase correlation (FFTW, single
# precision), the global fit over the tile graph, fusion by linear blending; and the outputs
# (stitch_outputs.hpp: fused.ome.tif + fused.ome.zarr, positions.csv, report.json) that the CLI
# (cli/src/cmd_stitch.cpp) and the `stitch` step share. docs/processing-stitch.md.
pkg_check_modules(FFTW3F REQUIRED IMPORTED_TARGET fftw3f)
lithoscan_module(processing_stitch
  SOURCES src/correlate.cpp src/stitcher.cpp src/outputs.cpp
  PUBLIC_DEPS lithoscan::core nlohmann_json::nlohmann_json
  PRIVATE_DEPS lithoscan::formats PkgConfig::FFTW3F Eigen3::Eigen fmt::fmt)
