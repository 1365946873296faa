# SPDX-License-Identifier: GPL-3.0-or-later
# The processing runner: the step registry, each step's parameters (one definition for flags, plans and
# the API), the pipeline that feeds the steps on their own thread, and the stored-run source.
# lithoscan::processing_runner is light (no PCL or CGAL: the daemon library and the unit tests link it);
# lithoscan::processing_steps registers the back ends' steps and holds the PCL/CGAL-heavy consumers.
lithoscan_module(processing_runner
  SOURCES src/steps.cpp src/pipeline.cpp src/stored_run.cpp src/step_params.cpp
  PUBLIC_DEPS lithoscan::processing lithoscan::core
  PRIVATE_DEPS lithoscan::processing_summary lithoscan::formats CLI11::CLI11 nlohmann_json::nlohmann_json)

lithoscan_module(processing_steps
  SOURCES src/all_steps.cpp src/reconstruct_options.cpp src/tunnel_options.cpp src/traces_options.cpp src/sets_options.cpp src/stitch_step.cpp
  PUBLIC_DEPS lithoscan::processing_runner lithoscan::processing_confocal lithoscan::processing_tunnel lithoscan::processing_traces
    lithoscan::processing_sets lithoscan::processing_register lithoscan::processing_stitch
  PRIVATE_DEPS CLI11::CLI11)
