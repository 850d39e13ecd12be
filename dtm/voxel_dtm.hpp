// The voxelised DTM (registration target): the terrain resampled on a regular voxel grid
// (10 cm by default) as points with normals, restricted to a region of interest, with OLA
// point clouds mergeable into it. 64-bit voxel keys and double sums, so a 500 m body at 10 cm
// works (PCL's VoxelGrid overflows int32 keys beyond ~129 m at 10 cm).
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "dtm/mesh.hpp"

namespace xcal::dtm {

struct VoxelDtm {
  double voxel_m = 0.10;
  std::vector<Eigen::Vector3d> points_A;   ///< one per occupied voxel: mean of its samples
  std::vector<Eigen::Vector3d> normals_A;  ///< unit, outward; same size as points_A
  std::size_t num_from_mesh = 0;           ///< voxels fed by the mesh
  std::size_t num_from_clouds = 0;         ///< voxels fed only by merged point clouds

  std::size_t size() const { return points_A.size(); }
};

}  // namespace xcal::dtm
