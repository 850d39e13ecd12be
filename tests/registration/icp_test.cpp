// Tests of PlaneTarget and the robust point-to-plane ICP against simulated truths: a rough
// synthetic tile with a known rigid offset and 1 m line-of-sight noise (against the asymptotic
// L1 precision computed from the true geometry), the singular cases (flat plane, narrow strip,
// linear terrain), thread-count independence, and bad options.
#include "registration/icp.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdio>
#include <random>

#include "registration/outliers.hpp"

namespace xcal::registration {
namespace {

using Vec3 = Eigen::Vector3d;

/// Where the tiles sit in the A frame: far from the origin, as a tile of a 250 m body does.
const Vec3 kTileOrigin_A(120.0, -80.0, 230.0);

/// A rough heightfield z = f(x, y) (local tile coordinates, metres): sines of 6-30 m wavelength
/// and Gaussian boulders of 1-2 m height, so that every direction has slopes to work with but
/// the curvature radius stays well above the 1 m noise.
struct RoughTerrain {
  struct Sine {
    double a_m, kx, ky, phase;
  };
  struct Bump {
    double x, y, h, w;
  };
  std::vector<Sine> sines;
  std::vector<Bump> bumps;
  bool linear_in_y_only = false;  ///< varies across y only (a ridge field along x)

