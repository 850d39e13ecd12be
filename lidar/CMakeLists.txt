# xcal_lidar: time, frames, ephemerides, the campaign file, the decoders and the measurement
# models (the ray-traced model reaches the DTM only through lidar::SurfaceIntersector).
add_library(xcal_lidar)
target_sources(xcal_lidar PRIVATE
    aberration.cpp
    campaign.cpp
    ephemeris.cpp
    flash_frames.cpp
    flash_frames_io.cpp
    frames.cpp
    io_util.cpp
    measurement_model.cpp
    ola_l2.cpp
    shots.cpp
    spice_tables.cpp
    telemetry.cpp
    telemetry_csv.cpp
    time.cpp
    world.cpp
    # The native SPICE kernel reader (lidar/spice/, namespace xcal::lidar::spice).
    spice/daf.cpp
    spice/daf_writer.cpp
    spice/dsk.cpp
    spice/dsk_writer.cpp
    spice/kernel_set.cpp
    spice/pool.cpp
    spice/time_kernels.cpp)
# Includes are written from the repository root ("lidar/time.hpp"); every module links xcal_lidar.
target_include_directories(xcal_lidar PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(xcal_lidar
  PUBLIC Eigen3::Eigen
  PRIVATE TBB::tbb PkgConfig::TOMLPP HDF5::HDF5 fmt::fmt opencv_core opencv_imgproc)
# HDF5 also as a usage requirement: the lidar tests and the flash fuzzer write h5py-like files
# (variable-length strings, other integer widths) with the HDF5 C API themselves.
target_link_libraries(xcal_lidar INTERFACE HDF5::HDF5)
