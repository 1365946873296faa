# SPDX-License-Identifier: GPL-3.0-or-later
# Tests through CTest. Labels: unit (fast, no files beyond a temp dir; the sanitizer job runs these),
# integration (real files, the simulators, the CLI), hil (drivers against real protocol peers), browser
# (the operator console in headless Chromium).
# A test whose hardware or peer is absent skips: exit code 77, or GTEST_SKIP() in a gtest.
find_package(GTest REQUIRED)
include(GoogleTest)

add_custom_target(unit-tests)

add_library(lithoscan_test_support STATIC support/test_support.cpp)
target_include_directories(lithoscan_test_support PUBLIC support)
target_link_libraries(lithoscan_test_support PUBLIC lithoscan::core GTest::gtest)
target_compile_definitions(lithoscan_test_support PUBLIC
  LITHOSCAN_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  LITHOSCAN_BINARY_DIR="${PROJECT_BINARY_DIR}"
  LITHOSCAN_CLI="$<TARGET_FILE:lithoscan>")
lithoscan_target_warnings(lithoscan_test_support)

# The LD_PRELOAD shim of the storage-fault tests (tests/integration/test_storage_faults.cpp).
add_library(lithoscan_fault_shim MODULE support/storage_fault_shim.c)
target_link_libraries(lithoscan_fault_shim PRIVATE ${CMAKE_DL_LIBS})
set_target_properties(lithoscan_fault_shim PROPERTIES C_STANDARD 11)

# lithoscan_test(<name> LABEL unit|integration|hil [more labels] SOURCES ... DEPS ... [TIMEOUT s])
function(lithoscan_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "LABEL;SOURCES;DEPS" ${ARGN})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 300)
  endif()
  add_executable(${name} ${T_SOURCES})
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/tests")
  target_link_libraries(${name} PRIVATE lithoscan_test_support GTest::gtest_main ${T_DEPS})
  lithoscan_target_warnings(${name})
  # The tests' own code at -O1 in optimised builds (the libraries under test keep the build type's -O3):
  # test bodies are gtest macros whose -O3 code generation cost a third of their compile time and
  # bought nothing. docs/build.md.
  target_compile_options(${name} PRIVATE $<$<CONFIG:Release,MinSizeRel>:-O1>)
  list(GET T_LABEL 0 first_label)
  if(NOT first_label STREQUAL "unit")
    # Integration and hardware tests each define their own small helpers (cli(), the daemon's
    # profile, ...) in an anonymous namespace: they are compiled one file a unit.
    set_target_properties(${name} PROPERTIES UNITY_BUILD OFF)
  endif()
  gtest_discover_tests(${name}
    DISCOVERY_TIMEOUT 60
    TEST_LIST ${name}_TESTS
    PROPERTIES LABELS "${first_label}" TIMEOUT ${T_TIMEOUT} SKIP_REGULAR_EXPRESSION "\\[  SKIPPED \\]")
  list(LENGTH T_LABEL label_count)
  if(label_count GREATER 1)
    # gtest_discover_tests passes one label only; a second include, read after its own, sets them all.
    set(script "${CMAKE_CURRENT_BINARY_DIR}/${name}_labels.cmake")
    file(WRITE "${script}" "if(${name}_TESTS)\n  set_tests_properties(\${${name}_TESTS} PROPERTIES LABELS \"${T_LABEL}\")\nendif()\n")
    set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES "${script}")
  endif()
  if("unit" IN_LIST T_LABEL)
    add_dependencies(unit-tests ${name})
  endif()
endfunction()

add_subdirectory(unit)
add_subdirectory(hil)  # in the unit-tests-only build, only its tests labelled unit
add_subdirectory(fuzz)  # the fuzz harnesses: replayed here (LABEL unit), fuzzed by tools/fuzz.sh
if(NOT LITHOSCAN_UNIT_TESTS_ONLY)
  add_subdirectory(integration)
  add_subdirectory(browser)
  add_subdirectory(python)
endif()
