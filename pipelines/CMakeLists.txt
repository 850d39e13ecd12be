# xcal_pipelines: simulate, run and the report; the xcal executable; benchmarks and fuzzers.
add_library(xcal_pipelines)
target_sources(xcal_pipelines PRIVATE
    brief_report.cpp
    calibration_product.cpp
    cli_checks.cpp
    flash_scan.cpp
    hillshade.cpp
    limb_scan.cpp
    limb_track.cpp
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
# The flash decoder child of `xcal run` (pipelines/isolated_decode.hpp), beside xcal, built to
# start fast (every decode starts one; docs/performance.md, "Isolated flash decoding"): from the
# few lidar sources decoding needs (they use neither TBB nor OpenCV), with Debian's static
# libhdf5 (1.10.8 like the shared one, which loads 35 other libraries, curl's and OpenSSL's among
# them), else the shared one, and a static libstdc++: its start 19 -> 2 ms of CPU.
add_executable(xcal-decode-flash decoder/main.cpp isolated_decode.cpp
    ${PROJECT_SOURCE_DIR}/lidar/flash_frames_io.cpp ${PROJECT_SOURCE_DIR}/lidar/io_util.cpp
    ${PROJECT_SOURCE_DIR}/lidar/shots.cpp ${PROJECT_SOURCE_DIR}/lidar/telemetry_csv.cpp)
target_include_directories(xcal-decode-flash PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(xcal-decode-flash PRIVATE Eigen3::Eigen)
get_filename_component(xcal_hdf5_dir "${HDF5_C_LIBRARY_hdf5}" DIRECTORY)
find_library(XCAL_HDF5_STATIC NAMES libhdf5.a HINTS ${xcal_hdf5_dir} NO_DEFAULT_PATH)
find_library(XCAL_SZ_STATIC NAMES libsz.a)
find_library(XCAL_AEC_STATIC NAMES libaec.a)
find_library(XCAL_Z_STATIC NAMES libz.a)
if(XCAL_HDF5_STATIC AND XCAL_SZ_STATIC AND XCAL_AEC_STATIC AND XCAL_Z_STATIC)
  target_include_directories(xcal-decode-flash PRIVATE ${HDF5_INCLUDE_DIRS})
  target_link_libraries(xcal-decode-flash PRIVATE ${XCAL_HDF5_STATIC} ${XCAL_SZ_STATIC}
                        ${XCAL_AEC_STATIC} ${XCAL_Z_STATIC} m dl)
else()
  message(STATUS "no static libhdf5: xcal-decode-flash links the shared one (slower to start)")
  target_link_libraries(xcal-decode-flash PRIVATE HDF5::HDF5)
endif()
target_link_options(xcal-decode-flash PRIVATE -Wl,--as-needed -static-libstdc++ -static-libgcc)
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
