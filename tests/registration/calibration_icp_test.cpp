// The calibration ICP and its voxel plane map against hand-built truths: a flash strip over a
// tilted plane and over a tilted ridge, the observed ranges ray-traced at a known range bias and
// boresight plus seeded pixel noise; the ICP starts at zero and must recover the truth within
// 3 of its sigmas, with sigmas of the size the geometry allows. Also: the map's nearest plane
// against a brute-force search, thread-count independence, too few points, bad options.
#include "registration/calibration_icp.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <cmath>
#include <functional>
#include <random>

#include "dtm/ray_scene.hpp"
#include "dtm/voxel_dtm.hpp"
#include "lidar/frames.hpp"

namespace xcal::registration {
namespace {

constexpr double kT0 = 6.2e8;            // TDB s, mid-scan
constexpr double kHalfSpan_s = 60.0;     // a 120 s strip
constexpr double kAltitude_m = 700.0;    // spacecraft above the terrain
constexpr double kTileHeight_m = 250.0;  // terrain height, A = B = N axes
constexpr double kRadToMdeg = 180.0e3 / lidar::kPi;

// A body at rest in N with identity B and A frames (T_B_from_N = I), a spacecraft moving at
// 0.25 m/s along +x, nadir pointing (S +Z down): a 30 m strip, about 11 m wide.
lidar::World make_world() {
  lidar::World w;
  w.body.rotation.pole_ra_deg = -90.0;
  std::vector<lidar::StateSample> body, sc;
  const Eigen::Vector3d v_sc(0.25, 0.0, 0.0);
  for (double dt = -2 * kHalfSpan_s; dt <= 2 * kHalfSpan_s; dt += 10.0) {
    body.push_back({kT0 + dt, Eigen::Vector3d(1.2e11, -8.0e10, -3.5e10), Eigen::Vector3d::Zero()});
    sc.push_back({kT0 + dt, Eigen::Vector3d(0, 0, kTileHeight_m + kAltitude_m) + dt * v_sc, v_sc});
  }
  w.body.ephemeris_ssb = lidar::EphemerisTable(body);
  w.spacecraft.ephemeris_body = lidar::EphemerisTable(sc);
  Eigen::Matrix3d R_N_from_S;
  R_N_from_S << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  const Eigen::Vector4d q = lidar::wxyz_from_rotation(R_N_from_S);
  w.spacecraft.attitude =
      lidar::AttitudeTable({{kT0 - 2 * kHalfSpan_s, q}, {kT0 + 2 * kHalfSpan_s, q}});
  return w;
}

using Height = std::function<double(double, double)>;

// Heightfield mesh z = kTileHeight_m + h(x, y) over +-half_m at cell_m, facets facing +z.
dtm::TriangleMesh heightfield(const Height& h, double half_m, double cell_m) {
  dtm::TriangleMesh m;
  const int n = static_cast<int>(std::round(2 * half_m / cell_m));
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      const double x = -half_m + i * cell_m, y = -half_m + j * cell_m;
      m.vertices_m.emplace_back(x, y, kTileHeight_m + h(x, y));
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const std::uint32_t a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      m.facets.push_back({a, b, d});
      m.facets.push_back({a, d, c});
    }
  }
  return m;
}

// A level plane: the bias moves every point along the normal; a boresight angle moves the
// footprint along the plane and changes the heights only through the spread of the lines of
// sight (+-8 mrad), the closed form of l1_sigmas below.
double level_plane(double, double) { return 0.0; }
// A ridge whose crest crosses the track at 35 deg and falls at slope 0.3 on both sides of a
// summit (both rounded over 2-3 m), with flanks of slope 0.6: normals in every direction, so
// both boresight angles separate from the bias. (A straight ridge or a tilted plane would not:
// they are invariant along one direction, and moving the cloud along it, a combination of bias
// and boresight, changes no residual.)
double tilted_ridge(double x, double y) {
  const double c = std::cos(35.0 * lidar::kPi / 180.0), s = std::sin(35.0 * lidar::kPi / 180.0);
  const double along = x * c + y * s, across = -x * s + y * c;
  return -0.3 * std::sqrt(along * along + 9.0) - 0.6 * std::sqrt(across * across + 4.0);
}

