// Voxel DTM: a plane tile lands on the plane with the plane's normal, far-offset regions with
// keys beyond 32 bits, the merge rule, ROI clipping and bitwise thread-count independence.
#include "dtm/voxel_dtm.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cstring>

#include "tests/dtm/test_meshes.hpp"

namespace xcal::dtm {
namespace {

constexpr double kOnPlane_m = 1e-9;
constexpr double kNormal = 1e-12;

/// A planar tile: the rough tile's grid with its heights replaced by a plane through `offset`.
TriangleMesh plane_tile(int n, double cell_m, const Eigen::Vector3d& offset,
                        const Eigen::Vector2d& slope) {
  TriangleMesh m = testing::make_rough_tile(n, n, cell_m, 0.0, 1, Eigen::Vector3d::Zero());
  for (auto& v : m.vertices_m) v = offset + Eigen::Vector3d(v.x(), v.y(), slope.dot(v.head<2>()));
  return m;
}

TEST(VoxelizeMesh, PlaneTileGivesPointsOnThePlaneWithThePlaneNormal) {
  const Eigen::Vector3d offset(3.0, -2.0, 10.0);
  const Eigen::Vector2d slope(0.3, -0.2);
  const TriangleMesh tile = plane_tile(50, 0.23, offset, slope);
  const Eigen::Vector3d normal = Eigen::Vector3d(-slope.x(), -slope.y(), 1.0).normalized();
  const Eigen::AlignedBox3d roi(offset - Eigen::Vector3d(5, 5, 5),
                                offset + Eigen::Vector3d(5, 5, 5));
  const VoxelDtm dtm = voxelize_mesh(tile, roi, {});
  ASSERT_GT(dtm.size(), 5000u);
  EXPECT_EQ(dtm.num_from_mesh, dtm.size());
  double worst_plane = 0.0, worst_normal = 0.0;
  for (std::size_t i = 0; i < dtm.size(); ++i) {
    worst_plane = std::max(worst_plane, std::abs(normal.dot(dtm.points_A[i] - offset)));
    worst_normal = std::max(worst_normal, (dtm.normals_A[i] - normal).norm());
    // Each point lies in its own voxel, keys strictly increasing.
    const auto idx = voxel_index(dtm.keys[i]);
    for (int k = 0; k < 3; ++k) {
      EXPECT_GE(dtm.points_A[i][k], idx[k] * dtm.voxel_m - 1e-12);
      EXPECT_LE(dtm.points_A[i][k], (idx[k] + 1) * dtm.voxel_m + 1e-12);
    }
    if (i > 0) {
      EXPECT_LT(dtm.keys[i - 1], dtm.keys[i]);
    }
  }
  EXPECT_LE(worst_plane, kOnPlane_m);
  EXPECT_LE(worst_normal, kNormal);
  // A plane crosses about area (|nx| + |ny| + |nz|) / voxel^2 voxels (the ROI clips the tile to
  // 10 m x 10 m); sampling at voxel / 3 misses only corner slivers, so at least 90% of them.
  const double area = 100.0 / normal.z();
  const double crossed = area * normal.cwiseAbs().sum() / 0.01;
  EXPECT_GT(dtm.size(), 0.9 * crossed);
  EXPECT_LE(dtm.size(), crossed * 1.01);
}

TEST(VoxelizeMesh, FarOffsetRegionWithKeysBeyond32BitsAtOneCentimetre) {
  const Eigen::Vector3d offset(300.0, -250.0, 280.0);
  const TriangleMesh tile = plane_tile(20, 0.05, offset, {0.1, 0.05});
  const Eigen::Vector3d normal = Eigen::Vector3d(-0.1, -0.05, 1.0).normalized();
  const Eigen::AlignedBox3d roi(offset - Eigen::Vector3d(0.4, 0.4, 1),
                                offset + Eigen::Vector3d(0.4, 0.4, 1));
  VoxelDtmOptions options;
  options.voxel_m = 0.01;
  const VoxelDtm dtm = voxelize_mesh(tile, roi, options);
  ASSERT_GT(dtm.size(), 6000u);
  double worst = 0.0;
  for (std::size_t i = 0; i < dtm.size(); ++i) {
    EXPECT_GT(dtm.keys[i], std::uint64_t{0xFFFFFFFFu});
    EXPECT_TRUE(roi.contains(dtm.points_A[i]));
    worst = std::max(worst, std::abs(normal.dot(dtm.points_A[i] - offset)));
    std::uint64_t key;
    ASSERT_TRUE(voxel_key(dtm.points_A[i], 0.01, &key));
    EXPECT_EQ(key, dtm.keys[i]);
  }
  EXPECT_LE(worst, kOnPlane_m);
  const auto idx = voxel_index(dtm.keys.front());
  EXPECT_NEAR(idx.x(), 29960, 2);  // floor((300 - 0.4) / 0.01)
}

TEST(VoxelizeMesh, OneAndTwoThreadsGiveBitwiseEqualResults) {
  const TriangleMesh tile = testing::make_rough_tile(300, 300, 0.10, 1.0, 17);
  const Eigen::AlignedBox3d roi(Eigen::Vector3d(-12, -12, -5), Eigen::Vector3d(12, 12, 5));
  VoxelDtm one, two;
  {
    tbb::global_control c(tbb::global_control::max_allowed_parallelism, 1);
    one = voxelize_mesh(tile, roi, {});
  }
  {
    tbb::global_control c(tbb::global_control::max_allowed_parallelism, 2);
    two = voxelize_mesh(tile, roi, {});
  }
  ASSERT_EQ(one.size(), two.size());
  ASSERT_GT(one.size(), 50000u);
  EXPECT_EQ(one.keys, two.keys);
  EXPECT_EQ(std::memcmp(one.points_A.data(), two.points_A.data(), one.size() * 24), 0);
  EXPECT_EQ(std::memcmp(one.normals_A.data(), two.normals_A.data(), one.size() * 24), 0);
}

TEST(FacetGrid, CandidatesHoldEveryFacetWhoseBoxMeetsTheRegionAndVoxelizeBitwiseAlike) {
  // A 30 m rough tile tilted out of the axes (so that boxes are not aligned with the grid) and
  // regions straddling cells, at the edge and wholly outside.
  TriangleMesh tile = testing::make_rough_tile(300, 300, 0.10, 1.0, 23);
  const Eigen::Matrix3d R = (Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitX()) *
                             Eigen::AngleAxisd(-0.3, Eigen::Vector3d::UnitY()))
                                .toRotationMatrix();
  for (auto& v : tile.vertices_m) v = R * v + Eigen::Vector3d(240.0, -3.0, 17.0);
  const FacetGrid grid(tile, 2.5);
  const std::vector<Eigen::AlignedBox3d> rois = {
      {Eigen::Vector3d(230, -10, 10), Eigen::Vector3d(245, 0, 25)},
      {Eigen::Vector3d(251.3, 8.2, 12.0), Eigen::Vector3d(260, 20, 40)},
      {Eigen::Vector3d(300, 300, 300), Eigen::Vector3d(310, 310, 310)},
      {Eigen::Vector3d(239.95, -3.05, 16.95), Eigen::Vector3d(240.05, -2.95, 17.05)}};
  for (const auto& roi : rois) {
    const std::vector<std::uint32_t> near = grid.facets_near(roi);
    EXPECT_TRUE(std::is_sorted(near.begin(), near.end()));
    std::size_t meeting = 0;
    for (std::uint32_t f = 0; f < tile.facets.size(); ++f) {
      Eigen::AlignedBox3d box(tile.vertices_m[tile.facets[f][0]]);
      box.extend(tile.vertices_m[tile.facets[f][1]]);
      box.extend(tile.vertices_m[tile.facets[f][2]]);
      if (!box.intersects(roi)) continue;
      ++meeting;
      EXPECT_TRUE(std::binary_search(near.begin(), near.end(), f)) << "facet " << f;
    }
    EXPECT_GE(near.size(), meeting);
    EXPECT_LT(near.size(), tile.facets.size() / 2);  // a superset, but not every facet
    const VoxelDtm full = voxelize_mesh(tile, roi, {});
    const VoxelDtm fast = voxelize_mesh(grid, roi, {});
    ASSERT_EQ(full.size(), fast.size());
    EXPECT_EQ(full.keys, fast.keys);
    EXPECT_EQ(std::memcmp(full.points_A.data(), fast.points_A.data(), full.size() * 24), 0);
    EXPECT_EQ(std::memcmp(full.normals_A.data(), fast.normals_A.data(), full.size() * 24), 0);
  }
  EXPECT_GT(voxelize_mesh(grid, rois[0], {}).size(), 10000u);  // the test saw real regions
  EXPECT_THROW(FacetGrid(tile, 0.0), std::invalid_argument);
}

TEST(MergeCloud, SharedVoxelsAverageSourcesAndNewVoxelsCountAsCloudOnly) {
  const TriangleMesh tile = plane_tile(10, 0.1, Eigen::Vector3d::Zero(), {0.0, 0.0});
  const Eigen::AlignedBox3d roi(Eigen::Vector3d(-0.2, -0.2, -1), Eigen::Vector3d(0.2, 0.2, 1));
  VoxelDtm dtm = voxelize_mesh(tile, roi, {});
  const std::size_t mesh_voxels = dtm.size();
  ASSERT_EQ(mesh_voxels, 16u);  // 4 x 4 voxels on the z = 0 plane (z index 0)
  std::uint64_t key;
  ASSERT_TRUE(voxel_key({0.05, 0.05, 0.0}, 0.1, &key));
  const auto it = std::find(dtm.keys.begin(), dtm.keys.end(), key);
  ASSERT_NE(it, dtm.keys.end());
  const std::size_t k = it - dtm.keys.begin();
  const Eigen::Vector3d mesh_point = dtm.points_A[k];
  // Two cloud points in that voxel (mean (0.03, 0.07, 0.04)), one in a new voxel, one NaN.
  const std::vector<Eigen::Vector3d> pts = {
      {0.02, 0.06, 0.03}, {0.04, 0.08, 0.05}, {0.55, 0.55, 0.55}, {NAN, 0.0, 0.0}};
  const std::vector<Eigen::Vector3d> nrm = {{0, 0, 1}, {0, 1, 0}, {1, 0, 0}, {0, 0, 1}};
  merge_cloud(&dtm, pts, nrm);
  EXPECT_EQ(dtm.size(), mesh_voxels + 1);
  EXPECT_EQ(dtm.num_from_mesh, mesh_voxels);
  EXPECT_EQ(dtm.num_from_clouds, 1u);
  EXPECT_EQ(dtm.num_rejected_points, 1u);
  const Eigen::Vector3d want = 0.5 * (mesh_point + Eigen::Vector3d(0.03, 0.07, 0.04));
  EXPECT_NEAR((dtm.points_A[k] - want).norm(), 0.0, 1e-15);
  // Normals: mesh (0,0,1) and the cloud's normalised sum (0, 1, 1)/sqrt 2, equal weights.
  const Eigen::Vector3d n_want =
      (Eigen::Vector3d(0, 0, 1) + Eigen::Vector3d(0, 1, 1).normalized()).normalized();
  EXPECT_NEAR((dtm.normals_A[k] - n_want).norm(), 0.0, 1e-15);
  EXPECT_EQ(dtm.num_sources[k], 2u);
  EXPECT_THROW(merge_cloud(&dtm, pts, {}), std::invalid_argument);
}

TEST(VoxelizePoints, MeansPerVoxelFromACloudAlone) {
  const VoxelDtm dtm = voxelize_points({{0.01, 0.01, 0.01}, {0.03, 0.05, 0.07}, {-0.01, 0, 0}},
                                       {{0, 0, 2}, {0, 0, 1}, {1, 0, 0}}, 0.1);
  ASSERT_EQ(dtm.size(), 2u);
  EXPECT_EQ(dtm.num_from_clouds, 2u);
  // Key order: x index -1 before 0.
  EXPECT_EQ(dtm.points_A[0], Eigen::Vector3d(-0.01, 0, 0));
  EXPECT_NEAR((dtm.points_A[1] - Eigen::Vector3d(0.02, 0.03, 0.04)).norm(), 0.0, 1e-16);
}

TEST(VoxelDtmOptions, ValidateNamesEveryBrokenRule) {
  VoxelDtmOptions o;
  EXPECT_TRUE(o.validate().empty());
  o.voxel_m = -0.1;
  o.samples_per_voxel = 0.5;
  o.max_subdivisions = 0;
  const auto errors = o.validate();
  ASSERT_EQ(errors.size(), 3u);
  EXPECT_NE(errors[0].find("voxel_m"), std::string::npos);
  EXPECT_NE(errors[1].find("samples_per_voxel"), std::string::npos);
  EXPECT_NE(errors[2].find("max_subdivisions"), std::string::npos);
  EXPECT_THROW(voxelize_mesh(testing::make_cube(1.0), Eigen::AlignedBox3d(), {}),
               std::invalid_argument);
  VoxelDtmOptions tiny;
  tiny.voxel_m = 1e-6;
  EXPECT_THROW(
      voxelize_mesh(testing::make_cube(1.0),
                    Eigen::AlignedBox3d(Eigen::Vector3d(-2, -2, -2), Eigen::Vector3d(2, 2, 2)),
                    tiny),
      std::invalid_argument);  // ROI outside the key range at 1 um
}

}  // namespace
}  // namespace xcal::dtm
