// Aberration of the outgoing pulse: Galilean (first order) and Lorentz (exact) transformations
// of the photon direction from the instrument's rest frame to the SSB frame, and their Jacobians.
#include "lidar/aberration.hpp"

#include <cmath>
#include <stdexcept>

#include "lidar/time.hpp"

namespace xcal::lidar {

AberrationAt::AberrationAt(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                           Aberration model)
    : model_(model), u_(u_N) {
  constexpr double kInvC = 1.0 / kSpeedOfLight_m_s;
  switch (model) {
    case Aberration::kNone:
      direction_ = u_;
      return;
    case Aberration::kNewtonian: {
      // c u + V, divided by c to keep the numbers near 1.
      const Eigen::Vector3d w = u_ + V_L_m_s * kInvC;
      inv_scale_ = 1.0 / w.norm();
      direction_ = w * inv_scale_;
      return;
    }
    case Aberration::kRelativistic: {
      // Photon four-momentum (E', p') = (1, u') boosted by -V (the instrument moves at +V in the
      // SSB frame): E = gamma (1 + beta . u'), p = u' + (gamma - 1)(u' . beta_hat) beta_hat +
      // gamma beta, with (gamma - 1) / beta^2 = gamma^2 / (1 + gamma) = k (no division by beta^2
      // at rest). With s = sqrt(1 - beta^2): gamma = 1 / s, k = 1 / (s (1 + s)) and 1 / E =
      // s / (1 + beta . u'), two independent divisions. |p| = E exactly, so p / E is the unit
      // direction (to a few ulp: no further normalisation).
      beta_ = V_L_m_s * kInvC;
      const double beta2 = beta_.squaredNorm();
      if (!(beta2 < 1.0)) throw std::invalid_argument("aberrate: |V| must be below c");
      const double s = std::sqrt(1.0 - beta2);
      const double ub = u_.dot(beta_);
      k_ = 1.0 / (s * (1.0 + s));
      inv_scale_ = s / (1.0 + ub);
      gamma_ = (1.0 + s) * k_;
      direction_ = (u_ + (k_ * ub + gamma_) * beta_) * inv_scale_;
      return;
    }
  }
  throw std::invalid_argument("aberrate: unknown aberration model");
}

Eigen::Vector3d AberrationAt::jacobian_times(const Eigen::Vector3d& du_N) const {
  // aberrate() normalises its input first: at a unit u that contributes P = I - u u^T.
  const Eigen::Vector3d Pdu = du_N - u_ * u_.dot(du_N);
  switch (model_) {
    case Aberration::kNone:
      return Pdu;
    case Aberration::kNewtonian:
      // f = w / |w|: df = (I - f f^T) dw / |w|.
      return (Pdu - direction_ * direction_.dot(Pdu)) * inv_scale_;
    case Aberration::kRelativistic: {
      // f = p / E with dp = du + k (beta . du) beta and dE = gamma (beta . du):
      // df = (dp - f dE) / E.
      const double bdu = beta_.dot(Pdu);
      return (Pdu + (k_ * bdu) * beta_ - (gamma_ * bdu) * direction_) * inv_scale_;
    }
  }
  throw std::invalid_argument("aberrate_jacobian: unknown aberration model");
}

Eigen::Vector3d aberrate(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                         Aberration model) {
  return AberrationAt(u_N.normalized(), V_L_m_s, model).direction();
}

Eigen::Matrix3d aberrate_jacobian(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                                  Aberration model) {
  const AberrationAt at(u_N, V_L_m_s, model);
  Eigen::Matrix3d J;
  for (int i = 0; i < 3; ++i) J.col(i) = at.jacobian_times(Eigen::Vector3d::Unit(i));
  return J;
}

}  // namespace xcal::lidar