struct Strip {
  CalibrationIcpRows rows;
  double bias_m = 0.42;
  Eigen::Vector2d boresight_mdeg{4.1, -2.7};
  dtm::VoxelDtm target;
};

// 6 x 6 pixels per frame at 10 Hz, 3.3 mrad pitch; ranges ray-traced at the truth plus
// Gaussian pixel noise of noise_m, except a fraction near_side of near-side returns whose
// ranges are 1-2.5 m short instead (uniform; the flash simulator's model of them).
Strip make_strip(const Height& h, std::uint64_t seed, double noise_m, double near_side = 0.0) {
  Strip s;
  const lidar::World world = make_world();
  lidar::InstrumentGeometry truth;
  truth.range_bias_m = s.bias_m;
  truth.boresight_rad = s.boresight_mdeg / kRadToMdeg;
  std::vector<dtm::TriangleMesh> meshes;
  meshes.push_back(heightfield(h, 40.0, 0.5));
  const dtm::RayScene scene(meshes);
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> pixel(0.0, noise_m);
  const double pitch_rad = 4 * 0.818e-3;
  for (int f = 0; f < 1200; ++f) {
    for (int r = 0; r < 6; ++r) {
      for (int c = 0; c < 6; ++c) {
        s.rows.t_tdb_s.push_back(kT0 - kHalfSpan_s + 0.1 * f);
        s.rows.los_L.push_back(
            Eigen::Vector3d(std::tan((c - 2.5) * pitch_rad), std::tan((r - 2.5) * pitch_rad), 1.0)
                .normalized());
      }
    }
  }
  lidar::ModelOptions ranges_only;
  ranges_only.compute_partials = false;
  const auto traced =
      lidar::compute_ranges(world, truth, scene, s.rows.t_tdb_s, s.rows.los_L, ranges_only);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  for (const auto& t : traced) {
    double e = pixel(rng);
    if (near_side > 0.0 && u01(rng) < near_side) e = -(1.0 + 1.5 * u01(rng));
    s.rows.range_m.push_back(t.range_m + e);
  }
  dtm::VoxelDtmOptions voxel;
  voxel.voxel_m = 0.10;
  const Eigen::AlignedBox3d roi(Eigen::Vector3d(-25, -15, kTileHeight_m - 30),
                                Eigen::Vector3d(25, 15, kTileHeight_m + 30));
  s.target = dtm::voxelize_mesh(meshes[0], roi, voxel);
  return s;
}

void expect_recovers_truth(const Strip& s, const CalibrationIcpResult& r, double max_bias_sigma_m,
                           const Eigen::Vector2d& max_sigma_mdeg) {
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_EQ(r.status, CalibrationIcpStatus::kConverged) << r.message;
  EXPECT_LT(std::abs(r.range_bias_m - s.bias_m), 3.0 * r.range_bias_sigma_m) << r.message;
  EXPECT_LT(r.range_bias_sigma_m, max_bias_sigma_m) << r.message;
  for (int k = 0; k < 2; ++k) {
    const double est = r.boresight_rad[k] * kRadToMdeg;
    const double sigma = r.boresight_sigma_rad[k] * kRadToMdeg;
    EXPECT_LT(std::abs(est - s.boresight_mdeg[k]), 3.0 * sigma) << k << ": " << r.message;
    EXPECT_LT(sigma, max_sigma_mdeg[k]) << k << ": " << r.message;
  }
  EXPECT_GT(r.num_correspondences, 0.95 * r.points_A.size()) << r.message;
  EXPECT_GE(r.iterations, 2) << r.message;  // the start is 5 mdeg and 0.4 m away
}

// The L1 precision 1.25 sigma / sqrt(N) of the pixel noise sigma, for the bias (a parameter
// seen one-to-one along near-vertical lines of sight).
double l1_bias_sigma(double noise_m, std::size_t n) {
  return std::sqrt(lidar::kPi / 2) * noise_m / std::sqrt(static_cast<double>(n));
}

