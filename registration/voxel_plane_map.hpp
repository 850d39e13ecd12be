// The registration target as a voxel hash map (kiss-icp style correspondences): the voxelised
// DTM's samples (10 cm, each with its unit normal, OLA clouds merged in) binned into cells keyed
// by 64-bit integers, so that a query looks up the point's cell and its 26 neighbours instead of
// descending a tree. The cells are anisotropic, elongated along the target's mean normal (the
// view direction of a nadir-pointed instrument): a narrow reach across, where the answer is one
// of the nearest samples, and a long one along, where a flash pixel's metre-level noise lies.
// The answer is the sample "under" the point: the one whose tangent plane's foot of the point is
// nearest, among those within a normal distance; or, cheaper, the plane fitted to a cell's
// samples when the map is built, looked up in the point's column (cell_plane_under). Built once
// per target; const queries are thread-safe. Rules and the choice of the sizes:
// docs/registration.md.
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
  /// Cell size across the view direction (m): every sample within this of a point across the
  /// view direction is in the 27 cells; 3 samples of a 10 cm target, so the sample under the
  /// point (within 7 cm on the grid, within the point's tangential noise of ~0.3 m on a 30 deg
  /// slope) is always among them while a query sees ~100 samples. > 0.
  double cell_across_m = 0.3;
  /// Cell size along the view direction (m): the symmetric normal-distance reach of a query,
  /// 3 m, 4.5 SD of a flash pixel's noise (the GNC scans' ~0.65 m). > 0.
  double cell_along_m = 3.0;
  /// The cells' long axis (A frame; normalised here): the direction along which queries are
  /// displaced, e.g. a scan's mean line of sight. Zero: the target's mean normal.
  Eigen::Vector3d view_A = Eigen::Vector3d::Zero();
  /// One message per broken rule.
  std::vector<std::string> validate() const;
};

/// A target sample's tangent plane: a point on it and the unit outward normal.
struct VoxelPlane {
  Eigen::Vector3d centroid_A = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal_A = Eigen::Vector3d::UnitZ();
};

class VoxelPlaneMap {
 public:
  static constexpr std::uint32_t kNoPlane = std::numeric_limits<std::uint32_t>::max();

  /// Bins the target's samples (the order of the planes and of each cell's list is the
  /// target's: nothing depends on threads). The view direction is the normalised sum of the
  /// target's normals. Throws std::invalid_argument when the options are invalid, points and
  /// normals differ in size, a point or normal is not finite, the target has more than 2^32 - 1
  /// samples or spans more than 2^20 cells along an axis.
  explicit VoxelPlaneMap(const dtm::VoxelDtm& target, const VoxelPlaneMapOptions& options = {});

  struct Match {
    std::uint32_t plane = kNoPlane;  ///< into planes(); kNoPlane: nothing within reach
    double distance_m = std::numeric_limits<double>::infinity();  ///< tangential, see under()
  };
  /// The sample "under" point_A: among the samples of the point's cell and its 26 neighbours
  /// whose signed distance |n . (p - q)| is at most max_normal_m, the one minimising the
  /// tangential distance |(p - q) - n (n . (p - q))| (ties: the lower index). A point moved
  /// along the normal by noise keeps its sample (the Euclidean nearest sample of a point above a
  /// slope or a boulder would lie up-slope). Non-finite points match nothing.
  Match under(const Eigen::Vector3d& point_A, double max_normal_m) const;
  /// The same with the tangential distance taken across `axis_A` (unit) instead of each
  /// sample's normal: the sample nearest to the line through the point along axis_A, for a
  /// point whose error lies along that line (a pixel's range noise: axis = its line of sight).
  Match under(const Eigen::Vector3d& point_A, const Eigen::Vector3d& axis_A,
              double max_normal_m) const;
  /// The same question answered by the cells' planes (cell_planes(), kiss-icp style): among the
  /// cells of the point's column along the view direction (its cell and the two beside it along
  /// the view), or when none of them has a plane within max_normal_m of the point, the 27 cells
  /// around it, the cell plane whose centroid is nearest the line through point_A along
  /// axis_A (ties: the lower cell). A key lookup and three planes instead of ~100 samples.
  /// Match::plane indexes cell_planes().
  Match cell_plane_under(const Eigen::Vector3d& point_A, const Eigen::Vector3d& axis_A,
                         double max_normal_m) const;
  /// Signed distance n . (point_A - q) to the tangent plane of sample `plane` (positive outside).
  double point_to_plane_m(const Eigen::Vector3d& point_A, std::uint32_t plane) const {
    const VoxelPlane& p = planes_[plane];
    return p.normal_A.dot(point_A - p.centroid_A);
  }

