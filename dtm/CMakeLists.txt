# xcal_dtm: shape-model I/O and checks, the Embree scene (double refinement), the CGAL
# reference tracer, the voxelised DTM and synthetic terrain.
add_library(xcal_dtm)
target_sources(xcal_dtm PRIVATE
    cgal_reference.cpp
    mesh_checks.cpp
    mesh_io.cpp
    ray_scene.cpp
    terrain.cpp
    voxel_dtm.cpp)
# CGAL is header-only here (Simple_cartesian<double> needs no exact arithmetic; gmp/mpfr are
# linked for the headers' references). Its headers stay out of the public ones.
target_compile_definitions(xcal_dtm PRIVATE CGAL_DISABLE_ROUNDING_MATH_CHECK)
target_link_libraries(xcal_dtm
  PUBLIC xcal_lidar Eigen3::Eigen
  PRIVATE embree TBB::tbb fmt::fmt gmp mpfr)