// The biweight's asymptotic SD over the L1's on Gaussian noise, sqrt(E psi^2) / E psi' over
// sqrt(pi / 2), psi(z) = z (1 - (z / k)^2)^2 for |z| < k (z in SDs), by the trapezoid rule.
double biweight_over_l1_sigma(double k) {
  constexpr int kSteps = 20000;
  double psi2 = 0.0, dpsi = 0.0;
  for (int i = 0; i <= kSteps; ++i) {
    const double z = -k + 2.0 * k * i / kSteps;
    const double u2 = (z / k) * (z / k);
    const double w = (i == 0 || i == kSteps ? 0.5 : 1.0) * (2.0 * k / kSteps) *
                     std::exp(-0.5 * z * z) / std::sqrt(2.0 * lidar::kPi);
    psi2 += w * z * z * (1.0 - u2) * (1.0 - u2) * (1.0 - u2) * (1.0 - u2);
    dpsi += w * (1.0 - u2) * (1.0 - 5.0 * u2);
  }
  return std::sqrt(psi2) / dpsi / std::sqrt(lidar::kPi / 2.0);
}

TEST(CalibrationIcp, RecoversBiasAndBoresightOverATiltedRidge) {
  const Strip s = make_strip(tilted_ridge, 7, 0.5);
  const VoxelPlaneMap map(s.target);
  const CalibrationIcpResult r = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                 lidar::ModelOptions{}, s.rows, map);
  // The bias's sigma: at least the one-to-one L1 floor, inflated by its correlation with the
  // angles (the crest's tilt) by less than 2; the angles: the flanks' slopes at 700 m move the
  // heights by 4-7 mm per mdeg, against a mean height known to 2.6 mm.
  const double bias_floor = l1_bias_sigma(0.5, s.rows.range_m.size());
  expect_recovers_truth(s, r, 2.0 * bias_floor, Eigen::Vector2d(1.5, 1.5));
  EXPECT_GT(r.range_bias_sigma_m, 0.9 * bias_floor) << r.message;
}

void expect_closed_form_sigmas(const Strip& s, const CalibrationIcpResult& r, double factor) {
  // On a level plane 700 m below, r = h - rho cos(alpha + d): the bias enters one-to-one, an
  // angle through rho alpha of the pixel's offset alpha across that angle's axis (rows for dx,
  // columns for dy: alpha = (k - 2.5) x 3.27 mrad, k = 0..5), uncorrelated by symmetry. The
  // L1 covariance is (pi/2) sigma^2 (J^T J)^-1 (docs/registration.md); another M-estimator's
  // is that times factor^2, its asymptotic variance over the L1's.
  const std::size_t n = s.rows.range_m.size();
  const double pitch = 4 * 0.818e-3;
  const double alpha_rms = pitch * std::sqrt((0.25 + 2.25 + 6.25) / 3.0);
  const double angle_sigma = l1_bias_sigma(0.5, n) / (kAltitude_m * alpha_rms) * kRadToMdeg;
  expect_recovers_truth(s, r, 1.1 * l1_bias_sigma(0.5, n), Eigen::Vector2d::Constant(60.0));
  EXPECT_NEAR(r.range_bias_sigma_m / (factor * l1_bias_sigma(0.5, n)), 1.0, 0.1) << r.message;
  for (int k = 0; k < 2; ++k) {
    EXPECT_NEAR(r.boresight_sigma_rad[k] * kRadToMdeg / (factor * angle_sigma), 1.0, 0.1)
        << r.message;
  }
  EXPECT_NEAR(r.residual_scale_m, 0.5, 0.02) << r.message;
}

