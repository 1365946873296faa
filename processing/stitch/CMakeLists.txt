# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_stitch: stitching of tile scans (issue 21): 3D phase correlation (FFTW, single
# precision), the global fit over the tile graph, fusion by linear blending. In memory only; the CLI
# (cli/src/cmd_stitch.cpp) reads the tiles and writes the outputs. docs/processing-stitch.md.
pkg_check_modules(FFTW3F REQUIRED IMPORTED_TARGET fftw3f)
lithoscan_module(processing_stitch
  SOURCES src/correlate.cpp src/stitcher.cpp
  PUBLIC_DEPS lithoscan::core
  PRIVATE_DEPS PkgConfig::FFTW3F Eigen3::Eigen fmt::fmt)
