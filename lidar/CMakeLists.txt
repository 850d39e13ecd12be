# xcal_lidar: time, frames, ephemerides, the campaign file, the decoders and the measurement
# models (the ray-traced model reaches the DTM only through lidar::SurfaceIntersector).
file(GLOB XCAL_LIDAR_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
# The native SPICE kernel reader (lidar/spice/, namespace xcal::lidar::spice).
file(GLOB XCAL_LIDAR_SPICE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/spice/*.cpp)
list(APPEND XCAL_LIDAR_SOURCES ${XCAL_LIDAR_SPICE_SOURCES})
add_library(xcal_lidar ${XCAL_LIDAR_SOURCES})
target_link_libraries(xcal_lidar
  PUBLIC Eigen3::Eigen
  PRIVATE TBB::tbb PkgConfig::TOMLPP HDF5::HDF5 fmt::fmt opencv_core opencv_imgproc)
# HDF5 also as a usage requirement: the lidar tests and the flash fuzzer write h5py-like files
# (variable-length strings, other integer widths) with the HDF5 C API themselves.
target_link_libraries(xcal_lidar INTERFACE HDF5::HDF5)
