# xcal_registration: outlier removal, robust ICP, estimation and statistics.
find_package(nanoflann REQUIRED)
add_library(xcal_registration)
target_sources(xcal_registration PRIVATE
    calibration.cpp
    calibration_icp.cpp
    flash_calibration.cpp
    icp.cpp
    jackknife.cpp
    limb_crossings.cpp
    outliers.cpp
    range_jumps.cpp
    savitzky_golay.cpp
    statistics.cpp
    trajectory_correction.cpp
    voxel_plane_map.cpp)
# nanoflann stays PRIVATE: PlaneTarget hides the KD-tree behind a pimpl.
target_link_libraries(xcal_registration
  PUBLIC xcal_dtm xcal_lidar Eigen3::Eigen
  PRIVATE TBB::tbb fmt::fmt nanoflann::nanoflann)
