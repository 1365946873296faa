# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::metrics: accuracy of a reconstructed surface against an analytic ground truth (plain C++).
lithoscan_module(metrics
  SOURCES src/metrics.cpp
  PUBLIC_DEPS lithoscan::core lithoscan::models lithoscan::mesh nlohmann_json::nlohmann_json)
