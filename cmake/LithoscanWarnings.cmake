# SPDX-License-Identifier: GPL-3.0-or-later
# Strict warnings on Lithoscan's own targets only (third-party headers are included as SYSTEM).
function(lithoscan_target_warnings target)
  target_compile_options(${target} PRIVATE
    -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor -Wold-style-cast -Wcast-align -Wunused
    -Woverloaded-virtual -Wdouble-promotion -Wformat=2 -Wimplicit-fallthrough)
  if(LITHOSCAN_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  if(LITHOSCAN_UNITY_BUILD)
    # In a unity unit the included .cpp files count as headers for GCC, and a class that uses a type of
    # their anonymous namespace is reported as if a header did it (-Wsubobject-linkage).
    if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
      target_compile_options(${target} PRIVATE -Wno-subobject-linkage)
    endif()
    # glibc's <resolv.h> (which cpp-httplib includes) defines `_res` as a macro, and Eigen names a
    # parameter `_res`: a unit in which a file with httplib comes before one with Eigen would not
    # compile. Nothing of ours uses the resolver's `_res`.
    set_property(TARGET ${target} PROPERTY UNITY_BUILD_CODE_BEFORE_INCLUDE "#undef _res")
  endif()
  if(LITHOSCAN_SANITIZE)
    # GCC 12's flow analysis reports std::variant/std::string members as maybe-uninitialized once the
    # sanitizers instrument them (false positives); the sanitizers themselves check the real thing.
    # -Wrestrict: GCC 12 reports std::string's inlined memcpy as overlapping by ~2^63 bytes under
    # -fsanitize (GCC bug 105329, a false positive), e.g. in formats/src/obj.cpp.
    target_compile_options(${target} PRIVATE -Wno-maybe-uninitialized -Wno-restrict)
  endif()
endfunction()

# lithoscan_module(<name> SOURCES ... DEPS ...): a library lithoscan_<name> with alias lithoscan::<name>,
# public headers in <dir>/include.
function(lithoscan_module name)
  cmake_parse_arguments(M "" "" "SOURCES;PUBLIC_DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(lithoscan_${name} ${M_SOURCES})
  add_library(lithoscan::${name} ALIAS lithoscan_${name})
  if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/include")
    target_include_directories(lithoscan_${name} PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/include")
  endif()
  target_link_libraries(lithoscan_${name} PUBLIC ${M_PUBLIC_DEPS} PRIVATE ${M_PRIVATE_DEPS})
  lithoscan_target_warnings(lithoscan_${name})
endfunction()
