// Tests of the rotation conventions (lidar/frames.hpp): SPICE's passive R1/R2/R3, active Rx/Ry,
// quaternions, the IAU body rotation model and the LIDAR lines of sight.
#include "lidar/frames.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kMatrixTolerance = 1e-14;
constexpr double kAngleTolerance_rad = 1e-13;

Eigen::Vector4d random_unit_quaternion(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  return Eigen::Vector4d(n(rng), n(rng), n(rng), n(rng)).normalized();
}

TEST(Frames, R3QuarterTurnMapsXToMinusY) {
  // Passive: the frame turns by +90 deg about z, so a fixed vector along x appears along -y.
  const Eigen::Vector3d v = R3(kPi / 2) * Eigen::Vector3d::UnitX();
  EXPECT_NEAR((v - Eigen::Vector3d(0, -1, 0)).norm(), 0.0, kMatrixTolerance);
  EXPECT_NEAR((R1(kPi / 2) * Eigen::Vector3d::UnitY() - Eigen::Vector3d(0, 0, -1)).norm(), 0.0,
              kMatrixTolerance);
  EXPECT_NEAR((R2(kPi / 2) * Eigen::Vector3d::UnitZ() - Eigen::Vector3d(-1, 0, 0)).norm(), 0.0,
              kMatrixTolerance);
}

TEST(Frames, ActiveRotationsFollowTheRightHandRule) {
  EXPECT_NEAR((Rx(kPi / 2) * Eigen::Vector3d::UnitY() - Eigen::Vector3d::UnitZ()).norm(), 0.0,
              kMatrixTolerance);
  EXPECT_NEAR((Ry(kPi / 2) * Eigen::Vector3d::UnitZ() - Eigen::Vector3d::UnitX()).norm(), 0.0,
              kMatrixTolerance);
  // Same as Eigen's AngleAxis (active).
  const double a = 0.37;
  EXPECT_NEAR((Rx(a) - Eigen::AngleAxisd(a, Eigen::Vector3d::UnitX()).toRotationMatrix()).norm(),
              0.0, kMatrixTolerance);
  EXPECT_NEAR((Ry(a) - Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix()).norm(),
              0.0, kMatrixTolerance);
  EXPECT_NEAR((R3(a) - Eigen::AngleAxisd(-a, Eigen::Vector3d::UnitZ()).toRotationMatrix()).norm(),
              0.0, kMatrixTolerance);
}

