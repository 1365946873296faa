# SPDX-License-Identifier: GPL-3.0-or-later
lithoscan_test(core_unit_tests LABEL unit
  SOURCES test_config.cpp test_bounded_queue.cpp test_frame.cpp test_huge_pages.cpp test_parallel.cpp
  DEPS lithoscan::core)
lithoscan_test(models_unit_tests LABEL unit
  SOURCES test_tunnel_design.cpp test_pore_model.cpp
  DEPS lithoscan::models)
lithoscan_test(landxml_unit_tests LABEL unit
  SOURCES test_landxml.cpp
  DEPS lithoscan::models)
lithoscan_test(hal_unit_tests LABEL unit
  SOURCES test_property.cpp test_device.cpp test_optics.cpp
  DEPS lithoscan::hal)
lithoscan_test(formats_unit_tests LABEL unit
  SOURCES test_ome_tiff.cpp test_ply.cpp test_point_cloud_io.cpp test_las.cpp test_laz.cpp test_e57.cpp test_cloud_mutations.cpp test_ome_zarr.cpp
  DEPS lithoscan::formats TIFF::TIFF)
lithoscan_test(dxf_unit_tests LABEL unit
  SOURCES test_dxf.cpp
  DEPS lithoscan::processing_tunnel lithoscan::formats lithoscan::models PkgConfig::DXFLIB nlohmann_json::nlohmann_json)
lithoscan_test(acquisition_unit_tests LABEL unit
  SOURCES test_plan.cpp test_validation.cpp test_phantom.cpp test_plan_output.cpp
  DEPS lithoscan::acquisition lithoscan::backends lithoscan::sim_confocal)
lithoscan_test(processing_unit_tests LABEL unit
  SOURCES test_summary.cpp test_image.cpp test_marching_cubes.cpp test_mesh_toolkit.cpp test_metrics.cpp test_live_grey.cpp
  DEPS lithoscan::processing_summary lithoscan::formats lithoscan::processing_image lithoscan::processing_mesh lithoscan::processing_metrics
    nlohmann_json::nlohmann_json)
lithoscan_test(processing_runner_unit_tests LABEL unit
  SOURCES test_processing_runner.cpp
  DEPS lithoscan::processing_runner lithoscan::acquisition CLI11::CLI11 nlohmann_json::nlohmann_json)
lithoscan_test(daemon_unit_tests LABEL unit
  SOURCES test_daemon_parts.cpp
  DEPS lithoscan::daemon nlohmann_json::nlohmann_json)
lithoscan_test(laser_scanner_unit_tests LABEL unit
  SOURCES test_laser_scanner_sim.cpp
  DEPS lithoscan::backends lithoscan::sim_laser_scanner lithoscan::formats)
lithoscan_test(tunnel_unit_tests LABEL unit
  SOURCES test_tunnel_delaunay.cpp test_tunnel_stages.cpp test_tunnel_tiles.cpp
  DEPS lithoscan::processing_tunnel lithoscan::processing_mesh lithoscan::formats PNG::PNG)
# Issue 22: lining thickness (simulator and measurement), control-point transforms, CRS in LAS and E57.
lithoscan_test(thickness_unit_tests LABEL unit
  SOURCES test_thickness_georef.cpp
  DEPS lithoscan::processing_tunnel lithoscan::sim_laser_scanner lithoscan::formats lithoscan::models)
# Trace extraction's image stages (no CGAL) against references and OpenCV ximgproc; the slope scene.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc ximgproc)
lithoscan_test(traces_unit_tests LABEL unit
  SOURCES test_traces_stages.cpp test_slope_scene.cpp
  DEPS lithoscan::processing_traces_image lithoscan::sim_slope lithoscan::formats nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_ximgproc)

# Discontinuity sets: clustering and Fisher statistics against slow references, the stereonet projection.
lithoscan_test(sets_unit_tests LABEL unit
  SOURCES test_sets.cpp
  DEPS lithoscan::processing_sets_core)
# Stitching of tile scans: phase correlation on real crops, a textureless link, the global fit.
lithoscan_test(stitch_unit_tests LABEL unit
  SOURCES test_stitch.cpp
  DEPS lithoscan::processing_stitch lithoscan::formats)

# The stage-to-image calibration: decomposition, inverse, the file, refusals.
lithoscan_test(stage_calibration_unit_tests LABEL unit
  SOURCES test_stage_calibration_unit.cpp
  DEPS lithoscan::hal)

# Tile scan and time-series plans (tiles:, timelapse:): parsing, layout, refusals.
lithoscan_test(tile_plan_unit_tests LABEL unit
  SOURCES test_tile_plan.cpp
  DEPS lithoscan::acquisition nlohmann_json::nlohmann_json)

# Bounded quadric edge collapse and the vertex Hausdorff distance (issue 23) on marching-cubes shapes.
lithoscan_test(decimate_unit_tests LABEL unit
  SOURCES test_decimate.cpp
  DEPS lithoscan::processing_mesh)

# Multi-station registration (issue 22) against the simulator's true poses; the smooth tunnel's
# unconstrained axis; the station-pose CSV.
lithoscan_test(register_unit_tests LABEL unit
  SOURCES test_register.cpp
  DEPS lithoscan::processing_register lithoscan::sim_laser_scanner lithoscan::models)

# The processing runner on tile scans (issue 21): TileStep begin/end, one-stack steps after a FusedSource.
lithoscan_test(tile_steps_unit_tests LABEL unit
  SOURCES test_tile_steps.cpp
  DEPS lithoscan::processing_runner fmt::fmt)