  explicit RoughTerrain(std::uint32_t seed, bool linear = false) : linear_in_y_only(linear) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double wavelengths[] = {30.0, 17.0, 11.0, 7.5, 6.0};
    const double amplitudes[] = {1.8, 0.9, 0.6, 0.35, 0.25};
    for (int k = 0; k < 5; ++k) {
      for (int rep = 0; rep < 2; ++rep) {
        const double dir = linear ? M_PI / 2 : 2.0 * M_PI * u(rng);
        const double kk = 2.0 * M_PI / wavelengths[k];
        sines.push_back(
            {amplitudes[k], kk * std::cos(dir), kk * std::sin(dir), 2.0 * M_PI * u(rng)});
      }
    }
    if (!linear) {
      for (int b = 0; b < 40; ++b) {
        bumps.push_back(
            {-30.0 + 60.0 * u(rng), -30.0 + 60.0 * u(rng), 1.0 + u(rng), 2.0 + 1.5 * u(rng)});
      }
    }
  }
  /// Height and gradient.
  double height(double x, double y, double* fx, double* fy) const {
    double z = 0.0, gx = 0.0, gy = 0.0;
    for (const Sine& s : sines) {
      const double arg = s.kx * x + s.ky * y + s.phase;
      z += s.a_m * std::sin(arg);
      gx += s.a_m * s.kx * std::cos(arg);
      gy += s.a_m * s.ky * std::cos(arg);
    }
    for (const Bump& b : bumps) {
      const double dx = x - b.x, dy = y - b.y;
      const double e = b.h * std::exp(-(dx * dx + dy * dy) / (2.0 * b.w * b.w));
      z += e;
      gx += -e * dx / (b.w * b.w);
      gy += -e * dy / (b.w * b.w);
    }
    if (fx) *fx = gx;
    if (fy) *fy = gy;
    return z;
  }
  Vec3 point_A(double x, double y) const {
    return kTileOrigin_A + Vec3(x, y, height(x, y, nullptr, nullptr));
  }
  Vec3 normal_A(double x, double y) const {
    double gx = 0.0, gy = 0.0;
    height(x, y, &gx, &gy);
    return Vec3(-gx, -gy, 1.0).normalized();
  }
};

/// A cylinder of radius radius_m with its axis along x, its top at the tile's origin.
struct CylinderTerrain {
  double radius_m = 15.0;
  Vec3 point_A(double x, double y) const {
    return kTileOrigin_A + Vec3(x, y, std::sqrt(radius_m * radius_m - y * y) - radius_m);
  }
  Vec3 normal_A(double, double y) const {
    return Vec3(0.0, y, std::sqrt(radius_m * radius_m - y * y)).normalized();
  }
};

struct FlatTerrain {
  Vec3 point_A(double x, double y) const { return kTileOrigin_A + Vec3(x, y, 0.0); }
  Vec3 normal_A(double, double) const { return Vec3::UnitZ(); }
};

/// The terrain sampled on a 10 cm grid over [-half, half] x [-half_y, half_y].
template <class Terrain>
dtm::VoxelDtm make_tile(const Terrain& terrain, double half_x_m, double half_y_m,
                        double voxel_m = 0.10) {
  dtm::VoxelDtm dtm;
  dtm.voxel_m = voxel_m;
  const int nx = static_cast<int>(std::lround(2.0 * half_x_m / voxel_m));
  const int ny = static_cast<int>(std::lround(2.0 * half_y_m / voxel_m));
  for (int i = 0; i <= nx; ++i) {
    for (int j = 0; j <= ny; ++j) {
      const double x = -half_x_m + i * voxel_m, y = -half_y_m + j * voxel_m;
      dtm.points_A.push_back(terrain.point_A(x, y));
      dtm.normals_A.push_back(terrain.normal_A(x, y));
    }
  }
  dtm.num_from_mesh = dtm.points_A.size();
  return dtm;
}

/// A simulated scan of the terrain seen from a sensor 700 m above the tile: points in the
/// target frame (truth), their line of sight and the noise added along it.
struct Scan {
  std::vector<Vec3> truth_A;   ///< on the surface
  std::vector<Vec3> normal_A;  ///< true surface normal there
  std::vector<Vec3> los_A;     ///< unit, sensor to surface
  std::vector<Vec3> noisy_A;   ///< truth + noise along the line of sight (+ gross outliers)
  std::vector<bool> gross;
};

template <class Terrain>
Scan make_scan(const Terrain& terrain, std::size_t n, double half_x_m, double half_y_m,
               double noise_sd_m, double outlier_fraction, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(-half_x_m, half_x_m), uy(-half_y_m, half_y_m),
      u01(0.0, 1.0);
  std::normal_distribution<double> noise(0.0, noise_sd_m);
  const Vec3 sensor_A = kTileOrigin_A + Vec3(0.0, 0.0, 700.0);
  Scan scan;
  for (std::size_t i = 0; i < n; ++i) {
    const double x = ux(rng), y = uy(rng);
    const Vec3 s = terrain.point_A(x, y);
    const Vec3 los = (s - sensor_A).normalized();
    double e = noise(rng);
    const bool gross = u01(rng) < outlier_fraction;
    // Gross outliers 6-30 m off the surface, four in five toward the sensor (as flash
    // LIDAR outliers are skewed above the surface).
    if (gross) e = (u01(rng) < 0.8 ? -1.0 : 1.0) * (6.0 + 24.0 * u01(rng));
    scan.truth_A.push_back(s);
    scan.normal_A.push_back(terrain.normal_A(x, y));
    scan.los_A.push_back(los);
    scan.noisy_A.push_back(s + e * los);
    scan.gross.push_back(gross);
  }
  return scan;
}

Eigen::Isometry3d make_offset(const Vec3& t_m, const Vec3& rotation_rad) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(rotation_rad.norm(), rotation_rad.normalized()).toRotationMatrix();
  T.translation() = t_m;
  return T;
}

std::vector<Vec3> transform(const Eigen::Isometry3d& T, const std::vector<Vec3>& points) {
  std::vector<Vec3> out;
  out.reserve(points.size());
  for (const Vec3& p : points) out.push_back(T * p);
  return out;
}

Vec3 centroid(const std::vector<Vec3>& points) {
  Vec3 sum = Vec3::Zero();
  for (const Vec3& p : points) sum += p;
  return sum / static_cast<double>(points.size());
}

/// Error of an estimate in the result's parameterisation: [dt; w] with dt the displacement of
/// the aligned scan centroid and w = log(R_est R_true^T).
Vector6d pose_error(const Eigen::Isometry3d& T_est, const Eigen::Isometry3d& T_true,
                    const Vec3& scan_centroid_scan) {
  Vector6d e;
  e.head<3>() = T_est * scan_centroid_scan - T_true * scan_centroid_scan;
  const Eigen::AngleAxisd aa(T_est.linear() * T_true.linear().transpose());
  e.tail<3>() = aa.angle() * aa.axis();
  return e;
}

