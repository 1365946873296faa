# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_register: multi-station registration (issue 22): voxel reduction, normals,
# pairwise point-to-plane ICP, the pose-graph fit and the degeneracy check; its outputs and the
# `register` processing step. Our own code (no PCL: PCL's ICP and GICP are its peers in bench/).
# docs/processing-register.md.
lithoscan_module(processing_register
  SOURCES src/register.cpp src/outputs.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::core
  PRIVATE_DEPS lithoscan::processing_mesh lithoscan::processing_tunnel lithoscan::formats lithoscan::models Eigen3::Eigen fmt::fmt)
