// Frames and rotations with the spec's conventions (docs/conventions.md): passive R1/R2/R3 as in
// SPICE, active Rx/Ry, [w, x, y, z] Hamilton quaternions, the IAU body rotation model, the 3-2-1
// shape-frame offset and the LIDAR lines of sight.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace xcal::lidar {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegToRad = kPi / 180.0;
constexpr double kMdegToRad = kPi / 180.0e3;

/// Frame (passive) rotations as in SPICE: R3(a) = [[c, s, 0], [-s, c, 0], [0, 0, 1]].
Eigen::Matrix3d R1(double a_rad);
Eigen::Matrix3d R2(double a_rad);
Eigen::Matrix3d R3(double a_rad);

/// Active rotations turning a vector by +a about +X, +Y (right-hand rule).
Eigen::Matrix3d Rx(double a_rad);
Eigen::Matrix3d Ry(double a_rad);

/// Unit quaternion [w, x, y, z] -> the active rotation matrix R(q) (v_Y = R(q) v_X for
/// q_X_to_Y). Precondition: |q| = 1 within 1e-6 (checked by the readers, not here).
Eigen::Matrix3d rotation_from_wxyz(const Eigen::Vector4d& q_wxyz);
/// Inverse of rotation_from_wxyz with w >= 0.
Eigen::Vector4d wxyz_from_rotation(const Eigen::Matrix3d& R);

/// The IAU rotation model of a body (degrees, days, Julian centuries as in the campaign file).
struct BodyRotationModel {
  double pole_ra_deg = 0.0;
  double pole_dec_deg = 90.0;
  double pm_w0_deg = 0.0;
  double pm_rate_deg_day = 0.0;
  double pole_ra_rate_deg_cy = 0.0;
  double pole_dec_rate_deg_cy = 0.0;
  /// Quadratic terms, as a PCK's third coefficients (deg per century^2, deg per day^2: e.g. a
  /// YORP spin-up). Not campaign-file keys: set from a SPICE PCK (docs/spice.md).
  double pole_ra_accel_deg_cy2 = 0.0;
  double pole_dec_accel_deg_cy2 = 0.0;
  double pm_accel_deg_day2 = 0.0;
  /// True when the pole angles are constant and W is linear in time.
  bool uniform_spin() const {
    return pole_ra_rate_deg_cy == 0.0 && pole_dec_rate_deg_cy == 0.0 &&
           pole_ra_accel_deg_cy2 == 0.0 && pole_dec_accel_deg_cy2 == 0.0 &&
           pm_accel_deg_day2 == 0.0;
  }
};

/// T_N^B(t) = R3(W) R1(90 deg - dec) R3(90 deg + ra) at the epoch t_tdb_s + dt_s. The two parts
/// are kept apart (never summed into one double) so that dt_s (a light time) keeps full
/// precision; W is reduced modulo 360 deg before the trigonometry.
Eigen::Matrix3d T_B_from_N(const BodyRotationModel& model, double t_tdb_s, double dt_s = 0.0);

/// The two factors of T_B_from_N = R3(W) T_E_from_N, for callers that evaluate many epochs:
/// W (rad, in [0, 2 pi]), the prime meridian angle, reduced as T_B_from_N reduces it, and
/// T_E_from_N = R1(90 deg - dec) R3(90 deg + ra), N to the body's equator frame E (+X at the
/// ascending node of the body's equator on the N equator, +Z the pole). With constant pole
/// angles T_E_from_N does not move, and each epoch needs only W's sine and cosine.
double prime_meridian_rad(const BodyRotationModel& model, double t_tdb_s, double dt_s = 0.0);
Eigen::Matrix3d T_E_from_N(const BodyRotationModel& model, double t_tdb_s, double dt_s = 0.0);

/// The body's angular velocity (rad/s), N frame, at t_tdb_s + dt_s.
Eigen::Vector3d body_angular_velocity_N(const BodyRotationModel& model, double t_tdb_s,
                                        double dt_s = 0.0);

/// T_B^A = R1(roll) R2(pitch) R3(yaw) from [yaw, pitch, roll] in mdeg (3-2-1).
Eigen::Matrix3d T_A_from_B(const Eigen::Vector3d& ypr_mdeg);

/// Scanning LIDAR line of sight u_L = Rx(az) Ry(el) z = (sin el, -sin az cos el, cos az cos el).
Eigen::Vector3d scanning_los_L(double azimuth_rad, double elevation_rad);

/// Flash pixel line of sight: u = u0 + col, v = v0 + row;
/// u_L = normalize(tan((u - cx) i), tan((v - cy) i), 1).
Eigen::Vector3d flash_los_L(double u_px, double v_px, double cx_px, double cy_px, double ifov_rad);

/// Boresight correction Rx(dx) Ry(dy) applied to a line of sight (dx, dy in rad).
Eigen::Vector3d apply_boresight(const Eigen::Vector3d& los_L, double dx_rad, double dy_rad);

}  // namespace xcal::lidar