/// Asymptotic covariance of the L1 (least absolute deviations) estimate with independent
/// Gaussian residuals of SD sigma_i: (sum 2 f_i(0) J J^T)^-1 (sum J J^T) (sum 2 f_i(0) J J^T)^-1,
/// f_i(0) = 1 / (sqrt(2 pi) sigma_i). With sigma_i = sigma this is (pi/2) sigma^2 (J^T J)^-1,
/// i.e. 1.25 sigma / sqrt(N) per direction. J from the true points and normals (target frame).
Matrix6d l1_theory_covariance(const Scan& scan, const std::vector<bool>& used, double sigma_m) {
  std::vector<Vec3> pts;
  for (std::size_t i = 0; i < scan.truth_A.size(); ++i) {
    if (used[i]) pts.push_back(scan.truth_A[i]);
  }
  const Vec3 c = centroid(pts);
  Matrix6d A = Matrix6d::Zero(), B = Matrix6d::Zero();
  for (std::size_t i = 0; i < scan.truth_A.size(); ++i) {
    if (!used[i]) continue;
    Vector6d J;
    J.head<3>() = scan.normal_A[i];
    J.tail<3>() = (scan.truth_A[i] - c).cross(scan.normal_A[i]);
    const double sigma_i = std::abs(scan.normal_A[i].dot(scan.los_A[i])) * sigma_m;
    A += 2.0 / (std::sqrt(2.0 * M_PI) * sigma_i) * J * J.transpose();
    B += J * J.transpose();
  }
  const Matrix6d Ainv = A.inverse();
  return Ainv * B * Ainv;
}

// --------------------------------------------------------------------------------------------

TEST(PlaneTarget, NearestMatchesBruteForceFarFromTheOrigin) {
  const RoughTerrain terrain(7);
  const dtm::VoxelDtm tile = make_tile(terrain, 5.0, 5.0);
  const PlaneTarget target(tile);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-6.0, 6.0);
  for (int q = 0; q < 200; ++q) {
    const Vec3 p = kTileOrigin_A + Vec3(u(rng), u(rng), u(rng));
    std::size_t best = 0;
    double best_d = 1e300;
    for (std::size_t i = 0; i < tile.size(); ++i) {
      const double d = (tile.points_A[i] - p).norm();
      if (d < best_d) best_d = d, best = i;
    }
    const PlaneTarget::Neighbour nn = target.nearest(p);
    ASSERT_EQ(nn.index, best) << "query " << q;
    EXPECT_NEAR(nn.distance_m, best_d, 1e-9);
  }
}

TEST(PlaneTarget, EmptyTargetAnswersNoIndexAndBadInputThrows) {
  const PlaneTarget empty{dtm::VoxelDtm{}};
  EXPECT_EQ(empty.nearest(Vec3::Zero()).index, PlaneTarget::kNoIndex);
  dtm::VoxelDtm bad;
  bad.points_A = {Vec3::Zero()};
  EXPECT_THROW(PlaneTarget{bad}, std::invalid_argument);
  bad.normals_A = {Vec3(0, 0, std::nan(""))};
  EXPECT_THROW(PlaneTarget{bad}, std::invalid_argument);
}

TEST(PointToPlaneDistances, EqualsHeightAboveAPlane) {
  const PlaneTarget target(make_tile(FlatTerrain{}, 5.0, 5.0));
  const std::vector<Vec3> points = {kTileOrigin_A + Vec3(0.03, 1.01, 2.0),
                                    kTileOrigin_A + Vec3(-4.0, 2.0, -0.7)};
  const std::vector<double> d = point_to_plane_distances(points, target);
  constexpr double kTol_m = 1e-9;
  EXPECT_NEAR(d[0], 2.0, kTol_m);
  EXPECT_NEAR(d[1], -0.7, kTol_m);
}

