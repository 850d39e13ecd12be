# One Google Benchmark program per subject: bench_<name>.cpp -> xcal_bench_<name>.
# PCL (peer of the ICP benchmark) is searched here only, so that the library build never needs it.
find_package(benchmark REQUIRED)
find_package(PCL QUIET COMPONENTS common kdtree search filters features registration)
# The SPICE reader's benchmark needs xcal_lidar and the mesh readers (no pipelines).
add_executable(xcal_bench_spice bench_spice.cpp)
target_link_libraries(xcal_bench_spice PRIVATE xcal_dtm xcal_lidar TBB::tbb)
set(XCAL_BENCH_SUBJECTS decoders dtm icp models run simulate)
foreach(subject ${XCAL_BENCH_SUBJECTS})
  add_executable(xcal_bench_${subject} bench_${subject}.cpp)
  target_link_libraries(xcal_bench_${subject} PRIVATE xcal_pipelines benchmark::benchmark
                        TBB::tbb fmt::fmt embree)
endforeach()
if(TARGET xcal_bench_icp AND PCL_FOUND)
  target_include_directories(xcal_bench_icp SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_link_libraries(xcal_bench_icp PRIVATE ${PCL_LIBRARIES})
  target_compile_definitions(xcal_bench_icp PRIVATE XCAL_HAVE_PCL=1)
  # PCL 1.13's float Eigen code trips GCC 12's -Warray-bounds inside its own headers.
  target_compile_options(xcal_bench_icp PRIVATE -Wno-array-bounds)
endif()