TEST(CalibrationIcp, SigmasOverALevelPlaneAreTheClosedFormOnes) {
  const Strip s = make_strip(level_plane, 9, 0.5);
  const VoxelPlaneMap map(s.target);
  for (const bool biweight : {true, false}) {
    CalibrationIcpOptions options;
    if (!biweight) options.biweight_iterations = 0;
    const CalibrationIcpResult r = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                   lidar::ModelOptions{}, s.rows, map, options);
    EXPECT_EQ(r.biweight_iterations > 0, biweight) << r.message;
    // The biweight's sigmas are the L1's times its relative asymptotic SD (0.91 at k = 3).
    expect_closed_form_sigmas(
        s, r, biweight ? biweight_over_l1_sigma(CalibrationIcpOptions{}.biweight_k) : 1.0);
  }
}

TEST(CalibrationIcp, BiweightResistsNearSideReturnsThatPullTheL1) {
  // 4 % of the pixels 1-2.5 m short: the L1 median moves by about -0.05 SD (F(m) = (0.5 -
  // 0.04) / 0.96), -26 mm, 9 of its sigmas; the biweight at 3 SD (1.5 m) ignores most of them.
  const Strip s = make_strip(tilted_ridge, 11, 0.5, 0.04);
  const VoxelPlaneMap map(s.target);
  CalibrationIcpOptions l1_only;
  l1_only.biweight_iterations = 0;
  const CalibrationIcpResult l1 = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                  lidar::ModelOptions{}, s.rows, map, l1_only);
  const CalibrationIcpResult r = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                 lidar::ModelOptions{}, s.rows, map);
  ASSERT_TRUE(l1.ok()) << l1.message;
  EXPECT_LT(l1.range_bias_m - s.bias_m, -5.0 * l1.range_bias_sigma_m) << l1.message;
  const double bias_floor = l1_bias_sigma(0.5, s.rows.range_m.size());
  expect_recovers_truth(s, r, 2.0 * bias_floor, Eigen::Vector2d(1.5, 1.5));
  EXPECT_GT(r.biweight_iterations, 0) << r.message;
  EXPECT_LT(std::abs(r.range_bias_m - s.bias_m), 0.5 * std::abs(l1.range_bias_m - s.bias_m))
      << r.message << "\nL1: " << l1.message;
}

TEST(CalibrationIcp, CellPlanesGiveTheSamplesAnswerWithinAFractionOfASigma) {
  // The pairs from the cells' planes (fitted once per map) against the pairs from the sample
  // nearest each line of sight, on the ridge: the same estimate within 0.3 of its sigmas.
  const Strip s = make_strip(tilted_ridge, 13, 0.5, 0.02);
  const VoxelPlaneMap map(s.target);
  CalibrationIcpOptions samples;
  samples.use_cell_planes = false;
  const CalibrationIcpResult cells = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                     lidar::ModelOptions{}, s.rows, map);
  const CalibrationIcpResult ref = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                   lidar::ModelOptions{}, s.rows, map, samples);
  ASSERT_TRUE(cells.ok() && ref.ok()) << cells.message << "\n" << ref.message;
  EXPECT_LT(std::abs(cells.range_bias_m - ref.range_bias_m), 0.3 * ref.range_bias_sigma_m)
      << cells.message << "\n"
      << ref.message;
  for (int k = 0; k < 2; ++k) {
    EXPECT_LT(std::abs(cells.boresight_rad[k] - ref.boresight_rad[k]),
              0.3 * ref.boresight_sigma_rad[k])
        << k << ": " << cells.message << "\n"
        << ref.message;
    EXPECT_NEAR(cells.boresight_sigma_rad[k] / ref.boresight_sigma_rad[k], 1.0, 0.1) << k;
  }
  EXPECT_NEAR(cells.range_bias_sigma_m / ref.range_bias_sigma_m, 1.0, 0.1);
  EXPECT_GT(cells.num_correspondences, 0.99 * ref.num_correspondences);
}

TEST(CalibrationIcp, ResultIsBitwiseIdenticalWithOneAndTwoThreads) {
  const Strip s = make_strip(tilted_ridge, 11, 0.5);
  const VoxelPlaneMap map(s.target);
  auto run = [&](int threads) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
    return calibration_icp(make_world(), lidar::InstrumentGeometry{}, lidar::ModelOptions{}, s.rows,
                           map);
  };
  const CalibrationIcpResult one = run(1);
  const CalibrationIcpResult two = run(2);
  EXPECT_EQ(one.iterations, two.iterations);
  EXPECT_EQ(one.range_bias_m, two.range_bias_m);
  EXPECT_TRUE(one.boresight_rad == two.boresight_rad);
  EXPECT_TRUE(one.covariance == two.covariance);
  EXPECT_EQ(one.message, two.message);
}

