# xcal_pipelines: simulate, run and the report; the xcal executable; benchmarks and fuzzers.
add_library(xcal_pipelines)
target_sources(xcal_pipelines PRIVATE
    brief_report.cpp
    calibration_product.cpp
    cli_checks.cpp
    flash_scan.cpp
    limb_scan.cpp
    isolated_decode.cpp
    ola_scan.cpp
    report_json.cpp
    run.cpp
    run_context.cpp
    scan_outputs.cpp
    scan_settings.cpp
    sim_limb.cpp
    sim_spice.cpp
    sim_world.cpp
    simulate.cpp
    validate.cpp)
target_link_libraries(xcal_pipelines
  PUBLIC xcal_registration xcal_dtm xcal_lidar Eigen3::Eigen
  PRIVATE TBB::tbb fmt::fmt nlohmann_json::nlohmann_json PkgConfig::TOMLPP
          opencv_core opencv_imgproc opencv_imgcodecs)
# report.html's figures come from scripts/report.py; XCAL_SCRIPTS_DIR in the environment
# overrides this (an installed xcal).
target_compile_definitions(xcal_pipelines PRIVATE XCAL_SCRIPTS_DIR="${PROJECT_SOURCE_DIR}/scripts")

add_executable(xcal main.cpp)
target_link_libraries(xcal PRIVATE xcal_pipelines CLI11::CLI11 fmt::fmt TBB::tbb)
# The flash decoder child of `xcal run` (pipelines/isolated_decode.hpp), beside xcal: only what
# decoding needs (--as-needed drops the libraries no object uses), so that it starts fast.
add_executable(xcal-decode-flash decoder/main.cpp isolated_decode.cpp)
target_link_libraries(xcal-decode-flash PRIVATE xcal_lidar)
target_link_options(xcal-decode-flash PRIVATE -Wl,--as-needed)
add_dependencies(xcal xcal-decode-flash)

if(XCAL_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
if(XCAL_FUZZ)
  add_subdirectory(fuzz)
endif()

# The Python package `xcal` (pybind11 from Debian, docs/python.md): build/python/xcal/, with
# the pure-Python half copied beside the extension. Debian's interpreter, which has numpy.
if(EXISTS /usr/bin/python3 AND NOT PYTHON_EXECUTABLE)
  set(PYTHON_EXECUTABLE /usr/bin/python3 CACHE FILEPATH "Python for the xcal module")
endif()
find_package(pybind11 CONFIG QUIET)
if(pybind11_FOUND)
  # NO_EXTRAS: no link-time optimisation (its serial LTRANS warning) and no stripping.
  pybind11_add_module(_xcal NO_EXTRAS python/xcal_module.cpp)
  target_link_libraries(_xcal PRIVATE xcal_pipelines)
  set_target_properties(_xcal PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python/xcal)
  configure_file(python/xcal/__init__.py ${PROJECT_BINARY_DIR}/python/xcal/__init__.py COPYONLY)
  add_dependencies(_xcal xcal-decode-flash)
  target_compile_definitions(_xcal PRIVATE XCAL_DECODER_EXE="$<TARGET_FILE:xcal-decode-flash>")
else()
  message(STATUS "pybind11 not found: the Python module xcal is not built")
endif()
