# xcal_registration: outlier removal, robust ICP, estimation and statistics.
find_package(nanoflann REQUIRED)
file(GLOB XCAL_REG_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(NOT XCAL_REG_SOURCES)
  # Until the module has sources of its own.
  file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/empty.cpp "")
  set(XCAL_REG_SOURCES ${CMAKE_CURRENT_BINARY_DIR}/empty.cpp)
endif()
add_library(xcal_registration ${XCAL_REG_SOURCES})
# nanoflann stays PRIVATE: PlaneTarget hides the KD-tree behind a pimpl.
target_link_libraries(xcal_registration
  PUBLIC xcal_dtm xcal_lidar Eigen3::Eigen
  PRIVATE TBB::tbb fmt::fmt nanoflann::nanoflann)