TEST(IcpOptions, ValidateNamesEveryBrokenRule) {
  IcpOptions o;
  EXPECT_TRUE(o.validate().empty());
  o.weight_floor_m = -1.0;
  o.max_iterations = 0;
  o.reweighting_passes = 0;
  o.min_correspondences = 3;
  o.weak_ratio = 2.0;
  const std::vector<std::string> errors = o.validate();
  ASSERT_EQ(errors.size(), 5u);
  EXPECT_NE(errors[0].find("weight_floor_m = -1"), std::string::npos);
  EXPECT_THROW(
      align({Vec3::Zero()}, PlaneTarget{dtm::VoxelDtm{}}, Eigen::Isometry3d::Identity(), o),
      std::invalid_argument);
}

/// The main known-answer test: 1 m noise along the line of sight, 2 % gross outliers, outlier
/// removal then L1 ICP from the identity; the offset is recovered to 3x the asymptotic L1
/// precision in every well-constrained direction.
TEST(Icp, L1RecoversKnownOffsetOnRoughTileWithinThreeTheoreticalSigmas) {
  const RoughTerrain terrain(11);
  const PlaneTarget target(make_tile(terrain, 30.0, 30.0));
  constexpr double kNoise_m = 1.0;
  const Scan scan = make_scan(terrain, 40000, 25.0, 25.0, kNoise_m, 0.02, 5);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.32, -0.21, 0.27), Vec3(2e-3, -1.5e-3, 3e-3));
  const std::vector<Vec3> scan_points = transform(T_true.inverse(), scan.noisy_A);

  const OutlierResult outliers = remove_outliers(scan_points, target);
  std::vector<bool> used(scan_points.size());
  std::vector<Vec3> kept;
  for (std::size_t i = 0; i < used.size(); ++i) {
    used[i] = outliers.status[i] == lidar::ShotStatus::kValid;
    if (used[i]) kept.push_back(scan_points[i]);
    if (scan.gross[i]) {
      EXPECT_NE(outliers.status[i], lidar::ShotStatus::kValid) << i;
    }
  }
  const IcpResult result = align(kept, target, Eigen::Isometry3d::Identity());
  ASSERT_EQ(result.termination, Termination::kConverged) << result.message;
  EXPECT_TRUE(result.weak_directions.empty()) << result.message;

  const Matrix6d theory = l1_theory_covariance(scan, used, kNoise_m);
  const Vector6d error = pose_error(result.T_target_from_scan, T_true, centroid(kept));
  // Well-constrained directions: eigenvectors of the theoretical information within 1 % of the
  // best (scaled as ICP does); on this tile that is all six, tested along the axes.
  Eigen::SelfAdjointEigenSolver<Matrix6d> eig(theory.inverse());
  const double ratio = eig.eigenvalues().minCoeff() / eig.eigenvalues().maxCoeff();
  ASSERT_GT(ratio, 1e-4) << "the tile should constrain every direction";
  constexpr double kSigmas = 3.0;
  for (int k = 0; k < 6; ++k) {
    const double sd = std::sqrt(theory(k, k));
    EXPECT_LT(std::abs(error(k)), kSigmas * sd) << "component " << k << " sd " << sd;
    // The reported covariance agrees with the asymptotic theory (same geometry, MAD scale).
    const double reported_sd = std::sqrt(result.covariance(k, k));
    EXPECT_GT(reported_sd, 0.7 * sd) << "component " << k;
    EXPECT_LT(reported_sd, 1.4 * sd) << "component " << k;
  }
  // The vertical precision is near the 1.25 sigma / sqrt(N) of the L1 estimator.
  EXPECT_LT(std::sqrt(theory(2, 2)), 1.25 * kNoise_m / std::sqrt(double(kept.size())) * 1.1);
  // The residual n . (e u) has SD |n . u| sigma: the robust scale matches its RMS.
  double sum_cos2 = 0.0;
  for (std::size_t i = 0; i < used.size(); ++i) {
    if (used[i]) sum_cos2 += std::pow(scan.normal_A[i].dot(scan.los_A[i]), 2);
  }
  const double expected_scale_m = kNoise_m * std::sqrt(sum_cos2 / double(kept.size()));
  constexpr double kScaleTol = 0.1;  // relative
  EXPECT_NEAR(result.residual_scale_m / expected_scale_m, 1.0, kScaleTol);
  std::printf("L1 tile: %s\n", result.message.c_str());
  for (int k = 0; k < 6; ++k) {
    std::printf("  component %d: error %.4g, theory sd %.4g, reported sd %.4g\n", k, error(k),
                std::sqrt(theory(k, k)), std::sqrt(result.covariance(k, k)));
  }
  EXPECT_EQ(result.num_above + result.num_below, result.num_correspondences);
}

