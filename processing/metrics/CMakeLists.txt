# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::processing_metrics: accuracy of a reconstructed surface against an analytic ground truth (plain C++).
lithoscan_module(processing_metrics
  SOURCES src/metrics.cpp
  PUBLIC_DEPS lithoscan::core lithoscan::models lithoscan::processing_mesh nlohmann_json::nlohmann_json)
