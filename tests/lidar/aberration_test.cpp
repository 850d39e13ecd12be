// Aberration of the outgoing pulse against closed forms: the relativistic formula's known
// answers (a photon fired at right angles to the motion), its exact inverse, the second-order
// difference between the Newtonian and relativistic models, and the Jacobians.
#include "lidar/aberration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kC = kSpeedOfLight_m_s;
constexpr double kUnitTol = 1e-15;  // round-off of a unit vector

// A unit vector at angle theta from unit axis a, in the plane of a and b.
Eigen::Vector3d at_angle(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double theta) {
  const Eigen::Vector3d e = (b - b.dot(a) * a).normalized();
  return std::cos(theta) * a + std::sin(theta) * e;
}

TEST(Aberration, NoneReturnsTheFiredDirection) {
  const Eigen::Vector3d u = Eigen::Vector3d(0.3, -0.4, 0.8).normalized();
  const Eigen::Vector3d V(2.0e4, -1.0e4, 5.0e3);
  EXPECT_LT((aberrate(u, V, Aberration::kNone) - u).norm(), kUnitTol);
}

TEST(Aberration, BothModelsAreIdentityAtRest) {
  const Eigen::Vector3d u = Eigen::Vector3d(-0.2, 0.9, 0.1).normalized();
  for (Aberration m : {Aberration::kNewtonian, Aberration::kRelativistic}) {
    EXPECT_LT((aberrate(u, Eigen::Vector3d::Zero(), m) - u).norm(), kUnitTol);
  }
}

TEST(Aberration, RelativisticPerpendicularShotLeansByExactlyBeta) {
  // Fired at 90 deg to V in the instrument frame: in the SSB frame cos(theta) = beta exactly
  // (cos theta = (cos theta' + beta) / (1 + beta cos theta')), and the component along the
  // original direction is 1 / gamma.
  const Eigen::Vector3d v_hat = Eigen::Vector3d(1.0, 2.0, -0.5).normalized();
  const Eigen::Vector3d u = v_hat.unitOrthogonal();
  const double v = 3.0e4;
  const double beta = v / kC;
  const Eigen::Vector3d out = aberrate(u, v * v_hat, Aberration::kRelativistic);
  EXPECT_NEAR(out.dot(v_hat), beta, kUnitTol);
  EXPECT_NEAR(out.dot(u), std::sqrt(1.0 - beta * beta), kUnitTol);
  EXPECT_NEAR(out.norm(), 1.0, kUnitTol);
  // Newtonian: normalize(u + beta): tan(lean) = beta.
  const Eigen::Vector3d newton = aberrate(u, v * v_hat, Aberration::kNewtonian);
  EXPECT_NEAR(newton.dot(v_hat), beta / std::sqrt(1.0 + beta * beta), kUnitTol);
}

TEST(Aberration, RelativisticGeneralAngleFollowsTheAberrationFormula) {
  // cos theta = (cos theta' + beta) / (1 + beta cos theta'), in the plane of u' and V.
  const Eigen::Vector3d v_hat = Eigen::Vector3d(0.2, -0.7, 0.4).normalized();
  const Eigen::Vector3d other(0.5, 0.5, 0.1);
  const double beta = 0.3;  // far from small so that every term of the formula matters
  for (double theta_prime : {0.1, 0.7, 1.3, 2.0, 2.9}) {
    const Eigen::Vector3d u = at_angle(v_hat, other, theta_prime);
    const Eigen::Vector3d out = aberrate(u, beta * kC * v_hat, Aberration::kRelativistic);
    const double expected_cos =
        (std::cos(theta_prime) + beta) / (1.0 + beta * std::cos(theta_prime));
    EXPECT_NEAR(out.dot(v_hat), expected_cos, 1e-14) << "theta' = " << theta_prime;
    // Stays in the plane of u' and V.
    EXPECT_NEAR(out.dot(u.cross(v_hat).normalized()), 0.0, 1e-14);
  }
}