TEST(Frames, QuaternionMatchesEigenAndRoundTrips) {
  std::mt19937_64 rng(42);
  for (int i = 0; i < 200; ++i) {
    Eigen::Vector4d q = random_unit_quaternion(rng);
    const Eigen::Matrix3d r = rotation_from_wxyz(q);
    const Eigen::Quaterniond qe(q[0], q[1], q[2], q[3]);
    EXPECT_NEAR((r - qe.toRotationMatrix()).norm(), 0.0, 1e-14);
    EXPECT_NEAR((r * r.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-14);
    EXPECT_NEAR(r.determinant(), 1.0, 1e-14);
    if (q[0] < 0) q = -q;
    EXPECT_NEAR((wxyz_from_rotation(r) - q).norm(), 0.0, 1e-13);
  }
  // 90 deg about +z: [cos 45, 0, 0, sin 45] turns x into y (active).
  const Eigen::Vector4d qz(std::sqrt(0.5), 0, 0, std::sqrt(0.5));
  EXPECT_NEAR((rotation_from_wxyz(qz) * Eigen::Vector3d::UnitX() - Eigen::Vector3d::UnitY()).norm(),
              0.0, kMatrixTolerance);
  // 180 deg rotation: w = 0, still recovered.
  const Eigen::Vector4d qx(0, 1, 0, 0);
  EXPECT_NEAR((wxyz_from_rotation(rotation_from_wxyz(qx)).cwiseAbs() - qx).norm(), 0.0, 1e-14);
}

TEST(Frames, BodyFrameIsOrthonormalAndFollowsTheIauFormula) {
  BodyRotationModel m;
  m.pole_ra_deg = 86.6388;
  m.pole_dec_deg = -65.1086;
  m.pm_w0_deg = 89.6456;
  m.pm_rate_deg_day = 2010.489449;
  const double t = 6.15686469e8;
  const Eigen::Matrix3d T = T_B_from_N(m, t);
  EXPECT_NEAR((T * T.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-14);
  EXPECT_NEAR(T.determinant(), 1.0, 1e-14);
  // The pole (N frame) maps to +Z of B.
  const double ra = m.pole_ra_deg * kDegToRad, dec = m.pole_dec_deg * kDegToRad;
  const Eigen::Vector3d pole_N(std::cos(dec) * std::cos(ra), std::cos(dec) * std::sin(ra),
                               std::sin(dec));
  EXPECT_NEAR((T * pole_N - Eigen::Vector3d::UnitZ()).norm(), 0.0, 1e-14);
  // W computed independently in long double: W0 + Wdot t / 86400 mod 360.
  const long double w_deg =
      std::fmod(89.6456L + 2010.489449L * (static_cast<long double>(t) / 86400.0L), 360.0L);
  const Eigen::Matrix3d expected =
      R3(static_cast<double>(w_deg) * kDegToRad) * R1(kPi / 2 - dec) * R3(kPi / 2 + ra);
  EXPECT_NEAR((T - expected).norm(), 0.0, 1e-9);  // long double's W at 1.4e7 deg: ~1e-11 deg
}

TEST(Frames, BodyFrameSplitEpochEqualsSummedEpoch) {
  // Where t + dt is exact in double, (t, dt) and (t + dt, 0) agree; the split form keeps a
  // 2.3e-6 s light time that a summed 6e8 s epoch would round to 1.2e-7 s.
  BodyRotationModel m;
  m.pole_ra_deg = 86.6388;
  m.pole_dec_deg = -65.1086;
  m.pm_w0_deg = 89.6456;
  m.pm_rate_deg_day = 2010.489449;
  m.pole_ra_rate_deg_cy = 0.5;
  m.pole_dec_rate_deg_cy = -0.3;
  const double t = 6.0e8, dt = 0.5;
  EXPECT_NEAR((T_B_from_N(m, t, dt) - T_B_from_N(m, t + dt)).norm(), 0.0, 1e-12);
  // A light time turns the body by Wdot * dt: compare the small rotation with the rate.
  const double tau = 2.3e-6;
  const Eigen::Matrix3d d = T_B_from_N(m, t, tau) * T_B_from_N(m, t).transpose();
  const double angle = Eigen::AngleAxisd(d).angle();
  const double expected = body_angular_velocity_N(m, t).norm() * tau;
  // The matrices' entries round at 1e-16: the 9e-10 rad angle is known to a few 1e-15 rad.
  EXPECT_NEAR(angle, expected, 1e-14);
}

TEST(Frames, PoleAtJ2000PoleSpinsAboutPlusZ) {
  BodyRotationModel m;  // dec = 90 deg
  m.pm_rate_deg_day = 360.0;
  const Eigen::Vector3d w = body_angular_velocity_N(m, 1.0e8);
  EXPECT_NEAR((w - Eigen::Vector3d(0, 0, 2 * kPi / kSecondsPerDay)).norm(), 0.0, 1e-18);
}

TEST(Frames, AngularVelocityMatchesFiniteDifference) {
  BodyRotationModel m;
  m.pole_ra_deg = 86.6388;
  m.pole_dec_deg = -65.1086;
  m.pm_w0_deg = 89.6456;
  m.pm_rate_deg_day = 2010.489449;
  m.pole_ra_rate_deg_cy = 3.0e4;  // exaggerated so that the precession terms show
  m.pole_dec_rate_deg_cy = -2.0e4;
  // Central difference: truncation (h w)^2 / 6 = 3e-10 relative; the exaggerated rates put ra
  // near 6e3 deg, whose rounding (1e-12 deg) divided by 2h adds 1e-13 rad/s.
  const double t = 6.1e8, h = 0.1;
  // dC/dt = -[w_B]x C, w_N = C^T w_B (C = T_B_from_N).
  const Eigen::Matrix3d C = T_B_from_N(m, t);
  const Eigen::Matrix3d dC = (T_B_from_N(m, t, h) - T_B_from_N(m, t, -h)) / (2 * h);
  const Eigen::Matrix3d W = -dC * C.transpose();
  const Eigen::Vector3d w_B(W(2, 1), W(0, 2), W(1, 0));
  const Eigen::Vector3d w_N = body_angular_velocity_N(m, t);
  EXPECT_NEAR((C.transpose() * w_B - w_N).norm(), 0.0, 2e-9 * w_N.norm());
}

TEST(Frames, ShapeFrameIs321) {
  const Eigen::Vector3d ypr(1000.0, 24.7, -5.2);
  const Eigen::Matrix3d T = T_A_from_B(ypr);
  EXPECT_NEAR((T - R1(-5.2 * kMdegToRad) * R2(24.7 * kMdegToRad) * R3(1000.0 * kMdegToRad)).norm(),
              0.0, kMatrixTolerance);
  // Pure 90 deg yaw is R3(90 deg): x_B appears as -y_A.
  EXPECT_NEAR((T_A_from_B(Eigen::Vector3d(90e3, 0, 0)) * Eigen::Vector3d::UnitX() -
               Eigen::Vector3d(0, -1, 0))
                  .norm(),
              0.0, kMatrixTolerance);
  EXPECT_NEAR((T_A_from_B(Eigen::Vector3d::Zero()) - Eigen::Matrix3d::Identity()).norm(), 0.0, 0.0);
}

TEST(Frames, ScanningLineOfSightOnKnownAngles) {
  EXPECT_NEAR((scanning_los_L(0, 0) - Eigen::Vector3d::UnitZ()).norm(), 0.0, kMatrixTolerance);
  const Eigen::Vector3d el = scanning_los_L(0, 0.1);
  EXPECT_NEAR(el.x(), std::sin(0.1), kMatrixTolerance);  // el > 0 tilts toward +X
  EXPECT_NEAR(el.y(), 0.0, kMatrixTolerance);
  const Eigen::Vector3d az = scanning_los_L(0.1, 0);
  EXPECT_NEAR(az.y(), -std::sin(0.1), kMatrixTolerance);  // az > 0 tilts toward -Y
  EXPECT_NEAR(az.x(), 0.0, kMatrixTolerance);
  const double a = 0.07, e = -0.04;
  EXPECT_NEAR((scanning_los_L(a, e) - Rx(a) * Ry(e) * Eigen::Vector3d::UnitZ()).norm(), 0.0,
              kMatrixTolerance);
  EXPECT_NEAR(scanning_los_L(a, e).norm(), 1.0, kMatrixTolerance);
}

TEST(Frames, FlashLineOfSightOnKnownPixels) {
  const double ifov = 0.818e-3;
  EXPECT_NEAR((flash_los_L(63.5, 63.5, 63.5, 63.5, ifov) - Eigen::Vector3d::UnitZ()).norm(), 0.0,
              kMatrixTolerance);
  const Eigen::Vector3d right = flash_los_L(64.5, 63.5, 63.5, 63.5, ifov);
  EXPECT_NEAR(right.x() / right.z(), std::tan(ifov), kMatrixTolerance);
  EXPECT_NEAR(right.y(), 0.0, kMatrixTolerance);
  const Eigen::Vector3d down = flash_los_L(63.5, 65.5, 63.5, 63.5, ifov);
  EXPECT_NEAR(down.y() / down.z(), std::tan(2 * ifov), kMatrixTolerance);  // rows along +Y
  EXPECT_NEAR(down.norm(), 1.0, kMatrixTolerance);
}

TEST(Frames, BoresightIsRxThenRy) {
  const Eigen::Vector3d u = scanning_los_L(0.01, 0.02);
  const double dx = 1e-3, dy = -2e-3;
  EXPECT_NEAR((apply_boresight(u, dx, dy) - Rx(dx) * Ry(dy) * u).norm(), 0.0, kMatrixTolerance);
  // A small dy on the boresight tilts it by dy toward +X; dx toward -Y.
  const Eigen::Vector3d z = Eigen::Vector3d::UnitZ();
  EXPECT_NEAR(apply_boresight(z, 0, dy).x(), std::sin(dy), kAngleTolerance_rad);
  EXPECT_NEAR(apply_boresight(z, dx, 0).y(), -std::sin(dx), kAngleTolerance_rad);
  EXPECT_EQ(apply_boresight(u, 0, 0), u);
}

}  // namespace
}  // namespace xcal::lidar
