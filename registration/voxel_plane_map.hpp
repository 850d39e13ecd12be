// The registration target as a voxel hash map of local planes (kiss-icp style correspondences):
// the voxelised DTM's points (10 cm samples with normals, OLA clouds merged in) binned into
// coarser cells, each cell holding the plane of its samples (centroid and mean normal). A query
// looks up the point's cell and its 26 neighbours by key and returns the plane with the nearest
// centroid: 27 hash probes instead of a tree descent. Built once per target; const queries are
// thread-safe. Equations and the choice of the cell size: docs/registration.md.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "dtm/voxel_dtm.hpp"

namespace xcal::registration {

struct VoxelPlaneMapOptions {
  /// Cell edge (m). The 27 cells around a point hold every centroid within one cell of it, so
  /// the cell is the symmetric correspondence reach: 1.5 m is 3 SD of a flash scan's ~0.5 m
  /// noise along the normal, and keeps the planes local (a 1.5 m cell of a 250 m sphere sags
  /// 1 mm). > 0.
  double cell_m = 1.5;
  /// A cell with fewer target samples has no plane (a corner clipped by the region's box or a
  /// sliver of surface: its centroid and normal would rest on one or two samples). >= 1.
  std::size_t min_points = 3;
  /// One message per broken rule.
  std::vector<std::string> validate() const;
};

/// A cell's plane: centroid and unit normal (outward) of the target samples in it.
struct VoxelPlane {
  Eigen::Vector3d centroid_A = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal_A = Eigen::Vector3d::UnitZ();
  std::uint32_t num_points = 0;
};

class VoxelPlaneMap {
 public:
  static constexpr std::uint32_t kNoPlane = std::numeric_limits<std::uint32_t>::max();

  /// Bins the target's samples (in their order: the planes do not depend on threads). Throws
  /// std::invalid_argument when the options are invalid, points and normals differ in size, a
  /// point or normal is not finite, or the target spans more than 2^20 cells along an axis.
  explicit VoxelPlaneMap(const dtm::VoxelDtm& target, const VoxelPlaneMapOptions& options = {});

  struct Match {
    std::uint32_t plane = kNoPlane;  ///< into planes(); kNoPlane: no plane in the 27 cells
    double distance_m = std::numeric_limits<double>::infinity();  ///< point to centroid
  };
  /// The plane whose centroid is nearest to point_A among the point's cell and its 26
  /// neighbours (ties: the lower plane index). Non-finite points match nothing.
  Match nearest(const Eigen::Vector3d& point_A) const;
  /// Signed distance n . (point_A - centroid) to plane `plane` (positive outside the surface).
  double point_to_plane_m(const Eigen::Vector3d& point_A, std::uint32_t plane) const {
    const VoxelPlane& p = planes_[plane];
    return p.normal_A.dot(point_A - p.centroid_A);
  }

  const std::vector<VoxelPlane>& planes() const { return planes_; }
  std::size_t size() const { return planes_.size(); }
  bool empty() const { return planes_.empty(); }
  double cell_m() const { return cell_m_; }
  std::size_t num_target_points() const { return num_target_points_; }

 private:
  bool cell_of(const Eigen::Vector3d& point_A, Eigen::Matrix<std::int64_t, 3, 1>* cell) const;
  std::uint32_t find(std::uint64_t key) const;

  double cell_m_ = 1.0;
  Eigen::Vector3d origin_A_ = Eigen::Vector3d::Zero();  // corner of cell (0, 0, 0)
  std::vector<VoxelPlane> planes_;
  // Open addressing, linear probing: keys_[slot] (kEmpty when free) -> slots_[slot] plane index.
  std::vector<std::uint64_t> keys_;
  std::vector<std::uint32_t> slots_;
  std::uint64_t mask_ = 0;
  std::size_t num_target_points_ = 0;
};

}  // namespace xcal::registration
