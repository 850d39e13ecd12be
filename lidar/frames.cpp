// Rotations with the spec's conventions: passive R1/R2/R3 (SPICE), active Rx/Ry, Hamilton
// quaternions, the IAU body rotation model evaluated at (t, dt) and the LIDAR lines of sight.
#include "lidar/frames.hpp"

#include <cmath>

#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kSecondsPerJulianCentury = kSecondsPerDay * kDaysPerJulianCentury;

// x mod 360 in [0, 360).
double wrap_deg(double x) {
  double r = std::fmod(x, 360.0);
  if (r < 0.0) r += 360.0;
  return r;
}

// rate * (t + dt) / unit reduced modulo 360 deg, with t/unit split into whole units and a
// remainder, and the product's rounding error recovered with fma, so that the reduction adds
// no error beyond that of rate itself (W at 6e8 s is about 1.4e7 deg).
double angle_deg(double rate_deg_per_unit, double unit_s, double t_s, double dt_s) {
  const double n = std::floor(t_s / unit_s);
  const double rem_s = std::fma(-n, unit_s, t_s);  // exact: t - n * unit
  const double p = rate_deg_per_unit * n;
  const double p_err = std::fma(rate_deg_per_unit, n, -p);
  return wrap_deg(wrap_deg(p) + p_err + rate_deg_per_unit * (rem_s / unit_s) +
                  rate_deg_per_unit * (dt_s / unit_s));
}

struct EulerAngles {
  double ra_rad, dec_rad, w_rad;
};

// accel * ((t + dt) / unit)^2 with dt kept apart: accel (u^2 + du (2 u + du)).
double quadratic_deg(double accel, double unit_s, double t_s, double dt_s) {
  if (accel == 0.0) return 0.0;
  const double u = t_s / unit_s, du = dt_s / unit_s;
  return accel * (u * u + du * (2.0 * u + du));
}

EulerAngles iau_angles(const BodyRotationModel& m, double t_tdb_s, double dt_s) {
  double ra_deg = m.pole_ra_deg + m.pole_ra_rate_deg_cy * (t_tdb_s / kSecondsPerJulianCentury) +
                  m.pole_ra_rate_deg_cy * (dt_s / kSecondsPerJulianCentury);
  double dec_deg = m.pole_dec_deg +
                   m.pole_dec_rate_deg_cy * (t_tdb_s / kSecondsPerJulianCentury) +
                   m.pole_dec_rate_deg_cy * (dt_s / kSecondsPerJulianCentury);
  if (m.pole_ra_accel_deg_cy2 != 0.0)
    ra_deg += quadratic_deg(m.pole_ra_accel_deg_cy2, kSecondsPerJulianCentury, t_tdb_s, dt_s);
  if (m.pole_dec_accel_deg_cy2 != 0.0)
    dec_deg += quadratic_deg(m.pole_dec_accel_deg_cy2, kSecondsPerJulianCentury, t_tdb_s, dt_s);
  double w_deg =
      wrap_deg(m.pm_w0_deg + angle_deg(m.pm_rate_deg_day, kSecondsPerDay, t_tdb_s, dt_s));
  if (m.pm_accel_deg_day2 != 0.0)
    w_deg = wrap_deg(w_deg + quadratic_deg(m.pm_accel_deg_day2, kSecondsPerDay, t_tdb_s, dt_s));
  return {ra_deg * kDegToRad, dec_deg * kDegToRad, w_deg * kDegToRad};
}

}  // namespace

Eigen::Matrix3d R1(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << 1, 0, 0, 0, c, s, 0, -s, c;
  return r;
}

Eigen::Matrix3d R2(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << c, 0, -s, 0, 1, 0, s, 0, c;
  return r;
}

Eigen::Matrix3d R3(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d r;
  r << c, s, 0, -s, c, 0, 0, 0, 1;
  return r;
}

Eigen::Matrix3d Rx(double a) { return R1(a).transpose(); }
Eigen::Matrix3d Ry(double a) { return R2(a).transpose(); }

Eigen::Matrix3d rotation_from_wxyz(const Eigen::Vector4d& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  Eigen::Matrix3d r;
  r << 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),  //
      2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),   //
      2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y);
  return r;
}

