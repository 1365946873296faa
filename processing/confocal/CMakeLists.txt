# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::confocal: the confocal z-stack reconstructor (a SliceConsumer). PCL only in src/gp3.cpp.
lithoscan_module(confocal
  SOURCES src/reconstructor.cpp src/preview.cpp src/gp3.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::image lithoscan::mesh lithoscan::mesh_cgal lithoscan::metrics lithoscan::formats
  PRIVATE_DEPS lithoscan::models pcl_common pcl_search pcl_kdtree pcl_surface)