/// Every estimator, on a smaller problem without gross outliers, lands within 4 of its own
/// reported sigmas of the truth.
class IcpEstimators : public ::testing::TestWithParam<Estimator> {};

TEST_P(IcpEstimators, RecoversOffsetWithinItsReportedCovariance) {
  const RoughTerrain terrain(21);
  const PlaneTarget target(make_tile(terrain, 20.0, 20.0));
  const Scan scan = make_scan(terrain, 15000, 16.0, 16.0, 0.3, 0.0, 9);
  const Eigen::Isometry3d T_true = make_offset(Vec3(-0.25, 0.15, 0.4), Vec3(-1e-3, 2e-3, -2e-3));
  const std::vector<Vec3> scan_points = transform(T_true.inverse(), scan.noisy_A);
  IcpOptions options;
  options.estimator = GetParam();
  const IcpResult result = align(scan_points, target, Eigen::Isometry3d::Identity(), options);
  ASSERT_EQ(result.termination, Termination::kConverged) << result.message;
  const Vector6d error = pose_error(result.T_target_from_scan, T_true, centroid(scan_points));
  constexpr double kSigmas = 4.0;
  for (int k = 0; k < 6; ++k) {
    EXPECT_LT(std::abs(error(k)), kSigmas * std::sqrt(result.covariance(k, k)))
        << estimator_name(GetParam()) << " component " << k;
  }
  // Vertical precision of a 95 %-efficient (or L1) estimator: at most 1.3 sigma / sqrt(N).
  EXPECT_LT(std::sqrt(result.covariance(2, 2)), 1.3 * 0.3 / std::sqrt(15000.0));
}

INSTANTIATE_TEST_SUITE_P(All, IcpEstimators,
                         ::testing::Values(Estimator::kL1, Estimator::kHuber, Estimator::kCauchy,
                                           Estimator::kGemanMcClure, Estimator::kWelsch,
                                           Estimator::kTukey),
                         [](const auto& info) { return std::string(estimator_name(info.param)); });

/// True when `axis` (a 6-vector) lies in the span of the weak directions.
double fraction_in_weak_span(const IcpResult& result, const Vector6d& axis) {
  Vector6d projection = Vector6d::Zero();
  // weak_directions are eigenvectors in scaled space mapped back: orthonormalise them first.
  std::vector<Vector6d> basis;
  for (Vector6d v : result.weak_directions) {
    for (const Vector6d& b : basis) v -= b.dot(v) * b;
    if (v.norm() > 1e-9) basis.push_back(v.normalized());
  }
  for (const Vector6d& b : basis) projection += b.dot(axis) * b;
  return projection.norm();
}

Vector6d axis6(int k) { return Vector6d::Unit(k); }

TEST(Icp, FlatPlaneIsDegenerateInPlaneAndAboutTheNormal) {
  const PlaneTarget target(make_tile(FlatTerrain{}, 20.0, 20.0));
  const Scan scan = make_scan(FlatTerrain{}, 10000, 15.0, 15.0, 1.0, 0.0, 4);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.3, -0.2, 0.25), Vec3(1e-3, -2e-3, 3e-3));
  const std::vector<Vec3> scan_points = transform(T_true.inverse(), scan.noisy_A);
  const IcpResult result = align(scan_points, target, Eigen::Isometry3d::Identity());
  EXPECT_EQ(result.termination, Termination::kDegenerate) << result.message;
  ASSERT_EQ(result.weak_directions.size(), 3u) << result.message;
  constexpr double kInSpan = 0.999;
  EXPECT_GT(fraction_in_weak_span(result, axis6(0)), kInSpan);  // translation x
  EXPECT_GT(fraction_in_weak_span(result, axis6(1)), kInSpan);  // translation y
  EXPECT_GT(fraction_in_weak_span(result, axis6(5)), kInSpan);  // rotation about z
  EXPECT_NE(result.message.find("unobservable"), std::string::npos) << result.message;
  EXPECT_NE(result.message.find("translation along"), std::string::npos) << result.message;
  // The unobservable directions stay at the initial guess: no confident made-up answer.
  const Vec3 c = centroid(scan_points);
  constexpr double kStay_m = 1e-9;
  EXPECT_NEAR((result.T_target_from_scan * c - c).x(), 0.0, kStay_m);
  EXPECT_NEAR((result.T_target_from_scan * c - c).y(), 0.0, kStay_m);
  // The constrained ones are still recovered (vertical, tilts).
  const Vector6d error = pose_error(result.T_target_from_scan, T_true, c);
  EXPECT_LT(std::abs(error(2)), 4.0 * std::sqrt(result.covariance(2, 2)));
  EXPECT_LT(std::abs(error(3)), 4.0 * std::sqrt(result.covariance(3, 3)));
}

