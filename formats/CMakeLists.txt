# SPDX-License-Identifier: GPL-3.0-or-later
# File formats shared by acquisition (writers) and processing (readers): OME-XML, OME-TIFF, OME-Zarr,
# TIFF, PNG, PLY, PCD, XYZ, OBJ, LAS/LAZ, E57.
find_package(pugixml REQUIRED)
pkg_check_modules(BLOSC REQUIRED IMPORTED_TARGET GLOBAL blosc)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET GLOBAL libzstd)
lithoscan_module(formats
  SOURCES src/ome_xml.cpp src/ome_tiff_writer.cpp src/tiff_reader.cpp src/png.cpp src/canvas.cpp src/ply.cpp src/point_cloud_io.cpp src/obj.cpp src/run_folder.cpp
    src/las.cpp src/laz.cpp src/e57.cpp src/cloud_writer.cpp src/ome_zarr.cpp src/mesh_preview.cpp
  PUBLIC_DEPS lithoscan::core
  PRIVATE_DEPS TIFF::TIFF PNG::PNG pugixml::pugixml PkgConfig::BLOSC PkgConfig::ZSTD nlohmann_json::nlohmann_json)
# DXF through Debian's libdxflib, whose headers stay in src/dxf.cpp (out of the unity units).
pkg_check_modules(DXFLIB REQUIRED IMPORTED_TARGET GLOBAL dxflib)
target_sources(lithoscan_formats PRIVATE src/dxf.cpp)
set_source_files_properties(src/dxf.cpp PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
target_link_libraries(lithoscan_formats PRIVATE PkgConfig::DXFLIB)
