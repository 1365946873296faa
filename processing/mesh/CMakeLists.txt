# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::mesh: plain C++ mesh operations (marching cubes, adjacency, quality, Loop subdivision of a
# region, eq. 8 optimisation). lithoscan::mesh_cgal: the CGAL operations, in one translation unit.
lithoscan_module(mesh
  SOURCES src/marching_cubes.cpp src/mesh.cpp
  PUBLIC_DEPS lithoscan::core nlohmann_json::nlohmann_json)
lithoscan_module(mesh_cgal
  SOURCES src/cgal.cpp
  PUBLIC_DEPS lithoscan::mesh
  PRIVATE_DEPS CGAL::CGAL)