TEST(Icp, NarrowStripReportsRotationAboutItsAxisAsWeak) {
  const RoughTerrain terrain(31);
  const PlaneTarget target(make_tile(terrain, 30.0, 30.0));
  const Scan scan = make_scan(terrain, 8000, 27.0, 1.5, 1.0, 0.0, 6);  // 54 m x 3 m along x
  const IcpResult result = align(scan.noisy_A, target, Eigen::Isometry3d::Identity());
  ASSERT_FALSE(result.weak_directions.empty()) << result.message;
  EXPECT_GT(std::abs(result.weak_directions[0](3)), 0.9) << result.message;
  EXPECT_NE(result.message.find("rotation about (1.00,"), std::string::npos) << result.message;
  // Only the roll: the translations along and across the strip are constrained by the slopes.
  EXPECT_EQ(result.weak_directions.size(), 1u) << result.message;
}

TEST(Icp, StripOverLinearTerrainReportsAlongStripTranslationAsWeak) {
  const RoughTerrain ridges(41, /*linear=*/true);  // varies with y only
  const PlaneTarget target(make_tile(ridges, 30.0, 30.0));
  const Scan scan = make_scan(ridges, 8000, 27.0, 1.5, 0.3, 0.0, 8);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.0, 0.2, -0.3), Vec3(0.0, 0.0, 0.0));
  const IcpResult result =
      align(transform(T_true.inverse(), scan.noisy_A), target, Eigen::Isometry3d::Identity());
  EXPECT_EQ(result.termination, Termination::kDegenerate) << result.message;
  EXPECT_GT(fraction_in_weak_span(result, axis6(0)), 0.999) << result.message;
  EXPECT_NE(result.message.find("translation along (1.00,0.00,0.00)"), std::string::npos)
      << result.message;
}

