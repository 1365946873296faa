# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_confocal: the confocal z-stack reconstructor (a SliceConsumer). PCL only in src/gp3.cpp.
lithoscan_module(processing_confocal
  SOURCES src/reconstructor.cpp src/preview.cpp src/live_preview.cpp src/gp3.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::processing_image lithoscan::processing_mesh lithoscan::processing_mesh_cgal lithoscan::processing_metrics lithoscan::formats
  PRIVATE_DEPS lithoscan::models pcl_common pcl_search pcl_kdtree pcl_surface)
