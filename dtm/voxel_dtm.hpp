// The voxelised DTM (registration target): the terrain resampled on a regular voxel grid
// (10 cm by default) as points with normals, restricted to a region of interest, with OLA
// point clouds mergeable into it. 64-bit voxel keys and double sums, so a 500 m body at 10 cm
// works (PCL's VoxelGrid overflows int32 keys beyond ~129 m at 10 cm). Rules in docs/dtm.md.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <vector>

#include "dtm/mesh.hpp"

namespace xcal::dtm {

struct VoxelDtm {
  double voxel_m = 0.10;
  std::vector<Eigen::Vector3d> points_A;   ///< one per occupied voxel: mean of its samples
  std::vector<Eigen::Vector3d> normals_A;  ///< unit, outward; same size as points_A
  std::size_t num_from_mesh = 0;           ///< voxels fed by the mesh
  std::size_t num_from_clouds = 0;         ///< voxels fed only by merged point clouds

  /// Voxel key of each point (voxel_key()), strictly increasing; same size as points_A.
  std::vector<std::uint64_t> keys;
  /// How many sources (the mesh, each merge_cloud call) fed each voxel; same size as points_A.
  std::vector<std::uint32_t> num_sources;
  /// Points (or normals) that merge_cloud skipped: not finite, zero normal, outside the key range.
  std::size_t num_rejected_points = 0;

  std::size_t size() const { return points_A.size(); }
};

/// Voxel index per axis: floor(x / voxel_m), on a grid anchored at the A-frame origin. Keys pack
/// the three indices, each offset by 2^20 into 21 bits (|index| < 2^20: +-10 km at 1 cm).
constexpr int kVoxelKeyBits = 21;
constexpr std::int64_t kVoxelIndexLimit = std::int64_t{1} << (kVoxelKeyBits - 1);

/// False when a coordinate is not finite or its index is outside +-kVoxelIndexLimit.
bool voxel_key(const Eigen::Vector3d& p_A, double voxel_m, std::uint64_t* key);
/// The voxel's integer indices from its key.
Eigen::Matrix<std::int64_t, 3, 1> voxel_index(std::uint64_t key);

struct VoxelDtmOptions {
  double voxel_m = 0.10;  ///< voxel edge, metres; > 0
  /// Facet samples per voxel edge: each facet is split into n x n similar sub-triangles with
  /// n = ceil(longest edge * samples_per_voxel / voxel_m), sampled at their centroids (each
  /// carrying area / n^2). >= 1; 3 (3.3 cm at 10 cm) leaves no voxel that the surface crosses
  /// by more than a sliver unsampled.
  double samples_per_voxel = 3.0;
  /// A facet needing more than this many sub-triangles per edge is an error (a facet far larger
  /// than the ROI's voxels, usually a units mistake).
  int max_subdivisions = 4096;
  std::vector<std::string> validate() const;
};

/// Samples every facet whose bounding box meets roi_A, keeps the samples inside roi_A, and per
/// voxel stores the area-weighted mean sample and the normalised area-weighted facet normal.
/// Bitwise independent of the thread count. Throws std::invalid_argument on invalid options, an
/// empty ROI, or an ROI outside the key range.
VoxelDtm voxelize_mesh(const TriangleMesh& mesh, const Eigen::AlignedBox3d& roi_A,
                       const VoxelDtmOptions& options = {});

/// The facets of a mesh binned by bounding-box centre on a coarse grid, so that a region query
/// visits the facets near it instead of every facet of a 16-million-facet tile (the scan of all
/// facets cost ~1 s per registration target). Built once per mesh; const queries are safe
/// concurrently. The mesh must outlive the grid and not change.
class FacetGrid {
 public:
  /// cell_m > 0 (default 4 m: a few hundred cells for a scan's region).
  explicit FacetGrid(const TriangleMesh& mesh, double cell_m = 4.0);
  /// Every facet whose bounding box meets roi_A (and possibly a few more), increasing.
  std::vector<std::uint32_t> facets_near(const Eigen::AlignedBox3d& roi_A) const;
  const TriangleMesh& mesh() const { return *mesh_; }

 private:
  const TriangleMesh* mesh_;
  double cell_m_;
  Eigen::Vector3d half_extent_max_m_ = Eigen::Vector3d::Zero();  // largest facet box half-size
  std::vector<std::uint64_t> cell_keys_;                         // sorted, one per facet
  std::vector<std::uint32_t> cell_facets_;                       // facet of each key
};

/// voxelize_mesh over the grid's candidate facets for roi_A: the same result, bit for bit.
VoxelDtm voxelize_mesh(const FacetGrid& grid, const Eigen::AlignedBox3d& roi_A,
                       const VoxelDtmOptions& options = {});

/// Merges a point cloud (OLA, A frame) with per-point unit normals into the DTM. Per voxel the
/// cloud contributes the mean of its points and the normalised sum of its normals; a voxel
/// already occupied becomes the average of its sources with equal weight per source
/// (new = (k old + cloud) / (k + 1), k = num_sources), normals likewise then renormalised.
/// Non-finite points, zero or non-finite normals are skipped and counted in num_rejected_points.
/// Throws std::invalid_argument when normals_A.size() != points_A.size().
void merge_cloud(VoxelDtm* dtm, const std::vector<Eigen::Vector3d>& points_A,
                 const std::vector<Eigen::Vector3d>& normals_A);

/// A DTM from a point cloud alone (merge_cloud into an empty DTM of that voxel size).
VoxelDtm voxelize_points(const std::vector<Eigen::Vector3d>& points_A,
                         const std::vector<Eigen::Vector3d>& normals_A, double voxel_m);

}  // namespace xcal::dtm