TEST(Icp, NarrowNoisyStripOnACylinderHoldsTheAlongAxisDirectionsAtThePrior) {
  // A 40 m x 3 m strip along a 15 m cylinder's axis with 0.5 m noise: translation along the
  // axis and rotation about it are symmetries (unobservable); the tilts see only the 0-6 deg
  // slopes and a 12 m lever against the noise. With a prior of 1 m (a flash cloud's range bias
  // is not known better) and 10 mdeg the data see the height better than the prior, and the
  // two symmetries and the tilts less well: those are held.
  const CylinderTerrain cylinder;
  const PlaneTarget target(make_tile(cylinder, 25.0, 6.0));
  const Scan scan = make_scan(cylinder, 8000, 20.0, 1.5, 0.5, 0.0, 21);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.03, -0.02, 0.3), Vec3(1e-4, 0.0, 0.0));
  const std::vector<Vec3> points = transform(T_true.inverse(), scan.noisy_A);
  IcpOptions options;
  options.prior_sigma_translation_m = 1.0;
  options.prior_sigma_rotation_rad = 10.0e-3 * M_PI / 180.0;
  const IcpResult result = align(points, target, Eigen::Isometry3d::Identity(), options);
  EXPECT_EQ(result.termination, Termination::kConverged) << result.message;
  EXPECT_GT(fraction_in_weak_span(result, axis6(0)), 0.999) << result.message;  // along x
  // The rotation about the cylinder's own axis, 15 m under the strip's centroid: at the
  // centroid a roll w with a displacement -15 w along y ([dt; w] = (0, -15, 0, 1, 0, 0) w).
  Vector6d about_axis;
  about_axis << 0.0, -cylinder.radius_m, 0.0, 1.0, 0.0, 0.0;
  EXPECT_GT(fraction_in_weak_span(result, about_axis.normalized()), 0.99) << result.message;
  ASSERT_EQ(result.weak_held.size(), result.weak_directions.size());
  for (bool held : result.weak_held) EXPECT_TRUE(held) << result.message;
  EXPECT_NE(result.message.find("held at the prior"), std::string::npos) << result.message;
  // Held: the rotation stays within the prior of the initial guess (the truth's 6 mdeg roll
  // is not seen), far under 50 mdeg; the unobservable translation does not move at all.
  const Eigen::AngleAxisd aa(result.T_target_from_scan.linear());
  EXPECT_LT(aa.angle(), 2.0 * options.prior_sigma_rotation_rad) << result.message;
  const Vec3 c = centroid(points);
  EXPECT_LT(std::abs((result.T_target_from_scan * c - c).x()), 1e-6) << result.message;
  // The height is seen: recovered within 3 sigma, its sigma the data's; the sigmas of the
  // unobservable directions are the prior's.
  const Vector6d error = pose_error(result.T_target_from_scan, T_true, c);
  const double sigma_z = std::sqrt(result.covariance(2, 2));
  EXPECT_LT(std::abs(error(2)), 3.0 * sigma_z) << result.message;
  EXPECT_LT(sigma_z, 0.02) << result.message;
  EXPECT_NEAR(std::sqrt(result.covariance(0, 0)), 1.0, 1e-6) << result.message;
  EXPECT_NEAR(std::sqrt(result.covariance(3, 3)) / options.prior_sigma_rotation_rad, 1.0, 0.01)
      << result.message;
}

TEST(Icp, APriorHoldsNothingTheDataSeeWell) {
  const RoughTerrain terrain(71);
  const PlaneTarget target(make_tile(terrain, 20.0, 20.0));
  const Scan scan = make_scan(terrain, 20000, 16.0, 16.0, 0.3, 0.0, 14);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.2, 0.1, -0.3), Vec3(1e-3, 1e-3, -2e-3));
  const std::vector<Vec3> points = transform(T_true.inverse(), scan.noisy_A);
  IcpOptions with_prior;
  with_prior.prior_sigma_translation_m = 1.0;
  with_prior.prior_sigma_rotation_rad = 0.1;
  const IcpResult a = align(points, target, Eigen::Isometry3d::Identity(), with_prior);
  const IcpResult b = align(points, target, Eigen::Isometry3d::Identity());
  EXPECT_TRUE(a.weak_directions.empty()) << a.message;
  // The wide prior moves the answer by a small fraction of its sigma.
  const Vec3 c = centroid(points);
  const Vector6d d = pose_error(a.T_target_from_scan, b.T_target_from_scan, c);
  for (int k = 0; k < 6; ++k) {
    EXPECT_LT(std::abs(d(k)), 0.1 * std::sqrt(b.covariance(k, k))) << k << ": " << a.message;
  }
}

TEST(Icp, ResultIsBitwiseIdenticalWithOneAndTwoThreads) {
  const RoughTerrain terrain(51);
  const PlaneTarget target(make_tile(terrain, 20.0, 20.0));
  const Scan scan = make_scan(terrain, 20000, 16.0, 16.0, 1.0, 0.02, 10);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.2, 0.1, -0.3), Vec3(1e-3, 1e-3, -2e-3));
  const std::vector<Vec3> points = transform(T_true.inverse(), scan.noisy_A);
  auto run = [&](int threads) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
    return align(points, target, Eigen::Isometry3d::Identity());
  };
  const IcpResult one = run(1);
  const IcpResult two = run(2);
  EXPECT_EQ(one.iterations, two.iterations);
  EXPECT_TRUE(one.T_target_from_scan.matrix() == two.T_target_from_scan.matrix());
  EXPECT_TRUE(one.covariance == two.covariance);
  ASSERT_EQ(one.residuals_m.size(), two.residuals_m.size());
  for (std::size_t i = 0; i < one.residuals_m.size(); ++i) {
    const bool same = (std::isnan(one.residuals_m[i]) && std::isnan(two.residuals_m[i])) ||
                      one.residuals_m[i] == two.residuals_m[i];
    ASSERT_TRUE(same) << i;
  }
  EXPECT_EQ(one.message, two.message);
}

