cmake_minimum_required(VERSION 3.20)
project(xcal VERSION 0.1.0 LANGUAGES C CXX)

# Release by default only when the user chose no build type (and no multi-config generator).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(XCAL_BUILD_TESTS "Build the GoogleTest suite" ON)
option(XCAL_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)
option(XCAL_FUZZ "Build libFuzzer targets (needs clang)" OFF)

add_compile_options(-Wall -Wextra)

# PCL's CMake config drags in VTK (and through it MPI) on Debian; the PCL modules xcal uses
# (common, kdtree, search, filters, registration, features) do not need VTK.
set(CMAKE_DISABLE_FIND_PACKAGE_VTK ON)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(TBB REQUIRED)
find_package(embree 3 REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(nlohmann_json REQUIRED)
find_package(fmt REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(PkgConfig REQUIRED)
pkg_check_modules(TOMLPP REQUIRED IMPORTED_TARGET tomlplusplus)

add_compile_definitions(XCAL_VERSION="${PROJECT_VERSION}")

add_subdirectory(lidar)
add_subdirectory(dtm)
add_subdirectory(registration)
add_subdirectory(pipelines)

if(XCAL_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_subdirectory(tests)
endif()
