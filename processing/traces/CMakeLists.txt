# SPDX-License-Identifier: GPL-3.0-or-later
# Discontinuity traces from coloured point clouds (Guo et al. 2019), in two targets:
#  lithoscan::processing_traces_image  the image stages (maps, rolling guidance filter, MSEdge, thinning, chains):
#                           OpenCV core + imgproc, confined to src/edges.cpp; no CGAL, so the unit tests
#                           (and their sanitizer build) stay light;
#  lithoscan::processing_traces  triangulation and unwrap (CGAL, confined to src/cgal_bridge.cpp), the
#                           pipeline, its outputs and the SectorConsumer.
find_package(CGAL 5.5 REQUIRED)
include(CGAL_Eigen3_support)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc)

lithoscan_module(processing_traces_image
  SOURCES src/raster.cpp src/rgf.cpp src/edges.cpp src/thinning.cpp src/chains.cpp
  PUBLIC_DEPS lithoscan::core Eigen3::Eigen
  PRIVATE_DEPS opencv_core opencv_imgproc fmt::fmt)
# The filter's inner loops vectorise only when GCC may treat their float compares as non-trapping and
# their values as finite (they are: images in [0, 1], weights in (0, 1]); -Wno-psabi: the 64-byte
# vector helpers are always inlined, no call passes them across an ABI boundary.
set_source_files_properties(src/rgf.cpp PROPERTIES COMPILE_OPTIONS "-fno-trapping-math;-ffinite-math-only;-fno-signed-zeros;-fno-math-errno;-Wno-psabi")

lithoscan_module(processing_traces
  SOURCES src/mesh.cpp src/cgal_bridge.cpp src/pipeline.cpp src/outputs.cpp src/memory.cpp src/compare.cpp
  PUBLIC_DEPS lithoscan::processing_traces_image lithoscan::processing lithoscan::core nlohmann_json::nlohmann_json
  PRIVATE_DEPS lithoscan::processing_mesh lithoscan::formats CGAL::CGAL CGAL::Eigen3_support fmt::fmt)