TEST(Icp, TooFewPointsWhenTheScanIsFarFromTheTarget) {
  const PlaneTarget target(make_tile(FlatTerrain{}, 5.0, 5.0));
  std::vector<Vec3> far(100, kTileOrigin_A + Vec3(0.0, 0.0, 50.0));
  const IcpResult result = align(far, target, Eigen::Isometry3d::Identity());
  EXPECT_EQ(result.termination, Termination::kTooFewPoints);
  EXPECT_NE(result.message.find("too few points"), std::string::npos) << result.message;
  for (double r : result.residuals_m) EXPECT_TRUE(std::isnan(r));
}

TEST(Icp, NonFinitePointsGetNoCorrespondence) {
  const RoughTerrain terrain(61);
  const PlaneTarget target(make_tile(terrain, 10.0, 10.0));
  Scan scan = make_scan(terrain, 2000, 8.0, 8.0, 0.1, 0.0, 12);
  scan.noisy_A[17] = Vec3(std::nan(""), 0.0, 0.0);
  const IcpResult result = align(scan.noisy_A, target, Eigen::Isometry3d::Identity());
  EXPECT_TRUE(std::isnan(result.residuals_m[17]));
  EXPECT_EQ(result.num_correspondences, 1999u) << result.message;
}

TEST(Icp, AStepBelowATenthOfItsSigmaEndsTheIterationsAndMovesNothingThatMatters) {
  // A 80 m x 20 m strip with 1.5 m noise and 3 % gross outliers, a pipeline-like prior: with the
  // rule the ICP stops once an iteration moves the transform by under 0.1 of its sigma; without
  // it, it runs on to the absolute tolerances. Both end within a fraction of a sigma.
  const RoughTerrain terrain(41);
  const PlaneTarget target(make_tile(terrain, 30.0, 30.0));
  const Scan scan = make_scan(terrain, 10000, 40.0, 10.0, 1.5, 0.03, 10);
  const Eigen::Isometry3d T_true = make_offset(Vec3(0.1, -0.1, 0.25), Vec3(0.0, 0.0, 0.0));
  const std::vector<Vec3> points = transform(T_true.inverse(), scan.noisy_A);
  IcpOptions options;
  options.prior_sigma_translation_m = 1.0;
  options.prior_sigma_rotation_rad = 10.0e-3 * M_PI / 180.0;
  IcpOptions absolute_only = options;
  absolute_only.step_sigma_fraction = 0.0;
  const IcpResult with_rule = align(points, target, Eigen::Isometry3d::Identity(), options);
  const IcpResult without = align(points, target, Eigen::Isometry3d::Identity(), absolute_only);
  ASSERT_EQ(with_rule.termination, Termination::kConverged) << with_rule.message;
  ASSERT_EQ(without.termination, Termination::kConverged) << without.message;
  EXPECT_LT(with_rule.iterations, without.iterations);
  EXPECT_GE(with_rule.iterations, 2);
  const Vec3 c = centroid(points);
  const Vector6d d = pose_error(with_rule.T_target_from_scan, without.T_target_from_scan, c);
  const double z = std::sqrt(d.dot(without.covariance.ldlt().solve(d)));
  EXPECT_LT(z, 1.0) << "difference " << d.transpose();
  EXPECT_GT(d.head<3>().norm(), 0.0);  // they did stop at different places
  IcpOptions bad;
  bad.step_sigma_fraction = -0.1;
  ASSERT_EQ(bad.validate().size(), 1u);
  EXPECT_NE(bad.validate()[0].find("step_sigma_fraction = -0.1"), std::string::npos);
}

}  // namespace
}  // namespace xcal::registration
