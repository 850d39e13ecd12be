# xcal_dtm: shape-model I/O and checks, the Embree scene (double refinement), the CGAL
# reference tracer, the voxelised DTM and synthetic terrain.
file(GLOB XCAL_DTM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(NOT XCAL_DTM_SOURCES)
  # Until the module has sources of its own.
  file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/empty.cpp "")
  set(XCAL_DTM_SOURCES ${CMAKE_CURRENT_BINARY_DIR}/empty.cpp)
endif()
add_library(xcal_dtm ${XCAL_DTM_SOURCES})
# CGAL is header-only here (Simple_cartesian<double> needs no exact arithmetic; gmp/mpfr are
# linked for the headers' references). Its headers stay out of the public ones.
target_compile_definitions(xcal_dtm PRIVATE CGAL_DISABLE_ROUNDING_MATH_CHECK)
target_link_libraries(xcal_dtm
  PUBLIC xcal_lidar Eigen3::Eigen
  PRIVATE embree TBB::tbb fmt::fmt gmp mpfr)