  const std::vector<VoxelPlane>& planes() const { return planes_; }
  /// Per cell (in key order), the plane of its samples, fitted once when the map is built: the
  /// mean of their points and the normalised sum of their normals (docs/registration.md).
  const std::vector<VoxelPlane>& cell_planes() const { return cell_planes_; }
  std::size_t size() const { return planes_.size(); }
  bool empty() const { return planes_.empty(); }
  std::size_t num_cells() const { return cell_keys_.size(); }
  double cell_across_m() const { return cell_across_m_; }
  double cell_along_m() const { return cell_along_m_; }
  Eigen::Vector3d view_A() const { return axes_.col(2); }
  /// True when the cells' starts are a dense index over their index box (small targets), false
  /// when a query hashes each cell key; the answers are the same.
  bool dense() const { return dense_; }

 private:
  // The constructor's steps, in order.
  Eigen::Vector3d set_frame(const dtm::VoxelDtm& target, const VoxelPlaneMapOptions& options);
  void index_samples(const dtm::VoxelDtm& target, const Eigen::Vector3d& view);
  void fit_cell_planes(const Eigen::Vector3d& view);
  void build_dense_index();
  void build_hash();
  bool cell_of(const Eigen::Vector3d& point_A, Eigen::Matrix<std::int64_t, 3, 1>* cell) const;
  std::uint32_t find(std::uint64_t key) const;
  /// The index of the cell at integer indices `cell`, kNoPlane when it holds no sample.
  std::uint32_t cell_index(const Eigen::Matrix<std::int64_t, 3, 1>& cell) const;
  /// Calls visit(begin, end) for the member ranges of the 27 cells around `cell` (three rows of
  /// three cells along the first axis each when the layout is dense, else cell by cell).
  template <class Visit>
  void for_each_neighbour_range(const Eigen::Matrix<std::int64_t, 3, 1>& cell,
                                const Visit& visit) const;

  double cell_across_m_ = 0.3;
  double cell_along_m_ = 3.0;
  Eigen::Vector3d origin_A_ = Eigen::Vector3d::Zero();
  Eigen::Matrix3d axes_ = Eigen::Matrix3d::Identity();  // columns: across, across, view
  std::vector<VoxelPlane> planes_;
  // Cells: keys, and their samples as ranges [cell_begin_[c], cell_begin_[c + 1]) of members_.
  std::vector<std::uint64_t> cell_keys_;
  std::vector<std::uint32_t> cell_begin_;
  std::vector<std::uint32_t> members_;
  // The planes in members_' order: a query reads each cell's planes sequentially.
  std::vector<VoxelPlane> member_planes_;
  std::vector<VoxelPlane> cell_planes_;  // per cell: see cell_planes()
  // Dense layout (when the cells' index box holds at most kMaxDenseCells cells): dense_begin_[d]
  // is the first member of dense cell d = (ix - lo0) + nx (iy - lo1) + nx ny (iz - lo2), in
  // members_' order (the keys sort by z, y, x: the same order), so the three cells of a row
  // along x are one contiguous range and a query needs nine ranges and no hashing.
  bool dense_ = false;
  Eigen::Matrix<std::int64_t, 3, 1> dense_lo_ = Eigen::Matrix<std::int64_t, 3, 1>::Zero();
  Eigen::Matrix<std::int64_t, 3, 1> dense_size_ = Eigen::Matrix<std::int64_t, 3, 1>::Zero();
  std::vector<std::uint32_t> dense_begin_;
  std::vector<std::uint32_t> dense_cell_;  // dense cell d -> cell index, kNoPlane when empty
  // Open addressing, linear probing: slot_keys_[slot] (kEmpty when free) -> cell index.
  std::vector<std::uint64_t> slot_keys_;
  std::vector<std::uint32_t> slot_cells_;
  std::uint64_t mask_ = 0;
};

}  // namespace xcal::registration
