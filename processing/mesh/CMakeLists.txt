# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_mesh: plain C++ mesh operations (marching cubes, adjacency, quality, Loop subdivision of a
# region, eq. 8 optimisation). lithoscan::processing_mesh_cgal: the CGAL operations, in one translation unit.
lithoscan_module(processing_mesh
  SOURCES src/marching_cubes.cpp src/mesh.cpp src/kdtree.cpp src/decimate.cpp
  PUBLIC_DEPS lithoscan::core nlohmann_json::nlohmann_json)
lithoscan_module(processing_mesh_cgal
  SOURCES src/cgal.cpp
  PUBLIC_DEPS lithoscan::processing_mesh
  PRIVATE_DEPS CGAL::CGAL)
