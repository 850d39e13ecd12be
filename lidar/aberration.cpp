// Aberration of the outgoing pulse: Galilean (first order) and Lorentz (exact) transformations
// of the photon direction from the instrument's rest frame to the SSB frame, and their Jacobians.
#include "lidar/aberration.hpp"

#include <cmath>
#include <stdexcept>

#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

struct Boost {
  Eigen::Vector3d beta;
  double gamma;
  double k;  // (gamma - 1) / beta^2 = gamma^2 / (1 + gamma): no division by beta^2 at rest
};

Boost boost_of(const Eigen::Vector3d& V_m_s) {
  Boost b;
  b.beta = V_m_s / kSpeedOfLight_m_s;
  const double beta2 = b.beta.squaredNorm();
  if (!(beta2 < 1.0)) throw std::invalid_argument("aberrate: |V| must be below c");
  b.gamma = 1.0 / std::sqrt(1.0 - beta2);
  b.k = b.gamma * b.gamma / (1.0 + b.gamma);
  return b;
}

}  // namespace

Eigen::Vector3d aberrate(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                         Aberration model) {
  const Eigen::Vector3d u = u_N.normalized();
  switch (model) {
    case Aberration::kNone:
      return u;
    case Aberration::kNewtonian:
      // c u + V, divided by c to keep the numbers near 1.
      return (u + V_L_m_s / kSpeedOfLight_m_s).normalized();
    case Aberration::kRelativistic: {
      // Photon four-momentum (E', p') = (1, u') boosted by -V (the instrument moves at +V in the
      // SSB frame): E = gamma (1 + beta . u'), p = u' + (gamma - 1)(u' . beta_hat) beta_hat +
      // gamma beta. |p| = E, so p / E is unit; the final normalisation only removes round-off.
      const Boost b = boost_of(V_L_m_s);
      const double ub = u.dot(b.beta);
      const Eigen::Vector3d p = u + (b.k * ub + b.gamma) * b.beta;
      return (p / (b.gamma * (1.0 + ub))).normalized();
    }
  }
  throw std::invalid_argument("aberrate: unknown aberration model");
}

Eigen::Matrix3d aberrate_jacobian(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                                  Aberration model) {
  // aberrate() normalises its input first: at a unit u_N that contributes I - u u^T.
  const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - u_N * u_N.transpose();
  switch (model) {
    case Aberration::kNone:
      return P;
    case Aberration::kNewtonian: {
      const Eigen::Vector3d w = u_N + V_L_m_s / kSpeedOfLight_m_s;
      const double norm = w.norm();
      const Eigen::Vector3d f = w / norm;
      return (Eigen::Matrix3d::Identity() - f * f.transpose()) / norm * P;
    }
    case Aberration::kRelativistic: {
      // f = p / E with dp = du + k (beta . du) beta and dE = gamma (beta . du):
      // df = (dp - f dE) / E.
      const Boost b = boost_of(V_L_m_s);
      const double ub = u_N.dot(b.beta);
      const double E = b.gamma * (1.0 + ub);
      const Eigen::Vector3d f = (u_N + (b.k * ub + b.gamma) * b.beta) / E;
      const Eigen::Matrix3d dp = Eigen::Matrix3d::Identity() + b.k * b.beta * b.beta.transpose();
      return (dp - b.gamma * f * b.beta.transpose()) / E * P;
    }
  }
  throw std::invalid_argument("aberrate_jacobian: unknown aberration model");
}

}  // namespace xcal::lidar
