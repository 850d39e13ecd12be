// Stellar aberration of an outgoing laser pulse (SPEC section 3, eq. 4 of the cross-calibration
// paper): the direction the instrument fires in its own rest frame, turned into the direction
// the photon travels in the Solar System Barycentre (SSB) frame.
#pragma once

#include <Eigen/Core>

namespace xcal::lidar {

/// Which aberration model turns the instrument-frame direction into the SSB-frame direction.
enum class Aberration {
  kNone,          ///< u = u_N: diagnostics only (moves a 700 m intercept by ~7 cm at 30 km/s)
  kNewtonian,     ///< u = normalize(c u_N + V): Galilean composition, first order in v/c
  kRelativistic,  ///< Lorentz transformation of the photon direction (exact)
};

/// Direction of the photon in the SSB frame for a pulse fired along the unit vector u_N (N axes,
/// instrument rest frame) by an instrument moving with SSB velocity V_L_m_s.
/// Relativistic (beta = V / c, gamma = 1 / sqrt(1 - beta^2)), boosting the photon's
/// four-momentum (1, u') from the instrument frame to the SSB frame:
///   u = [u' + gamma beta + gamma^2 / (1 + gamma) (u' . beta) beta] / [gamma (1 + u' . beta)].
/// The two models differ by O(beta^2) (1e-8 rad at 30 km/s). Precondition: |V| < c.
Eigen::Vector3d aberrate(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                         Aberration model);

/// d aberrate(u_N + du, V) / d du at u_N (3x3, analytic), for the partials of the range with
/// respect to the boresight angles. Precondition: |u_N| = 1, |V| < c.
Eigen::Matrix3d aberrate_jacobian(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s,
                                  Aberration model);

}  // namespace xcal::lidar
