cmake_minimum_required(VERSION 3.18)
project(beaconloc VERSION 0.1.0 LANGUAGES CXX)

# beaconloc: a C++17 core (no Python in it) + optional nanobind bindings.
#   cmake -S . -B build && cmake --build build && ctest --test-dir build
# A robot's C++ program links the target beaconloc::core (add_subdirectory or
# find_package(beaconloc) after `cmake --install`).

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(BEACONLOC_BUILD_TESTS "Build the GoogleTest tests" ON)
option(BEACONLOC_BUILD_EXAMPLES "Build the example programs" ON)
option(BEACONLOC_BUILD_BENCH "Build the C++ benchmarks of bench/ (run by hand, not by ctest)" ON)
option(BEACONLOC_BUILD_PYTHON "Build the Python extension (set by scikit-build-core)" OFF)
if(SKBUILD)
  set(BEACONLOC_BUILD_PYTHON ON)
  set(BEACONLOC_BUILD_TESTS OFF)
  set(BEACONLOC_BUILD_EXAMPLES OFF)
  set(BEACONLOC_BUILD_BENCH OFF)
endif()

file(GLOB BEACONLOC_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/*.cpp)
add_library(beaconloc_core STATIC ${BEACONLOC_CORE_SOURCES})
add_library(beaconloc::core ALIAS beaconloc_core)
set_target_properties(beaconloc_core PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME core)
target_include_directories(beaconloc_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/cpp/include>
  $<INSTALL_INTERFACE:include>)
target_compile_features(beaconloc_core PUBLIC cxx_std_17)
target_compile_definitions(beaconloc_core PUBLIC BEACONLOC_VERSION="${PROJECT_VERSION}")
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(beaconloc_core PRIVATE -Wall -Wextra -Wpedantic $<$<CONFIG:Release>:-O3>)
endif()

if(NOT BEACONLOC_BUILD_PYTHON)
  include(GNUInstallDirs)
  install(TARGETS beaconloc_core EXPORT beaconlocTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
  install(DIRECTORY cpp/include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(EXPORT beaconlocTargets NAMESPACE beaconloc:: FILE beaconlocConfig.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/beaconloc)
endif()

if(BEACONLOC_BUILD_EXAMPLES)
  add_executable(beaconloc_example cpp/examples/localize_example.cpp)
  target_link_libraries(beaconloc_example PRIVATE beaconloc::core)
endif()

if(BEACONLOC_BUILD_BENCH)
  # e.g. ./build/cpp/bench_pipeline_core [--save FILE | --compare FILE]; built with the tests so that
  # they keep compiling (bench_identify_core also reads a private header of cpp/src)
  foreach(b bench_pipeline_core bench_detect_core bench_identify_core bench_solve_core)
    add_executable(${b} bench/${b}.cpp)
    target_link_libraries(${b} PRIVATE beaconloc::core)
  endforeach()
endif()

if(BEACONLOC_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  file(GLOB BEACONLOC_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/tests/*.cpp)
  add_executable(beaconloc_tests ${BEACONLOC_TEST_SOURCES})
  target_link_libraries(beaconloc_tests PRIVATE beaconloc::core GTest::gtest GTest::gtest_main)
  include(GoogleTest)
  gtest_discover_tests(beaconloc_tests)
  if(BEACONLOC_BUILD_EXAMPLES)
    add_test(NAME example_runs COMMAND beaconloc_example)
  endif()
endif()

if(BEACONLOC_BUILD_PYTHON)
  find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
  execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
  find_package(nanobind CONFIG REQUIRED)
  file(GLOB BEACONLOC_BINDING_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bindings/*.cpp)
  nanobind_add_module(_core NB_STATIC ${BEACONLOC_BINDING_SOURCES})
  target_link_libraries(_core PRIVATE beaconloc::core)
  install(TARGETS _core LIBRARY DESTINATION beaconloc)
endif()
