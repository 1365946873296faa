# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_traces: discontinuity traces from coloured point clouds (Guo et al. 2019).
# CGAL is confined to src/cgal_bridge.cpp and OpenCV (core + imgproc) to src/edges.cpp; the other
# translation units compile without either.
find_package(CGAL 5.5 REQUIRED)
include(CGAL_Eigen3_support)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc)

lithoscan_module(processing_traces
  SOURCES src/mesh.cpp src/cgal_bridge.cpp src/raster.cpp src/rgf.cpp src/edges.cpp src/thinning.cpp src/chains.cpp
          src/pipeline.cpp src/outputs.cpp src/memory.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::core Eigen3::Eigen nlohmann_json::nlohmann_json
  PRIVATE_DEPS lithoscan::formats CGAL::CGAL CGAL::Eigen3_support opencv_core opencv_imgproc fmt::fmt)
# The filter's inner loops vectorise only when GCC may treat their float compares as non-trapping and
# their values as finite (they are: images in [0, 1], weights in (0, 1]).
set_source_files_properties(src/rgf.cpp PROPERTIES COMPILE_OPTIONS "-fno-trapping-math;-ffinite-math-only;-fno-signed-zeros;-fno-math-errno")