Eigen::Vector4d wxyz_from_rotation(const Eigen::Matrix3d& R) {
  const Eigen::Quaterniond q(R);  // Shepperd's method: stable for every rotation
  Eigen::Vector4d out(q.w(), q.x(), q.y(), q.z());
  out.normalize();
  if (out[0] < 0.0) out = -out;
  return out;
}

Eigen::Matrix3d T_B_from_N(const BodyRotationModel& model, double t_tdb_s, double dt_s) {
  const EulerAngles a = iau_angles(model, t_tdb_s, dt_s);
  return R3(a.w_rad) * R1(kPi / 2 - a.dec_rad) * R3(kPi / 2 + a.ra_rad);
}

double prime_meridian_rad(const BodyRotationModel& model, double t_tdb_s, double dt_s) {
  // iau_angles' W alone (the pole angles' divisions are not needed).
  double w_deg =
      wrap_deg(model.pm_w0_deg + angle_deg(model.pm_rate_deg_day, kSecondsPerDay, t_tdb_s, dt_s));
  if (model.pm_accel_deg_day2 != 0.0) {
    w_deg =
        wrap_deg(w_deg + quadratic_deg(model.pm_accel_deg_day2, kSecondsPerDay, t_tdb_s, dt_s));
  }
  return w_deg * kDegToRad;
}

Eigen::Matrix3d T_E_from_N(const BodyRotationModel& model, double t_tdb_s, double dt_s) {
  const EulerAngles a = iau_angles(model, t_tdb_s, dt_s);
  return R1(kPi / 2 - a.dec_rad) * R3(kPi / 2 + a.ra_rad);
}

Eigen::Vector3d body_angular_velocity_N(const BodyRotationModel& model, double t_tdb_s,
                                        double dt_s) {
  // Frame rotations compose their rates along the axes they turn about: R3(phi) about N's z,
  // R1(theta) about the intermediate x, R3(W) about the pole (B's z), with phi = 90 + ra and
  // theta = 90 - dec.
  const EulerAngles a = iau_angles(model, t_tdb_s, dt_s);
  // The quadratic terms' rates, 2 accel u / unit at u = (t + dt) / unit.
  const double T = t_tdb_s / kSecondsPerJulianCentury + dt_s / kSecondsPerJulianCentury;
  const double d = t_tdb_s / kSecondsPerDay + dt_s / kSecondsPerDay;
  const double phi_dot = (model.pole_ra_rate_deg_cy + 2.0 * model.pole_ra_accel_deg_cy2 * T) *
                         kDegToRad / kSecondsPerJulianCentury;
  const double theta_dot = -(model.pole_dec_rate_deg_cy + 2.0 * model.pole_dec_accel_deg_cy2 * T) *
                           kDegToRad / kSecondsPerJulianCentury;
  const double w_dot =
      (model.pm_rate_deg_day + 2.0 * model.pm_accel_deg_day2 * d) * kDegToRad / kSecondsPerDay;
  const Eigen::Matrix3d r_phi = R3(kPi / 2 + a.ra_rad);
  const Eigen::Matrix3d r_theta_phi = R1(kPi / 2 - a.dec_rad) * r_phi;
  return phi_dot * Eigen::Vector3d::UnitZ() +
         theta_dot * (r_phi.transpose() * Eigen::Vector3d::UnitX()) +
         w_dot * (r_theta_phi.transpose() * Eigen::Vector3d::UnitZ());
}

Eigen::Matrix3d T_A_from_B(const Eigen::Vector3d& ypr_mdeg) {
  return R1(ypr_mdeg[2] * kMdegToRad) * R2(ypr_mdeg[1] * kMdegToRad) * R3(ypr_mdeg[0] * kMdegToRad);
}

Eigen::Vector3d scanning_los_L(double azimuth_rad, double elevation_rad) {
  const double ce = std::cos(elevation_rad);
  return {std::sin(elevation_rad), -std::sin(azimuth_rad) * ce, std::cos(azimuth_rad) * ce};
}

Eigen::Vector3d flash_los_L(double u_px, double v_px, double cx_px, double cy_px, double ifov_rad) {
  return Eigen::Vector3d(std::tan((u_px - cx_px) * ifov_rad), std::tan((v_px - cy_px) * ifov_rad),
                         1.0)
      .normalized();
}

Eigen::Vector3d apply_boresight(const Eigen::Vector3d& los_L, double dx_rad, double dy_rad) {
  return Rx(dx_rad) * (Ry(dy_rad) * los_L);
}

}  // namespace xcal::lidar
