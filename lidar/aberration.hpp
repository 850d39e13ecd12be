// Stellar aberration of an outgoing laser pulse (docs/conventions.md, eq. 4 of the
// cross-calibration paper): the direction the instrument fires in its own rest frame, turned into
// the direction the photon travels in the Solar System Barycentre (SSB) frame.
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

/// aberrate() and aberrate_jacobian() at one (u_N, V_L_m_s), with the boost formed once and the
/// Jacobian applied to vectors instead of formed: for a caller that needs the direction and then
/// the Jacobian's action on a few vectors (the measurement model, once per shot). The two free
/// functions above are this class. Precondition: |u_N| = 1 (to rounding: aberrate() normalises
/// its argument first, this class does not), |V| < c (std::invalid_argument otherwise).
class AberrationAt {
 public:
  AberrationAt(const Eigen::Vector3d& u_N, const Eigen::Vector3d& V_L_m_s, Aberration model);
  /// aberrate(u_N, V_L_m_s, model).
  const Eigen::Vector3d& direction() const { return direction_; }
  /// aberrate_jacobian(u_N, V_L_m_s, model) * du_N.
  Eigen::Vector3d jacobian_times(const Eigen::Vector3d& du_N) const;

 private:
  Aberration model_;
  Eigen::Vector3d u_;          // the unit input
  Eigen::Vector3d direction_;  // the unit output (relativistic: p / E, unit to rounding)
  Eigen::Vector3d beta_ = Eigen::Vector3d::Zero();
  double gamma_ = 1.0, k_ = 0.5;  // relativistic: gamma and gamma^2 / (1 + gamma)
  double inv_scale_ = 1.0;        // relativistic 1 / E; Newtonian 1 / |u + V / c|
};

}  // namespace xcal::lidar