TEST(CalibrationIcp, TooFewPointsWhenTheTargetIsElsewhere) {
  Strip s = make_strip(tilted_ridge, 13, 0.5);
  for (auto& p : s.target.points_A) p.z() += 50.0;  // the terrain 50 m above the footprints
  const VoxelPlaneMap map(s.target);
  const CalibrationIcpResult r = calibration_icp(make_world(), lidar::InstrumentGeometry{},
                                                 lidar::ModelOptions{}, s.rows, map);
  EXPECT_EQ(r.status, CalibrationIcpStatus::kTooFewPoints);
  EXPECT_FALSE(r.ok());
  EXPECT_NE(r.message.find("too few points"), std::string::npos) << r.message;
}

TEST(CalibrationIcpOptions, ValidateNamesEveryBrokenRule) {
  CalibrationIcpOptions o;
  o.weight_floor_m = 0.0;
  o.max_iterations = 0;
  o.min_correspondences = 2;
  o.degenerate_ratio = 1.0;
  o.biweight_k = -1.0;
  o.biweight_iterations = -1;
  const auto e = o.validate();
  ASSERT_EQ(e.size(), 6u);
  EXPECT_NE(e[0].find("weight_floor_m = 0"), std::string::npos) << e[0];
  EXPECT_NE(e[1].find("max_iterations = 0"), std::string::npos) << e[1];
  EXPECT_NE(e[2].find("biweight_k = -1"), std::string::npos) << e[2];
  EXPECT_NE(e[3].find("biweight_iterations = -1"), std::string::npos) << e[3];
  EXPECT_NE(e[4].find("min_correspondences = 2"), std::string::npos) << e[4];
  EXPECT_NE(e[5].find("degenerate_ratio = 1"), std::string::npos) << e[5];
  CalibrationIcpRows rows;
  rows.t_tdb_s = {kT0};
  EXPECT_THROW(calibration_icp(make_world(), {}, {}, rows, VoxelPlaneMap(dtm::VoxelDtm{}), {}),
               std::invalid_argument);
}

// A cloud of samples with random normals over a 12 m box far from the A origin.
dtm::VoxelDtm random_samples(std::uint64_t seed, std::size_t n) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-6.0, 6.0);
  dtm::VoxelDtm t;
  for (std::size_t i = 0; i < n; ++i) {
    t.points_A.push_back(Eigen::Vector3d(120.0 + u(rng), -80.0 + u(rng), 230.0 + u(rng)));
    t.normals_A.push_back(Eigen::Vector3d(u(rng), u(rng), 6.5).normalized());
  }
  return t;
}

