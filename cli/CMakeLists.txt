# SPDX-License-Identifier: GPL-3.0-or-later
add_executable(lithoscan src/main.cpp src/common.cpp src/cmd_devices.cpp src/cmd_safety.cpp src/cmd_lifecycle.cpp src/cmd_acquire.cpp src/cmd_inspect.cpp src/cmd_convert.cpp
  src/client.cpp src/cmd_submit.cpp src/cmd_runs.cpp src/cmd_watch.cpp src/cmd_control.cpp src/cmd_fetch.cpp
  src/cmd_reconstruct.cpp src/cmd_scan.cpp src/cmd_tunnel.cpp src/cmd_traces.cpp src/cmd_sets.cpp src/surface_input.cpp src/cmd_process.cpp src/run_processing.cpp
  src/cmd_stitch.cpp src/cmd_batch.cpp)
target_sources(lithoscan PRIVATE src/cmd_thickness.cpp)
target_link_libraries(lithoscan PRIVATE lithoscan::acquisition lithoscan::backends lithoscan::daemon lithoscan::processing_steps lithoscan::models lithoscan::processing_stitch lithoscan::batch
  CLI11::CLI11 PkgConfig::HTTPLIB)
lithoscan_target_warnings(lithoscan)
# lithoscan register and simulate-stations (issue 22).
target_sources(lithoscan PRIVATE src/cmd_register.cpp src/cmd_simulate_stations.cpp)
target_link_libraries(lithoscan PRIVATE lithoscan::processing_register lithoscan::sim_laser_scanner)
# lithoscan calibrate-stage (issue 21): the stage-to-image calibration, on processing_stitch's phase correlation.
target_sources(lithoscan PRIVATE src/cmd_calibrate_stage.cpp)
install(TARGETS lithoscan RUNTIME DESTINATION bin)
