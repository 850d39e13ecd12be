// The estimators of the scan stages against a simulated truth on a rough tile: the OLA trajectory
// correction (Gauss-Newton, its Hermite series between anchors, the bracketing choice) and the
// flash calibration fit (bias, boresight, jump size; the parameter layout). The truth world is
// the a-priori world with a known trajectory error or instrument misalignment; the observed ranges
// are the ray-traced model's at the truth plus seeded noise.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "dtm/ray_scene.hpp"
#include "lidar/frames.hpp"
#include "registration/flash_calibration.hpp"
#include "registration/trajectory_correction.hpp"
#include "tests/dtm/test_meshes.hpp"

namespace xcal::registration {
namespace {

constexpr double kT0 = 6.2e8;            // TDB s, mid-scan
constexpr double kHalfSpan_s = 75.0;     // a 150 s scan
constexpr double kAltitude_m = 700.0;    // spacecraft above the tile
constexpr double kTileHeight_m = 250.0;  // the tile's plane, A = B = N axes
constexpr double kRadToMdeg = 180.0e3 / lidar::kPi;

// A body at rest in N with identity B and A frames (pole at +Z, ra = -90 deg: T_B_from_N = I), a
// spacecraft moving at 0.2 m/s along +x above the tile, nadir pointing (S +Z down).
lidar::World make_world() {
  lidar::World w;
  w.body.rotation.pole_ra_deg = -90.0;
  std::vector<lidar::StateSample> body, sc;
  const Eigen::Vector3d v_sc(0.2, 0.0, 0.0);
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

const dtm::RayScene& tile_scene() {
  static const dtm::RayScene* scene = [] {
    std::vector<dtm::TriangleMesh> meshes;
    meshes.push_back(
        dtm::testing::make_rough_tile(280, 280, 0.5, 3.0, 7, Eigen::Vector3d(0, 0, kTileHeight_m)));
    return new dtm::RayScene(std::move(meshes));
  }();
  return *scene;
}

lidar::ModelOptions ranges_only() {
  lidar::ModelOptions m;
  m.compute_partials = false;
  return m;
}

std::vector<double> observed(const std::vector<lidar::RangeResult>& truth,
                             const std::vector<double>& noise_m) {
  std::vector<double> r(truth.size());
  for (std::size_t i = 0; i < truth.size(); ++i) r[i] = truth[i].range_m + noise_m[i];
  return r;
}

TEST(TrajectoryCorrection, HermiteReproducesACubicBetweenAnchorsAndLinesOutside) {
  // c(t) = a + b s + c s^2 + d s^3 per axis, s = t - 1000: values and rates at t = 1000, 1100.
  const Eigen::Vector3d a(0.1, -0.2, 0.3), b(1e-3, 2e-3, -1e-3), c(-2e-5, 1e-5, 3e-5),
      d(1e-7, -3e-7, 2e-7);
  auto value = [&](double s) -> Eigen::Vector3d { return a + s * b + s * s * c + s * s * s * d; };
  auto rate = [&](double s) -> Eigen::Vector3d { return b + 2 * s * c + 3 * s * s * d; };
  std::vector<TrajectoryAnchor> anchors(2);
  for (int k = 0; k < 2; ++k) {
    anchors[k].t_mid_s = 1000.0 + 100.0 * k;
    anchors[k].c0_m = value(100.0 * k);
    anchors[k].c1_m_s = rate(100.0 * k);
  }
  for (double s : {0.0, 13.0, 50.0, 77.7, 100.0}) {
    const TrajectoryCorrection got = correction_at(anchors, 1000.0 + s);
    EXPECT_LT((got.c_m - value(s)).norm(), 1e-12) << s;
    EXPECT_LT((got.c_dot_m_s - rate(s)).norm(), 1e-13) << s;
  }
  const TrajectoryCorrection before = correction_at(anchors, 900.0);
  EXPECT_LT((before.c_m - (anchors[0].c0_m - 100.0 * anchors[0].c1_m_s)).norm(), 1e-14);
  const TrajectoryCorrection after = correction_at(anchors, 1300.0);
  EXPECT_LT((after.c_m - (anchors[1].c0_m + 200.0 * anchors[1].c1_m_s)).norm(), 1e-14);
  EXPECT_EQ(correction_at({}, 5.0).c_m, Eigen::Vector3d::Zero());
}

TEST(TrajectoryCorrection, BracketPicksTheNearestAnchorOnEachSide) {
  std::vector<TrajectoryAnchor> anchors(4);
  const char* ids[] = {"A", "B", "C", "D"};
  const double t[] = {0.0, 100.0, 500.0, 900.0};
  for (int k = 0; k < 4; ++k) {
    anchors[k].scan_id = ids[k];
    anchors[k].t_mid_s = t[k];
  }
  const Bracket b = bracketing_anchors(anchors, 200.0, 400.0);
  ASSERT_EQ(b.anchors.size(), 2u);
  EXPECT_EQ(b.scan_ids, "B, C");
  EXPECT_EQ(bracketing_anchors(anchors, 950.0, 990.0).scan_ids, "D");
  EXPECT_TRUE(bracketing_anchors({}, 0.0, 1.0).anchors.empty());
}

TEST(TrajectoryCorrection, GaussNewtonRecoversAnInjectedOffsetAndRateOnRoughTerrain) {
  const lidar::World apriori = make_world();
  TrajectoryAnchor truth;
  truth.t_mid_s = kT0;
  truth.c0_m = Eigen::Vector3d(0.25, -0.18, 0.12);
  truth.c1_m_s = Eigen::Vector3d(2e-3, -1e-3, 5e-4);
  const lidar::World world_true = corrected_world(apriori, {truth});
  const lidar::InstrumentGeometry ola;
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> angle(-0.07, 0.07);  // +-4 deg raster
  std::normal_distribution<double> noise(0.0, 0.02);
  TrajectoryFitShots shots;
  const int n = 20000;
  std::vector<double> e(n);
  for (int i = 0; i < n; ++i) {
    shots.t_tdb_s.push_back(kT0 - kHalfSpan_s + 2 * kHalfSpan_s * i / (n - 1));
    const double az = angle(rng), el = angle(rng);
    shots.los_L.emplace_back(std::sin(el), -std::sin(az) * std::cos(el),
                             std::cos(az) * std::cos(el));
    e[i] = noise(rng);
  }
  shots.range_m =
      observed(lidar::compute_ranges(world_true, ola, tile_scene(), shots.t_tdb_s, shots.los_L), e);
  shots.model = lidar::compute_ranges(apriori, ola, tile_scene(), shots.t_tdb_s, shots.los_L,
                                      shots.range_m, ranges_only());
  shots.t_begin_s = shots.t_tdb_s.front();
  shots.t_end_s = shots.t_tdb_s.back();
  const TrajectoryFitResult fit =
      fit_trajectory_correction(apriori, ola, tile_scene(), ranges_only(), shots, "OLA-T");
  ASSERT_TRUE(fit.ok()) << fit.message;
  EXPECT_EQ(fit.anchor.scan_id, "OLA-T");
  EXPECT_DOUBLE_EQ(fit.anchor.t_mid_s, kT0);
  for (int k = 0; k < 3; ++k) {
    const double sigma = std::sqrt(fit.anchor.covariance(k, k));
    EXPECT_LT(std::abs(fit.anchor.c0_m[k] - truth.c0_m[k]), std::max(4 * sigma, 0.005))
        << "axis " << k << " sigma " << sigma;
    const double sigma_rate = std::sqrt(fit.anchor.covariance(3 + k, 3 + k)) / fit.dt_scale_s;
    EXPECT_LT(std::abs(fit.anchor.c1_m_s[k] - truth.c1_m_s[k]), std::max(4 * sigma_rate, 1e-4))
        << "axis " << k;
  }
  EXPECT_GE(fit.gauss_newton_steps, 2);  // one linear step is not the consistent solution
}

TEST(TrajectoryCorrection, InvalidOptionsAreNamed) {
  TrajectoryFitOptions o;
  o.residual_gate_m = -1.0;
  o.max_gauss_newton_steps = 0;
  const auto e = o.validate();
  ASSERT_EQ(e.size(), 2u);
  EXPECT_NE(e[0].find("max_gauss_newton_steps = 0"), std::string::npos);
  EXPECT_NE(e[1].find("residual_gate_m = -1"), std::string::npos);
}

// A flash scan over the tile: 6x6 pixels per frame at 10 Hz, frame jitter and pixel noise.
struct FlashCase {
  FlashFitRows rows;
  double bias_m = 0.42;
  Eigen::Vector2d boresight_mdeg{4.1, -2.7};
  double jump_m = 2.9;
};

FlashCase make_flash_case(std::uint64_t seed, bool with_jumps) {
  FlashCase c;
  const lidar::World world = make_world();
  lidar::InstrumentGeometry truth;
  truth.range_bias_m = c.bias_m;
  truth.boresight_rad = c.boresight_mdeg / kRadToMdeg;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> jitter(0.0, 0.3), pixel(0.0, 0.5);
  std::uniform_real_distribution<double> intensity(200.0, 1400.0);
  const int frames = 1500;
  const double pitch_rad = 4 * 0.818e-3;
  std::vector<double> t, e;
  std::vector<Eigen::Vector3d> los;
  for (int f = 0; f < frames; ++f) {
    const double jf = jitter(rng);
    const bool jump = with_jumps && (f % 100) >= 90;  // runs of 10 frames
    for (int r = 0; r < 6; ++r) {
      for (int col = 0; col < 6; ++col) {
        t.push_back(kT0 - kHalfSpan_s + 0.1 * f);
        los.push_back(
            Eigen::Vector3d(std::tan((col - 2.5) * pitch_rad), std::tan((r - 2.5) * pitch_rad), 1.0)
                .normalized());
        e.push_back(jf + pixel(rng) + (jump ? c.jump_m : 0.0));
        c.rows.frame.push_back(static_cast<std::uint32_t>(f));
        c.rows.intensity_dn.push_back(intensity(rng));
        c.rows.on_jump_frame.push_back(jump);
      }
    }
  }
  const std::vector<double> rho =
      observed(lidar::compute_ranges(world, truth, tile_scene(), t, los), e);
  c.rows.t_tdb_s = t;
  c.rows.los_L = los;
  c.rows.range_m = rho;
  c.rows.model = lidar::compute_ranges(world, lidar::InstrumentGeometry{}, tile_scene(), t, los,
                                       rho, lidar::ModelOptions{});
  return c;
}

TEST(FlashCalibration, RecoversBiasAndBoresightWithinTheirSigmas) {
  const FlashCase c = make_flash_case(3, false);
  FlashCalibrationOptions options;
  options.lsq.near_side_outliers = false;  // the noise here is Gaussian
  const FlashCalibrationResult r =
      fit_flash_calibration(make_world(), lidar::InstrumentGeometry{}, tile_scene(),
                            lidar::ModelOptions{}, c.rows, options);
  ASSERT_TRUE(r.ok()) << r.fit.message;
  EXPECT_EQ(r.layout.size, 3);
  EXPECT_LT(std::abs(r.range_bias_m - c.bias_m), 3.5 * r.range_bias_sigma_m)
      << r.range_bias_m << " +- " << r.range_bias_sigma_m;
  // Range-bias precision is bounded by jitter / sqrt(frames) (docs/conventions.md).
  EXPECT_GT(r.range_bias_sigma_m, 0.3 / std::sqrt(1500.0) * 0.9);
  for (int k = 0; k < 2; ++k) {
    const double est = r.boresight_rad[k] * kRadToMdeg;
    const double sigma = r.boresight_sigma_rad[k] * kRadToMdeg;
    EXPECT_LT(std::abs(est - c.boresight_mdeg[k]), 3.5 * sigma)
        << k << ": " << est << " +- " << sigma;
    EXPECT_LT(sigma, 3.0);  // the rough tile observes the boresight (a flat one would not)
  }
  EXPECT_GE(r.passes, 2);  // the first pass linearises 5 mdeg away from the truth
  std::size_t fitted = 0;
  for (double p : r.postfit_m) fitted += std::isfinite(p);
  EXPECT_EQ(fitted, r.fit.num_used);
}

TEST(FlashCalibration, EstimatesTheJumpSizeOnFlaggedFrames) {
  FlashCase c = make_flash_case(5, true);
  FlashCalibrationOptions options;
  options.lsq.near_side_outliers = false;
  const FlashCalibrationResult r =
      fit_flash_calibration(make_world(), lidar::InstrumentGeometry{}, tile_scene(),
                            lidar::ModelOptions{}, c.rows, options);
  ASSERT_TRUE(r.ok()) << r.fit.message;
  ASSERT_EQ(r.layout.jump, 3);
  EXPECT_LT(std::abs(r.jump_increment_m - c.jump_m), 3.5 * r.jump_increment_sigma_m);
  EXPECT_LT(std::abs(r.range_bias_m - c.bias_m), 3.5 * r.range_bias_sigma_m);
}

TEST(FlashCalibration, LayoutNamesTheColumnsInOrder) {
  const auto l = FlashParameterLayout::make(true, ClockTerms::kQuadratic);
  EXPECT_EQ(l.jump, 3);
  EXPECT_EQ(l.clock_b, 4);
  EXPECT_EQ(l.clock_a, 5);
  EXPECT_EQ(l.size, 6);
  EXPECT_EQ(l.names(), (std::vector<std::string>{"range_bias", "boresight_dx", "boresight_dy",
                                                 "range_jump", "clock_b", "clock_a"}));
  const auto m = FlashParameterLayout::make(false, ClockTerms::kLinear);
  EXPECT_EQ(m.jump, -1);
  EXPECT_EQ(m.clock_b, 3);
  EXPECT_EQ(m.size, 4);
  EXPECT_EQ(intensity_class(500.0, {150, 250, 350, 450, 550}), 4);
  EXPECT_EQ(intensity_class(100.0, {150, 250}), 0);
}

TEST(FlashCalibration, InvalidOptionsAreNamed) {
  FlashCalibrationOptions o;
  o.max_passes = 0;
  o.intensity_class_edges_dn = {300, 200};
  const auto e = o.validate();
  ASSERT_EQ(e.size(), 2u);
  EXPECT_NE(e[0].find("max_passes = 0"), std::string::npos);
  EXPECT_NE(e[1].find("intensity_class_edges_dn"), std::string::npos);
}

}  // namespace
}  // namespace xcal::registration
