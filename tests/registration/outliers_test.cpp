// Tests of the outlier removal: injected far points are counted as outlier_5m, isolated points
// as statistical, nothing is lost (kept + removed == input), the Euclidean 5 m rule at its
// boundary, thread-count independence and bad options.
#include "registration/outliers.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>

namespace xcal::registration {
namespace {

using Vec3 = Eigen::Vector3d;
using lidar::ShotStatus;

const Vec3 kOrigin_A(-60.0, 140.0, 210.0);

/// A gently undulating tile on a 10 cm grid, [-h, h]^2.
double height(double x, double y) { return 0.8 * std::sin(0.3 * x) + 0.5 * std::cos(0.21 * y); }

dtm::VoxelDtm make_tile(double half_m) {
  dtm::VoxelDtm dtm;
  const int n = static_cast<int>(std::lround(2.0 * half_m / dtm.voxel_m));
  for (int i = 0; i <= n; ++i) {
    for (int j = 0; j <= n; ++j) {
      const double x = -half_m + i * dtm.voxel_m, y = -half_m + j * dtm.voxel_m;
      dtm.points_A.push_back(kOrigin_A + Vec3(x, y, height(x, y)));
      const Vec3 normal(-0.24 * std::cos(0.3 * x), 0.105 * std::sin(0.21 * y), 1.0);
      dtm.normals_A.push_back(normal.normalized());
    }
  }
  return dtm;
}

/// Flash-like scan: random points over [-h, h]^2 with 1 m vertical noise.
std::vector<Vec3> make_scan(std::size_t n, double half_m, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-half_m, half_m);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::vector<Vec3> points;
  for (std::size_t i = 0; i < n; ++i) {
    const double x = u(rng), y = u(rng);
    points.push_back(kOrigin_A + Vec3(x, y, height(x, y) + noise(rng)));
  }
  return points;
}

TEST(RemoveOutliers, CountsFarAndIsolatedPointsByReason) {
  const PlaneTarget target(make_tile(12.0));
  std::vector<Vec3> points = make_scan(30000, 10.0, 1);
  const std::size_t num_regular = points.size();
  // 300 far points, 8-40 m above or below the terrain.
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> u(-9.0, 9.0), off(8.0, 40.0), sign(0.0, 1.0);
  for (int i = 0; i < 300; ++i) {
    const double x = u(rng), y = u(rng);
    const double dz = (sign(rng) < 0.8 ? 1.0 : -1.0) * off(rng);
    points.push_back(kOrigin_A + Vec3(x, y, height(x, y) + dz));
  }
  // 20 isolated points 4.5 m above the terrain (within 5 m of it, so not "far"), each more
  // than 2 m from any regular scan point's 3-sigma noise band.
  for (int i = 0; i < 20; ++i) {
    const double x = -9.0 + i * 0.9, y = 0.5 * u(rng);
    points.push_back(kOrigin_A + Vec3(x, y, height(x, y) + 4.5));
  }
  const OutlierResult result = remove_outliers(points, target);
  ASSERT_EQ(result.status.size(), points.size());
  for (std::size_t i = num_regular; i < num_regular + 300; ++i) {
    EXPECT_EQ(result.status[i], ShotStatus::kOutlier5m) << i;
  }
  for (std::size_t i = num_regular + 300; i < points.size(); ++i) {
    EXPECT_EQ(result.status[i], ShotStatus::kStatistical) << i;
  }
  std::size_t regular_removed = 0;
  for (std::size_t i = 0; i < num_regular; ++i) {
    regular_removed += result.status[i] != ShotStatus::kValid;
  }
  // The filter also trims the sparse tails of the 1 m noise and the scan's rim (about 2 % of
  // regular points here, as on real flash scans); it must not eat into the bulk.
  constexpr double kMaxFalseFraction = 0.03;
  EXPECT_LT(regular_removed, kMaxFalseFraction * num_regular);
  EXPECT_EQ(result.num_far + result.num_statistical + result.num_kept + result.num_bad,
            points.size());
  EXPECT_GE(result.num_far, 300u);
  EXPECT_GE(result.num_statistical, 20u);
  EXPECT_GT(result.statistical_threshold_m, 0.0);
  EXPECT_EQ(kept_points(points, result).size(), result.num_kept);
}

TEST(RemoveOutliers, FarRuleIsEuclideanToTheNearestTargetPoint) {
  const PlaneTarget target(make_tile(5.0));
  // A point 4.9 m straight above a target point is kept; 5.1 m is far. A point 3 m beyond the
  // tile's edge at terrain height, 4 m off it: far by Euclidean distance although it lies near
  // the edge's tangent plane.
  const Vec3 above_in = target.points_A()[1234] + Vec3(0.0, 0.0, 4.9);
  const Vec3 above_out = target.points_A()[1234] + Vec3(0.0, 0.0, 5.1);
  const Vec3 beyond_edge = kOrigin_A + Vec3(10.5, 0.0, height(10.5, 0.0));
  OutlierOptions options;
  options.statistical = false;
  const OutlierResult result = remove_outliers({above_in, above_out, beyond_edge}, target, options);
  EXPECT_EQ(result.status[0], ShotStatus::kValid);
  EXPECT_EQ(result.status[1], ShotStatus::kOutlier5m);
  EXPECT_EQ(result.status[2], ShotStatus::kOutlier5m);
  EXPECT_EQ(result.num_statistical, 0u);
}

TEST(RemoveOutliers, PerPointGatesReplaceTheFixedOne) {
  // The same 7 m point is far under a 5 m gate and kept under a 10 m one; sizes must match.
  const PlaneTarget target(make_tile(5.0));
  const Vec3 p = target.points_A()[1234] + Vec3(0.0, 0.0, 7.0);
  OutlierOptions options;
  options.statistical = false;
  const OutlierResult r = remove_outliers({p, p}, target, options, {5.0, 10.0});
  EXPECT_EQ(r.status[0], ShotStatus::kOutlier5m);
  EXPECT_EQ(r.status[1], ShotStatus::kValid);
  EXPECT_THROW(remove_outliers({p, p}, target, options, {5.0}), std::invalid_argument);
  EXPECT_THROW(remove_outliers({p}, target, options, {0.0}), std::invalid_argument);
}

TEST(NoiseScaledGates, WidenToFiveClassSdsAndNeverNarrowerThanTheBase) {
  // Class 0: SD 0.3 m (5 SDs = 1.5 m: the 5 m base holds); class 1: SD 3 m (gate 15 m, the MAD
  // SD's sampling error about 1 % at 20000 residuals); both about a common offset of 0.4 m
  // (the gates are about the median, not zero); a NaN residual gets the base.
  std::mt19937 rng(11);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::vector<double> residual;
  std::vector<int> cls;
  for (int i = 0; i < 40000; ++i) {
    const int c = i % 2;
    residual.push_back(0.4 + (c == 0 ? 0.3 : 3.0) * gauss(rng));
    cls.push_back(c);
  }
  residual.push_back(std::numeric_limits<double>::quiet_NaN());
  cls.push_back(1);
  const std::vector<double> gates = noise_scaled_gates(residual, cls);
  ASSERT_EQ(gates.size(), residual.size());
  EXPECT_EQ(gates[0], 5.0);
  EXPECT_NEAR(gates[1], 15.0, 0.05 * 15.0);
  EXPECT_EQ(gates.back(), 5.0);
  NoiseScaledGateOptions bad;
  bad.sigma_multiple = 0.0;
  bad.base_m = -1.0;
  EXPECT_EQ(bad.validate().size(), 2u);
  EXPECT_THROW(noise_scaled_gates(residual, cls, bad), std::invalid_argument);
  EXPECT_THROW(noise_scaled_gates({1.0}, {0, 1}), std::invalid_argument);
}

TEST(RemoveOutliers, NonFinitePointsAreCountedAsBadValues) {
  const PlaneTarget target(make_tile(5.0));
  std::vector<Vec3> points = make_scan(500, 4.0, 3);
  points[7] = Vec3(0.0, std::numeric_limits<double>::infinity(), 0.0);
  const OutlierResult result = remove_outliers(points, target);
  EXPECT_EQ(result.status[7], ShotStatus::kBadValue);
  EXPECT_EQ(result.num_bad, 1u);
  EXPECT_EQ(result.num_far + result.num_statistical + result.num_kept + 1, points.size());
}

TEST(RemoveOutliers, IsIdenticalWithOneAndTwoThreads) {
  const PlaneTarget target(make_tile(8.0));
  const std::vector<Vec3> points = make_scan(20000, 7.0, 4);
  auto run = [&](int threads) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
    return remove_outliers(points, target);
  };
  const OutlierResult one = run(1), two = run(2);
  EXPECT_TRUE(one.status == two.status);
  EXPECT_EQ(one.statistical_threshold_m, two.statistical_threshold_m);
}

TEST(RemoveOutliers, EmptyTargetMakesEveryPointFar) {
  const PlaneTarget empty{dtm::VoxelDtm{}};
  const OutlierResult result = remove_outliers(make_scan(50, 2.0, 5), empty);
  EXPECT_EQ(result.num_far, 50u);
  EXPECT_EQ(result.num_kept, 0u);
}

TEST(OutlierOptions, ValidateNamesEveryBrokenRule) {
  OutlierOptions o;
  EXPECT_TRUE(o.validate().empty());
  o.max_distance_to_terrain_m = 0.0;
  o.statistical_k = 0;
  o.statistical_sigma = -3.0;
  const std::vector<std::string> errors = o.validate();
  ASSERT_EQ(errors.size(), 3u);
  EXPECT_NE(errors[1].find("statistical_k = 0"), std::string::npos) << errors[1];
  EXPECT_THROW(remove_outliers({}, PlaneTarget{dtm::VoxelDtm{}}, o), std::invalid_argument);
}

}  // namespace
}  // namespace xcal::registration