// The brute-force check of under() on a map of `t` (cells 0.8 m across, 2 m along).
void expect_under_at_least_as_good_as_every_sample_within_one_cell(const dtm::VoxelDtm& t,
                                                                   bool dense) {
  VoxelPlaneMapOptions options;
  options.cell_across_m = 0.8;
  options.cell_along_m = 2.0;
  const VoxelPlaneMap map(t, options);
  ASSERT_EQ(map.size(), t.points_A.size());
  ASSERT_EQ(map.dense(), dense);
  const Eigen::Matrix3d axes = [&] {
    Eigen::Matrix3d m;
    const Eigen::Vector3d v = map.view_A();
    const Eigen::Vector3d e1 = (Eigen::Vector3d::UnitX() - v * v.x()).normalized();
    m << e1, v.cross(e1), v;
    return m;
  }();
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  const double max_normal_m = 1.5;
  for (int q = 0; q < 300; ++q) {
    const Eigen::Vector3d p(120.0 + u(rng), -80.0 + u(rng), 230.0 + u(rng));
    // Brute force over the samples less than a cell away along every axis of the map's frame
    // (all of them lie in the 27 cells around p): the answer is at least as near as their best.
    double best = std::numeric_limits<double>::infinity();
    for (std::size_t j = 0; j < t.points_A.size(); ++j) {
      const Eigen::Vector3d local = axes.transpose() * (p - t.points_A[j]);
      if (std::abs(local.x()) >= 0.8 || std::abs(local.y()) >= 0.8 || std::abs(local.z()) >= 2.0)
        continue;
      const double h = t.normals_A[j].dot(p - t.points_A[j]);
      if (std::abs(h) > max_normal_m) continue;
      best = std::min(best, std::sqrt(std::max(0.0, (p - t.points_A[j]).squaredNorm() - h * h)));
    }
    const VoxelPlaneMap::Match m = map.under(p, max_normal_m);
    if (std::isinf(best)) continue;
    ASSERT_NE(m.plane, VoxelPlaneMap::kNoPlane);
    EXPECT_LE(m.distance_m, best + 1e-12);
    EXPECT_LE(std::abs(map.point_to_plane_m(p, m.plane)), max_normal_m);
  }
}

TEST(VoxelPlaneMap, UnderIsAtLeastAsGoodAsEverySampleWithinOneCell) {
  expect_under_at_least_as_good_as_every_sample_within_one_cell(random_samples(3, 20000), true);
}

TEST(VoxelPlaneMap, UnderIsAtLeastAsGoodAsEverySampleWithinOneCellWhenHashed) {
  // One sample 3 km away on every axis: the cells' index box (about 10^10 cells) is too large
  // for the dense layout, so the queries hash the keys.
  dtm::VoxelDtm t = random_samples(3, 20000);
  t.points_A.push_back(t.points_A.front() + Eigen::Vector3d(3000.0, 3000.0, 3000.0));
  t.normals_A.push_back(t.normals_A.front());
  expect_under_at_least_as_good_as_every_sample_within_one_cell(t, false);
}

TEST(VoxelPlaneMap, AFlatTargetAnswersTheSampleBelowAndBadInputThrows) {
  dtm::VoxelDtm t;
  for (int i = 0; i < 100; ++i) {
    for (int j = 0; j < 100; ++j) {
      t.points_A.emplace_back(100.05 + 0.1 * i, 40.05 + 0.1 * j, 230.0);
      t.normals_A.emplace_back(0.0, 0.0, 1.0);
    }
  }
  const VoxelPlaneMap map(t);
  EXPECT_NEAR(map.view_A().z(), 1.0, 1e-15);
  const Eigen::Vector3d p(104.31, 45.72, 231.8);  // nearest sample (43, 57) at (104.35, 45.75)
  const VoxelPlaneMap::Match m = map.under(p, 2.0);
  ASSERT_NE(m.plane, VoxelPlaneMap::kNoPlane);
  EXPECT_EQ(m.plane, 43u * 100u + 57u);
  EXPECT_NEAR(m.distance_m, 0.05, 1e-9);
  EXPECT_NEAR(map.point_to_plane_m(p, m.plane), 1.8, 1e-12);
  EXPECT_EQ(map.under(p, 1.7).plane, VoxelPlaneMap::kNoPlane);  // beyond the normal cut
  EXPECT_EQ(map.under(Eigen::Vector3d(104.3, 45.7, 237.5), 9.0).plane, VoxelPlaneMap::kNoPlane);
  EXPECT_EQ(VoxelPlaneMap(dtm::VoxelDtm{}).under(p, 2.0).plane, VoxelPlaneMap::kNoPlane);
  dtm::VoxelDtm bad = t;
  bad.normals_A.pop_back();
  EXPECT_THROW(VoxelPlaneMap{bad}, std::invalid_argument);
  VoxelPlaneMapOptions o;
  o.cell_across_m = -1.0;
  EXPECT_EQ(o.validate().size(), 1u);
  EXPECT_THROW(VoxelPlaneMap(t, o), std::invalid_argument);
}

}  // namespace
}  // namespace xcal::registration
