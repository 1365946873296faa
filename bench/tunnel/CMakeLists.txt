# SPDX-License-Identifier: GPL-3.0-or-later
# Tunnel benchmarks (BENCHMARKS.md, section "Tunnel"). PCL and CGAL appear only in peers_pcl.cpp and
# peers_cgal.cpp; both are peers, never linked into the product.
find_package(PCL 1.13 QUIET COMPONENTS common filters surface search kdtree)
find_package(CGAL QUIET)
add_executable(tunnel_design_mesh design_mesh.cpp)
target_link_libraries(tunnel_design_mesh PRIVATE lithoscan::core lithoscan::models lithoscan::formats)
lithoscan_target_warnings(tunnel_design_mesh)
if(PCL_FOUND AND CGAL_FOUND)
  add_executable(bench_tunnel bench_tunnel.cpp peers_pcl.cpp peers_cgal.cpp)
  target_include_directories(bench_tunnel SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(bench_tunnel PRIVATE ${PCL_DEFINITIONS})
  target_link_libraries(bench_tunnel PRIVATE lithoscan::processing_tunnel lithoscan::processing_mesh lithoscan::models lithoscan::sim_laser_scanner lithoscan::formats ${PCL_LIBRARIES} CGAL::CGAL)
  lithoscan_target_warnings(bench_tunnel)
else()
  message(STATUS "bench_tunnel skipped: PCL ${PCL_FOUND}, CGAL ${CGAL_FOUND} (tools/install-deps.sh installs both)")
endif()