TEST(Aberration, RelativisticInverseBoostRecoversTheFiredDirection) {
  std::mt19937 rng(7);
  std::normal_distribution<double> g(0.0, 1.0);
  for (int i = 0; i < 50; ++i) {
    const Eigen::Vector3d u = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    const Eigen::Vector3d V = 3.0e4 * Eigen::Vector3d(g(rng), g(rng), g(rng));
    const Eigen::Vector3d back =
        aberrate(aberrate(u, V, Aberration::kRelativistic), -V, Aberration::kRelativistic);
    EXPECT_LT((back - u).norm(), 4 * kUnitTol);
  }
}

TEST(Aberration, NewtonianAndRelativisticDifferAtSecondOrderOnly) {
  // Expanding both to O(beta^2): N - R = (beta^2 cos theta / 2)(cos theta u' - v_hat), so
  // |N - R| = beta^2 |cos theta| sin theta / 2 (+ O(beta^3)); the first-order terms are equal.
  const Eigen::Vector3d v_hat = Eigen::Vector3d(0.6, -0.3, 0.74).normalized();
  const Eigen::Vector3d other(0.0, 1.0, 0.0);
  const double v = 3.0e4;
  const double beta = v / kC;
  for (double theta : {0.3, 0.7853981633974483, 1.0471975511965976, 2.2}) {
    const Eigen::Vector3d u = at_angle(v_hat, other, theta);
    const double d1 = (aberrate(u, v * v_hat, Aberration::kNewtonian) -
                       aberrate(u, v * v_hat, Aberration::kRelativistic))
                          .norm();
    const double expected = 0.5 * beta * beta * std::abs(std::cos(theta)) * std::sin(theta);
    EXPECT_NEAR(d1 / expected, 1.0, 2e-3) << "theta = " << theta;
    // Compared with beta^2 itself: of that order, and not smaller or larger.
    EXPECT_LT(d1, 0.5 * beta * beta);
    EXPECT_GT(d1, 0.05 * beta * beta);
    // Scales with v^2: doubling v multiplies the difference by 4 (to O(beta)).
    const double d2 = (aberrate(u, 2 * v * v_hat, Aberration::kNewtonian) -
                       aberrate(u, 2 * v * v_hat, Aberration::kRelativistic))
                          .norm();
    EXPECT_NEAR(d2 / d1, 4.0, 4e-3) << "theta = " << theta;
    // The aberration itself is first order: beta sin(theta) (7 cm at 700 m).
    const double lean = (aberrate(u, v * v_hat, Aberration::kRelativistic) - u).norm();
    EXPECT_NEAR(lean / (beta * std::sin(theta)), 1.0, 1e-3);
  }
}

TEST(Aberration, JacobiansMatchCentralDifferences) {
  std::mt19937 rng(11);
  std::normal_distribution<double> g(0.0, 1.0);
  constexpr double kStep = 1e-6;
  constexpr double kJacobianTol = 1e-9;  // truncation ~h^2, round-off ~1e-16 / h
  for (Aberration m : {Aberration::kNone, Aberration::kNewtonian, Aberration::kRelativistic}) {
    for (int i = 0; i < 20; ++i) {
      const Eigen::Vector3d u = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
      // A large velocity so that the Jacobians differ visibly from the projector.
      const Eigen::Vector3d V = 3.0e7 * Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
      const Eigen::Matrix3d J = aberrate_jacobian(u, V, m);
      for (int k = 0; k < 3; ++k) {
        const Eigen::Vector3d e = Eigen::Vector3d::Unit(k);
        const Eigen::Vector3d fd =
            (aberrate(u + kStep * e, V, m) - aberrate(u - kStep * e, V, m)) / (2 * kStep);
        EXPECT_LT((J.col(k) - fd).norm(), kJacobianTol) << "model " << static_cast<int>(m);
      }
    }
  }
}

TEST(Aberration, ThrowsAtOrAboveTheSpeedOfLight) {
  const Eigen::Vector3d u(0, 0, 1);
  EXPECT_THROW(aberrate(u, Eigen::Vector3d(kC, 0, 0), Aberration::kRelativistic),
               std::invalid_argument);
  EXPECT_THROW(aberrate_jacobian(u, Eigen::Vector3d(0, 2 * kC, 0), Aberration::kRelativistic),
               std::invalid_argument);
}

}  // namespace
}  // namespace xcal::lidar
