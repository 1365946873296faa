# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_image: per-slice preprocessing (eq. 1, CLAHE, mean filter) and pore segmentation (OpenCV).
lithoscan_module(processing_image
  SOURCES src/image.cpp src/segment.cpp
  PUBLIC_DEPS lithoscan::core nlohmann_json::nlohmann_json
  PRIVATE_DEPS opencv_core opencv_imgproc)
