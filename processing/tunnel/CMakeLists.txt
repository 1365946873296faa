# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_tunnel: paper 001 (tunnel over/under-excavation maps and coloured meshes). Our own code end
# to end (no PCL or CGAL in the product: the peers are measured in bench/).
# PROJ: EPSG codes and WKT of the coordinate reference system (georef.cpp only).
pkg_check_modules(PROJ REQUIRED IMPORTED_TARGET GLOBAL proj)
lithoscan_module(processing_tunnel
  SOURCES src/stages.cpp src/delaunay.cpp src/surface.cpp src/sections.cpp src/consumer.cpp src/live.cpp
          src/tiler.cpp src/tiler_input.cpp src/thickness.cpp src/georef.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::core lithoscan::models
  PRIVATE_DEPS lithoscan::processing_mesh lithoscan::formats PkgConfig::PROJ)
# Cross sections as DXF (--sections-dxf; the DXF writer, libdxflib, is in formats/src/dxf.cpp).
target_sources(lithoscan_processing_tunnel PRIVATE src/sections_dxf.cpp)
