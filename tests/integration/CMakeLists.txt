# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_test(acquisition_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_acquisition.cpp
  DEPS lithoscan::acquisition lithoscan::backends lithoscan::models TIFF::TIFF)
lithoscan_test(cli_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_cli.cpp
  DEPS lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(cli_integration_tests lithoscan)
lithoscan_test(daemon_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_daemon_api.cpp test_daemon_input.cpp test_daemon_recovery.cpp test_daemon_cli.cpp test_daemon_laser.cpp test_daemon_live.cpp test_one_runner.cpp test_safe_state.cpp test_alerts.cpp test_audit.cpp test_retention.cpp test_watchdog.cpp test_tls.cpp test_storage_faults.cpp test_storage_mounts.cpp test_clients.cpp test_daemon_preview.cpp
  DEPS lithoscan::daemon lithoscan::formats PkgConfig::HTTPLIB yaml-cpp nlohmann_json::nlohmann_json)
target_compile_definitions(daemon_integration_tests PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
add_dependencies(daemon_integration_tests lithoscand lithoscan lithoscan_fault_shim)
target_compile_definitions(daemon_integration_tests PRIVATE LITHOSCAN_FAULT_SHIM="$<TARGET_FILE:lithoscan_fault_shim>")
# The VLP-16 packet simulator, for the daemon's udp-lidar laser scan (the test skips without it).
if(TARGET lithoscan-vlp16-sim)
  target_compile_definitions(daemon_integration_tests PRIVATE LITHOSCAN_VLP16_SIM="$<TARGET_FILE:lithoscan-vlp16-sim>")
  add_dependencies(daemon_integration_tests lithoscan-vlp16-sim)
endif()

# An independent reader (tifffile) opens what the writer wrote; Debian's python, not a venv's.
add_test(NAME OmeTiff.AnIndependentReaderOpensCompleteAndCutShortStacks
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/ome_interop.py" "$<TARGET_FILE:lithoscan>")
set_tests_properties(OmeTiff.AnIndependentReaderOpensCompleteAndCutShortStacks PROPERTIES
  LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 300)

# The OME-Zarr of a z-stack read by python3-zarr against tifffile's OME-TIFF: complete, while written,
# after kill -9 and --resume; inspect and reconstruct read it.
add_test(NAME OmeZarr.PythonZarrReadsTheRunWhileWrittenAndAfterResume
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/ome_zarr_interop.py" "$<TARGET_FILE:lithoscan>")
set_tests_properties(OmeZarr.PythonZarrReadsTheRunWhileWrittenAndAfterResume PROPERTIES
  LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 300)

lithoscan_test(reconstruct_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_reconstruct.cpp
  DEPS lithoscan::processing_confocal lithoscan::sim_confocal lithoscan::hal)
lithoscan_test(reconstruct_cli_tests LABEL integration TIMEOUT 900
  SOURCES test_reconstruct_cli.cpp
  DEPS lithoscan::formats TIFF::TIFF nlohmann_json::nlohmann_json)
add_dependencies(reconstruct_cli_tests lithoscan)
# The growing model (issue 18): preview.bin, the incremental vertex clustering, generations slab by slab.
lithoscan_test(live_preview_tests LABEL integration TIMEOUT 120
  SOURCES test_live_preview.cpp
  DEPS lithoscan::processing_confocal lithoscan::formats)

lithoscan_test(laser_scan_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_laser_scan.cpp
  DEPS lithoscan::acquisition lithoscan::backends nlohmann_json::nlohmann_json)
lithoscan_test(landxml_dxf_cli_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_landxml_dxf_cli.cpp
  DEPS lithoscan::models lithoscan::formats PkgConfig::DXFLIB nlohmann_json::nlohmann_json)
add_dependencies(landxml_dxf_cli_integration_tests lithoscan)
lithoscan_test(tunnel_cli_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_tunnel_cli.cpp
  DEPS lithoscan::models lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(tunnel_cli_integration_tests lithoscan)
lithoscan_test(tunnel_tiles_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_tunnel_tiles.cpp
  DEPS lithoscan::formats lithoscan::processing_mesh nlohmann_json::nlohmann_json)
add_dependencies(tunnel_tiles_integration_tests lithoscan)
lithoscan_test(thickness_cli_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_thickness_cli.cpp
  DEPS lithoscan::models lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(thickness_cli_integration_tests lithoscan)
lithoscan_test(traces_integration_tests LABEL integration TIMEOUT 900
  SOURCES test_traces.cpp
  DEPS lithoscan::processing_traces lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json)
lithoscan_test(traces_cli_tests LABEL integration TIMEOUT 900
  SOURCES test_traces_cli.cpp
  DEPS lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(traces_cli_tests lithoscan)
# lithoscan convert / inspect and the LAS / E57 inputs and outputs of the offline commands.
lithoscan_test(formats_cli_tests LABEL integration TIMEOUT 300
  SOURCES test_formats_cli.cpp
  DEPS lithoscan::formats)
add_dependencies(formats_cli_tests lithoscan)
# Discontinuity sets against the slope simulator's truth, the JFM patch, bad input, the step and the CLI.
lithoscan_test(sets_integration_tests LABEL integration TIMEOUT 600
  SOURCES test_sets.cpp
  DEPS lithoscan::processing_sets lithoscan::processing_steps lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(sets_integration_tests lithoscan)
# lithoscan stitch on tiles cut from the real bead stack with known shifts and noise; bad input.
lithoscan_test(stitch_cli_tests LABEL integration TIMEOUT 300
  SOURCES test_stitch_cli.cpp
  DEPS lithoscan::formats nlohmann_json::nlohmann_json fmt::fmt)
add_dependencies(stitch_cli_tests lithoscan)
# lithoscan simulate-stations | register (issue 22): a simulated survey registered against its truth;
# bad input; the register step live in lithoscan scan.
lithoscan_test(register_cli_tests LABEL integration TIMEOUT 300
  SOURCES test_register_cli.cpp
  DEPS lithoscan::models nlohmann_json::nlohmann_json)
add_dependencies(register_cli_tests lithoscan)

# Tile scans and time series on the simulated stage: files, positions, truth, refusals, resume.
lithoscan_test(tile_scan_integration_tests LABEL integration TIMEOUT 300
  SOURCES test_tile_scan.cpp
  DEPS lithoscan::acquisition lithoscan::backends lithoscan::formats nlohmann_json::nlohmann_json)
# lithoscan calibrate-stage on a rotated, flipped, scaled simulated stage; the tile scan before and after.
lithoscan_test(stage_calibration_tests LABEL integration TIMEOUT 300
  SOURCES test_stage_calibration.cpp
  DEPS lithoscan::acquisition lithoscan::backends lithoscan::formats nlohmann_json::nlohmann_json)
add_dependencies(stage_calibration_tests lithoscan)
# ... and through lithoscand (kill -9 mid-mosaic, restart) and the CLI.
lithoscan_test(tile_scan_daemon_tests LABEL integration TIMEOUT 300
  SOURCES test_tile_scan_daemon.cpp
  DEPS lithoscan::daemon lithoscan::formats PkgConfig::HTTPLIB yaml-cpp nlohmann_json::nlohmann_json)
target_compile_definitions(tile_scan_daemon_tests PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
add_dependencies(tile_scan_daemon_tests lithoscand lithoscan)

# Named crash points (core/crash_point.hpp): 20 seeded kill -9 moments, restart, resume, the offline model.
lithoscan_test(crash_points_tests LABEL integration TIMEOUT 300
  SOURCES test_crash_points.cpp
  DEPS lithoscan::formats PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
target_compile_definitions(crash_points_tests PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
add_dependencies(crash_points_tests lithoscand lithoscan)

# The soak (tools/soak.py) at 20 runs: random faults, SIGTERM and kill -9 restarts, every run final with its
# reason, nothing announced lost. `make soak` runs 500 and compares the resources.
# Its last restart lives run on a Modbus stage (lithoscan-modbus-sim) and a udp-lidar (lithoscan-vlp16-sim).
set(soak_hw --hw-fraction 0)
if(TARGET lithoscan-modbus-sim AND TARGET lithoscan-vlp16-sim)
  set(soak_hw --modbus-sim "$<TARGET_FILE:lithoscan-modbus-sim>" --vlp16-sim "$<TARGET_FILE:lithoscan-vlp16-sim>")
endif()
add_test(NAME Soak.TwentyMixedRunsWithFaultsAndRestartsEndDefinedAndLoseNothing
  COMMAND /usr/bin/python3 "${PROJECT_SOURCE_DIR}/tools/soak.py" --lithoscand "$<TARGET_FILE:lithoscand>" --runs 20 --max-life-s 1.5
          ${soak_hw})
set_tests_properties(Soak.TwentyMixedRunsWithFaultsAndRestartsEndDefinedAndLoseNothing PROPERTIES LABELS integration TIMEOUT 300)

# lithoscan batch (issue 26): local tasks, retries, timeouts and refusals; then the same job through a
# real one-node Slurm (munged, slurmctld, slurmd) that a fixture starts and stops (skips without it).
add_test(NAME Batch.LocalTasksRetriesTimeoutsAndRefusals
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/batch_tests.py" local "$<TARGET_FILE:lithoscan>")
set_tests_properties(Batch.LocalTasksRetriesTimeoutsAndRefusals PROPERTIES LABELS integration TIMEOUT 300)
set(LITHOSCAN_SLURM_DIR "${CMAKE_CURRENT_BINARY_DIR}/slurm-cluster")
add_test(NAME SlurmCluster.Start COMMAND sh "${CMAKE_SOURCE_DIR}/tests/slurm/slurm_cluster.sh" start "${LITHOSCAN_SLURM_DIR}")
add_test(NAME SlurmCluster.Stop COMMAND sh "${CMAKE_SOURCE_DIR}/tests/slurm/slurm_cluster.sh" stop "${LITHOSCAN_SLURM_DIR}")
set_tests_properties(SlurmCluster.Start PROPERTIES FIXTURES_SETUP slurm LABELS integration TIMEOUT 60)
set_tests_properties(SlurmCluster.Stop PROPERTIES FIXTURES_CLEANUP slurm LABELS integration TIMEOUT 60)
add_test(NAME Batch.SlurmArrayAndMergeGiveTheLocalOutputs
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/batch_tests.py" slurm "$<TARGET_FILE:lithoscan>" "${LITHOSCAN_SLURM_DIR}")
set_tests_properties(Batch.SlurmArrayAndMergeGiveTheLocalOutputs PROPERTIES
  FIXTURES_REQUIRED slurm LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 600)
add_test(NAME Batch.ATunnelByChainageTilesGivesTheOneProcessFilesLocallyAndOnSlurm
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/batch_tests.py" tunnel "$<TARGET_FILE:lithoscan>" "${LITHOSCAN_SLURM_DIR}" "${PROJECT_SOURCE_DIR}")
set_tests_properties(Batch.ATunnelByChainageTilesGivesTheOneProcessFilesLocallyAndOnSlurm PROPERTIES
  FIXTURES_REQUIRED slurm LABELS integration TIMEOUT 600)
add_test(NAME Batch.DaemonOffloadsProcessingToSlurm
  COMMAND /usr/bin/python3 "${CMAKE_CURRENT_SOURCE_DIR}/batch_tests.py" daemon "$<TARGET_FILE:lithoscan>" "${LITHOSCAN_SLURM_DIR}" "$<TARGET_FILE:lithoscand>")
set_tests_properties(Batch.DaemonOffloadsProcessingToSlurm PROPERTIES
  FIXTURES_REQUIRED slurm LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 600)

# The stitch step during a tile scan (issue 21): CLI and lithoscand, positions against truth.json,
# fused.ome.zarr read by python3-zarr, reconstruct of the mosaic, lithoscan process, refusals.
lithoscan_test(stitch_step_tests LABEL integration TIMEOUT 300
  SOURCES test_stitch_step.cpp
  DEPS lithoscan::daemon lithoscan::formats PkgConfig::HTTPLIB yaml-cpp nlohmann_json::nlohmann_json)
target_compile_definitions(stitch_step_tests PRIVATE LITHOSCAND="$<TARGET_FILE:lithoscand>")
add_dependencies(stitch_step_tests lithoscand lithoscan)
