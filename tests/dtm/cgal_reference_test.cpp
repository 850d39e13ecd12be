// CgalReference against closed forms: a ray onto a square, a sphere-like icosphere's vertices,
// and the priority rule.
#include "dtm/cgal_reference.hpp"

#include <gtest/gtest.h>

#include "tests/dtm/test_meshes.hpp"

namespace xcal::dtm {
namespace {

constexpr double kTol_m = 1e-12;

TEST(CgalReference, RayOntoCubeFaceGivesExactDistanceAndNormal) {
  CgalReference ref({testing::make_cube(1.0)});
  lidar::SurfaceHit hit;
  ASSERT_TRUE(ref.intersect({0.3, -0.2, 5.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_NEAR(hit.distance_m, 4.0, kTol_m);
  EXPECT_NEAR((hit.point_A - Eigen::Vector3d(0.3, -0.2, 1.0)).norm(), 0.0, kTol_m);
  EXPECT_NEAR((hit.normal_A - Eigen::Vector3d::UnitZ()).norm(), 0.0, kTol_m);
  EXPECT_EQ(hit.mesh, 0);
  EXPECT_FALSE(ref.intersect({3.0, 0.0, 5.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_FALSE(ref.intersect({0.0, 0.0, 5.0}, {0.0, 0.0, 1.0}, &hit));  // behind the origin
}

TEST(CgalReference, FirstListedMeshWinsEvenWhenFarther) {
  CgalReference ref({testing::make_cube(1.0), testing::make_icosphere(2, 10.0)});
  lidar::SurfaceHit hit;
  ASSERT_TRUE(ref.intersect({0.0, 0.0, 50.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_EQ(hit.mesh, 0);
  EXPECT_NEAR(hit.distance_m, 49.0, kTol_m);
  ASSERT_TRUE(ref.intersect({5.0, 0.0, 50.0}, {0.0, 0.0, -1.0}, &hit));
  EXPECT_EQ(hit.mesh, 1);
}

TEST(CgalReference, IntersectFacetGivesThePlaneHitOnTheFacetOnly) {
  CgalReference ref({testing::make_cube(1.0)});
  lidar::SurfaceHit hit, on;
  ASSERT_TRUE(ref.intersect({0.3, -0.2, 5.0}, {0.0, 0.0, -1.0}, &hit));
  ASSERT_TRUE(ref.intersect_facet({0.3, -0.2, 5.0}, {0.0, 0.0, -1.0}, 0, hit.facet, &on));
  EXPECT_NEAR(on.distance_m, hit.distance_m, kTol_m);
  // The other triangle of the top face: the ray leaves it.
  const std::uint32_t other = hit.facet ^ 1u;
  EXPECT_FALSE(ref.intersect_facet({0.3, -0.2, 5.0}, {0.0, 0.0, -1.0}, 0, other, &on));
}

}  // namespace
}  // namespace xcal::dtm
