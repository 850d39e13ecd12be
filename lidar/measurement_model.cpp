// The ray-traced surface-intercept model and the point-cloud projection model (SPEC section 3).
//
// Every vector here is expressed in N axes relative to one inertial point: the body's centre of
// mass at the emission epoch t_e ("body-relative at t_e"). The body's later positions are its
// displacements D_b(tau) = R_b(t_e + tau) - R_b(t_e) from EphemerisTable::displacement, and
// every epoch is the pair (t_e, tau). So no absolute SSB position (1.5e11 m) and no absolute
// epoch sum (6.2e8 s + 2e-6 s) ever enters a difference: the light times keep ~1e-22 s of
// resolution and the positions ~1e-13 m. See docs/models.md for the equations.
#include "lidar/measurement_model.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <cmath>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kC = kSpeedOfLight_m_s;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

void throw_if_invalid(const ModelOptions& options, const World& world) {
  std::vector<std::string> problems = options.validate();
  if (!(world.body.shape_scale > 0.0) || !std::isfinite(world.body.shape_scale)) {
    problems.push_back("world.body.shape_scale = " + std::to_string(world.body.shape_scale) +
                       ": must be > 0 and finite");
  }
  if (problems.empty()) return;
  std::string message = "measurement model:";
  for (const std::string& p : problems) message += " " + p + ";";
  throw std::invalid_argument(message);
}

// Every table the lidar position needs covers t_e + dt.
bool covers_all(const World& world, double t_e, double dt) {
  return world.body.ephemeris_ssb.covers(t_e, dt) &&
         world.spacecraft.ephemeris_body.covers(t_e, dt) &&
         world.spacecraft.attitude.covers(t_e, dt);
}

// L(t_e + dt) - R_b(t_e) (eq. 3): D_b(dt) + R_sc(t_e + dt) + T_N_from_S(t_e + dt) R_L.
// Precondition: covers_all(world, t_e, dt).
Eigen::Vector3d lidar_position(const World& world, const InstrumentGeometry& instrument, double t_e,
                               double dt) {
  const Eigen::Vector3d body = dt == 0.0 ? Eigen::Vector3d::Zero().eval()
                                         : world.body.ephemeris_ssb.displacement(t_e, 0.0, dt);
  return body + world.spacecraft.ephemeris_body.state(t_e, dt).position_m +
         world.spacecraft.attitude.R_N_from_S(t_e, dt) * instrument.lever_arm_S_m;
}

// SSB velocity of L: V_b + V_sc (the attitude-rate term at the lever arm, ~1e-4 m/s, neglected
// as SPEC section 3 allows).
Eigen::Vector3d lidar_velocity(const World& world, double t_e, double dt) {
  return world.body.ephemeris_ssb.state(t_e, dt).velocity_m_s +
         world.spacecraft.ephemeris_body.state(t_e, dt).velocity_m_s;
}

// The body's pose at t_e + tau: x_A = T_A_from_N (x - D_b) / sigma - T_A_from_B R_CF / sigma.
struct BodyPose {
  Eigen::Vector3d D_b;         // body displacement since t_e
  Eigen::Matrix3d T_A_from_N;  // T_A_from_B T_B_from_N(t_e, tau)
  Eigen::Vector3d cf_A;        // T_A_from_B R_CF / sigma
  double inv_scale;
};

BodyPose body_pose(const BodyGeometry& body, double t_e, double tau) {
  BodyPose pose;
  pose.D_b =
      tau == 0.0 ? Eigen::Vector3d::Zero().eval() : body.ephemeris_ssb.displacement(t_e, 0.0, tau);
  pose.T_A_from_N = body.T_A_from_B * T_B_from_N(body.rotation, t_e, tau);
  pose.inv_scale = 1.0 / body.shape_scale;
  pose.cf_A = pose.inv_scale * (body.T_A_from_B * body.cf_offset_B_m);
  return pose;
}

Eigen::Vector3d to_A(const BodyPose& pose, const Eigen::Vector3d& x) {
  return pose.inv_scale * (pose.T_A_from_N * (x - pose.D_b)) - pose.cf_A;
}

// What both models need at the emission epoch.
struct Emission {
  Eigen::Vector3d r_L;   // L(t_e), body-relative at t_e
  Eigen::Vector3d V_L;   // SSB velocity of L
  Eigen::Vector3d u0_N;  // fired direction, instrument rest frame, N axes (eq. 4 input)
  Eigen::Vector3d u;     // photon direction in the SSB frame (eq. 4)
  Eigen::Matrix3d R_N_from_L;
  Eigen::Vector3d los_corrected_L;
};

Emission emission(const World& world, const InstrumentGeometry& instrument, double t_e,
                  const Eigen::Vector3d& los_L, Aberration aberration) {
  Emission em;
  em.r_L = lidar_position(world, instrument, t_e, 0.0);
  em.V_L = lidar_velocity(world, t_e, 0.0);
  em.R_N_from_L = world.spacecraft.attitude.R_N_from_S(t_e, 0.0) * instrument.R_S_from_L;
  em.los_corrected_L = apply_boresight(los_L.normalized(), instrument.boresight_rad.x(),
                                       instrument.boresight_rad.y());
  em.u0_N = (em.R_N_from_L * em.los_corrected_L).normalized();
  em.u = aberrate(em.u0_N, em.V_L, aberration);
  return em;
}

// d drift / dt at t_e + dt.
double clock_rate(const ClockModel& clock, double t_e, double dt) {
  return 2.0 * clock.a * ((t_e - clock.t_ref_s) + dt) + clock.b;
}

RangeResult rejected(ShotStatus status, int casts = 0, int iterations = 0) {
  RangeResult r;
  r.status = status;
  r.casts = casts;
  r.iterations = iterations;
  return r;
}

ProjectionResult rejected_projection(ShotStatus status, int iterations = 0) {
  ProjectionResult r;
  r.status = status;
  r.iterations = iterations;
  return r;
}

// Partials of the range with respect to the boresight angles: first-order perturbation of the
// converged light-time solution on the plane of the hit facet, which moves with the body.
//   down leg, n . (x(tau_d) - p(tau_d)) = 0 with x = r_L + c tau u, p a material point:
//     dtau_d = -c tau_d (n . du) / (c n . u - n . p_dot)
//   up leg, c tau_u = |L(t_e + tau_d + tau_u) - S|, S = r_L + c tau_d u, w = unit(L_d - S):
//     dtau_u (c - w . V_Ld) = dtau_d (w . V_Ld - c w . u) - c tau_d w . du
//   range, rho = c/2 (tau_d + tau_u + delta_clock) + b:
//     drho = c/2 (1 + drift'(t_d)) (dtau_d + dtau_u)
// du = J_aberration R_N_from_L d(Rx(dx) Ry(dy) u_L), with dRx(a)/da v = e_x x (Rx(a) v).
void boresight_partials(const World& world, const InstrumentGeometry& instrument, double t_e,
                        const Eigen::Vector3d& los_L, const Emission& em,
                        const ModelOptions& options, const Eigen::Vector3d& S,
                        const Eigen::Vector3d& L_d, const BodyPose& pose_i,
                        const Eigen::Vector3d& normal_A, double tau_d, double tau_u,
                        RangeResult* r) {
  const double dx = instrument.boresight_rad.x();
  const double dy = instrument.boresight_rad.y();
  const Eigen::Vector3d l = los_L.normalized();
  const Eigen::Vector3d ry_l = Ry(dy) * l;
  const Eigen::Vector3d dlos_ddx = Eigen::Vector3d::UnitX().cross(Rx(dx) * ry_l);
  const Eigen::Vector3d dlos_ddy = Rx(dx) * Eigen::Vector3d::UnitY().cross(ry_l);
  const Eigen::Matrix3d J = aberrate_jacobian(em.u0_N, em.V_L, options.aberration) * em.R_N_from_L;

  // The facet normal in N axes (a uniform scale does not turn normals).
  const Eigen::Vector3d n = (pose_i.T_A_from_N.transpose() * normal_A).normalized();
  const Eigen::Vector3d omega_N = body_angular_velocity_N(world.body.rotation, t_e, tau_d);
  const Eigen::Vector3d V_b = world.body.ephemeris_ssb.state(t_e, tau_d).velocity_m_s;
  const Eigen::Vector3d p_dot = V_b + omega_N.cross(S - pose_i.D_b);
  const double T = tau_d + tau_u;
  const Eigen::Vector3d V_Ld = lidar_velocity(world, t_e, T);
  const Eigen::Vector3d w = (L_d - S).normalized();
  const double down_den = kC * n.dot(em.u) - n.dot(p_dot);
  const double up_den = kC - w.dot(V_Ld);
  const double range_factor = 0.5 * kC * (1.0 + clock_rate(instrument.clock, t_e, T));

  auto partial = [&](const Eigen::Vector3d& dlos) {
    const Eigen::Vector3d du = J * dlos;
    const double dtau_d = -kC * tau_d * n.dot(du) / down_den;
    const double dtau_u =
        (dtau_d * (w.dot(V_Ld) - kC * w.dot(em.u)) - kC * tau_d * w.dot(du)) / up_den;
    return range_factor * (dtau_d + dtau_u);
  };
  r->d_range_d_dx_m_per_rad = partial(dlos_ddx);
  r->d_range_d_dy_m_per_rad = partial(dlos_ddy);
}

}  // namespace

std::vector<std::string> ModelOptions::validate() const {
  std::vector<std::string> problems;
  if (aberration != Aberration::kNone && aberration != Aberration::kNewtonian &&
      aberration != Aberration::kRelativistic) {
    problems.push_back("aberration = " + std::to_string(static_cast<int>(aberration)) +
                       ": must be kNone, kNewtonian or kRelativistic");
  }
  if (!(tolerance_s > 0.0) || !std::isfinite(tolerance_s)) {
    problems.push_back("tolerance_s = " + std::to_string(tolerance_s) + ": must be > 0 and finite");
  }
  if (max_iterations < 1 || max_iterations > 1000) {
    problems.push_back("max_iterations = " + std::to_string(max_iterations) +
                       ": must be in [1, 1000]");
  }
  return problems;
}

RangeResult compute_range(const World& world, const InstrumentGeometry& instrument,
                          const SurfaceIntersector& surface, double t_emit_tdb_s,
                          const Eigen::Vector3d& los_L, const ModelOptions& options) {
  throw_if_invalid(options, world);
  const double t_e = t_emit_tdb_s;
  if (!std::isfinite(t_e) || !los_L.allFinite() || !(los_L.squaredNorm() > 0.0)) {
    return rejected(ShotStatus::kBadValue);
  }
  if (!covers_all(world, t_e, 0.0)) return rejected(ShotStatus::kOutsideEphemeris);
  const Emission em = emission(world, instrument, t_e, los_L, options.aberration);
  const double sigma = world.body.shape_scale;

  // Down leg (eqs. 5-7): tau_d is the fixed point of tau -> sigma s_A(tau) / c, where s_A is the
  // distance along the photon line to the surface with the body posed at t_e + tau. The map
  // contracts by about |v_rel . n| / (c |u . n|) ~ 1e-4, so three steps reach 1e-12 s from
  // tau = 0. After the first cast the same facet's plane is used; a new cast only when the ray
  // leaves it.
  int casts = 0;
  int iterations = 0;
  double tau = 0.0;
  double tau_d = kNaN;
  SurfaceHit hit;
  bool have_hit = false;
  BodyPose pose;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    if (!world.body.ephemeris_ssb.covers(t_e, tau)) {
      return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);
    }
    pose = body_pose(world.body, t_e, tau);
    const Eigen::Vector3d origin_A = to_A(pose, em.r_L);
    const Eigen::Vector3d direction_A = pose.T_A_from_N * em.u;
    SurfaceHit next;
    bool ok =
        have_hit && surface.intersect_facet(origin_A, direction_A, hit.mesh, hit.facet, &next);
    if (!ok) {
      ++casts;
      if (!surface.intersect(origin_A, direction_A, &next)) {
        return rejected(ShotStatus::kOffDtm, casts, iterations);
      }
    }
    hit = next;
    have_hit = true;
    const double tau_next = sigma * hit.distance_m / kC;
    if (std::abs(tau_next - tau) < options.tolerance_s) {
      tau_d = tau_next;
      break;
    }
    tau = tau_next;
  }
  if (!std::isfinite(tau_d)) return rejected(ShotStatus::kNotConverged, casts, iterations);

  // The intercept S(t_i) on the photon line (eq. 8), body-relative at t_e.
  const Eigen::Vector3d S = em.r_L + (kC * tau_d) * em.u;

  // Up leg (eq. 9): c tau_u = |L(t_e + tau_d + tau_u) - S|, contracting by |V_L| / c ~ 1e-4.
  double tau_u = tau_d;
  double tau_up = kNaN;
  Eigen::Vector3d L_d;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    const double T = tau_d + tau_u;
    if (!covers_all(world, t_e, T)) {
      return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);
    }
    L_d = lidar_position(world, instrument, t_e, T);
    const double tau_next = (L_d - S).norm() / kC;
    if (std::abs(tau_next - tau_u) < options.tolerance_s) {
      tau_up = tau_next;
      break;
    }
    tau_u = tau_next;
  }
  if (!std::isfinite(tau_up)) return rejected(ShotStatus::kNotConverged, casts, iterations);
  if (!covers_all(world, t_e, tau_d + tau_up)) {
    return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);
  }

  // Eqs. 10-11 (SPEC section 2): rho = c/2 (tau_d + tau_u + delta_clock) + b_L.
  RangeResult r;
  r.status = ShotStatus::kValid;
  r.tau_down_s = tau_d;
  r.tau_up_s = tau_up;
  const double rtlt = tau_d + tau_up;
  r.range_m = 0.5 * kC * (rtlt + instrument.clock.delta_s(t_e, rtlt)) + instrument.range_bias_m;
  r.point_A = hit.point_A;
  r.normal_A = hit.normal_A;
  r.mesh = hit.mesh;
  r.facet = hit.facet;
  r.casts = casts;
  r.iterations = iterations;
  r.d_range_d_bias = 1.0;
  boresight_partials(world, instrument, t_e, los_L, em, options, S, L_d, pose, hit.normal_A, tau_d,
                     tau_up, &r);
  return r;
}

ProjectionResult project_range(const World& world, const InstrumentGeometry& instrument,
                               double t_emit_tdb_s, const Eigen::Vector3d& los_L, double range_m,
                               const ModelOptions& options) {
  throw_if_invalid(options, world);
  const double t_e = t_emit_tdb_s;
  if (!std::isfinite(t_e) || !los_L.allFinite() || !(los_L.squaredNorm() > 0.0) ||
      !std::isfinite(range_m) || !(range_m - instrument.range_bias_m > 0.0)) {
    return rejected_projection(ShotStatus::kBadValue);
  }
  if (!covers_all(world, t_e, 0.0)) return rejected_projection(ShotStatus::kOutsideEphemeris);
  const Emission em = emission(world, instrument, t_e, los_L, options.aberration);

  // RTLT = 2 (rho - b_L) / c - delta_clock(t_e, RTLT): delta_clock depends on t_d, so iterate
  // (it contracts by |drift'| ~ 1e-7; one step when the clock has no drift).
  const double rtlt_clock = 2.0 * (range_m - instrument.range_bias_m) / kC;
  double rtlt = rtlt_clock;
  double rtlt_converged = kNaN;
  int iterations = 0;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    if (!covers_all(world, t_e, rtlt)) {
      return rejected_projection(ShotStatus::kOutsideEphemeris, iterations);
    }
    const double next = rtlt_clock - instrument.clock.delta_s(t_e, rtlt);
    if (std::abs(next - rtlt) < options.tolerance_s) {
      rtlt_converged = next;
      break;
    }
    rtlt = next;
  }
  if (!std::isfinite(rtlt_converged)) {
    return rejected_projection(ShotStatus::kNotConverged, iterations);
  }
  rtlt = rtlt_converged;
  if (!covers_all(world, t_e, rtlt)) {
    return rejected_projection(ShotStatus::kOutsideEphemeris, iterations);
  }

  // tau_d + |L_d - S| / c = RTLT with S = r_L + c tau_d u and L_d = L(t_e + RTLT) fixed by the
  // RTLT: with A = L_d - r_L, squaring |A - c tau_d u| = c (RTLT - tau_d) leaves a linear
  // equation, tau_d = (c RTLT - |A|)(c RTLT + |A|) / (2 c (c RTLT - A . u)) (exact, factored so
  // that nothing cancels).
  const Eigen::Vector3d A = lidar_position(world, instrument, t_e, rtlt) - em.r_L;
  const double ct = kC * rtlt;
  const double a_norm = A.norm();
  const double denominator = 2.0 * kC * (ct - A.dot(em.u));
  const double tau_d = (ct - a_norm) * (ct + a_norm) / denominator;
  if (!(denominator > 0.0) || !(tau_d > 0.0) || !(tau_d < rtlt)) {
    // The lidar moved farther than the light did: the range cannot be explained.
    return rejected_projection(ShotStatus::kBadValue, iterations);
  }

  ProjectionResult r;
  r.status = ShotStatus::kValid;
  r.tau_down_s = tau_d;
  r.iterations = iterations;
  const BodyPose pose = body_pose(world.body, t_e, tau_d);
  r.point_A = to_A(pose, em.r_L + (kC * tau_d) * em.u);
  return r;
}

std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface,
                                        const std::vector<double>& t_emit_tdb_s,
                                        const std::vector<Eigen::Vector3d>& los_L,
                                        const ModelOptions& options) {
  if (t_emit_tdb_s.size() != los_L.size()) {
    throw std::invalid_argument("compute_ranges: " + std::to_string(t_emit_tdb_s.size()) +
                                " epochs but " + std::to_string(los_L.size()) + " lines of sight");
  }
  throw_if_invalid(options, world);
  std::vector<RangeResult> out(t_emit_tdb_s.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, out.size(), 256),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        out[i] = compute_range(world, instrument, surface, t_emit_tdb_s[i],
                                               los_L[i], options);
                      }
                    });
  return out;
}

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const std::vector<double>& t_emit_tdb_s,
                                             const std::vector<Eigen::Vector3d>& los_L,
                                             const std::vector<double>& range_m,
                                             const ModelOptions& options) {
  if (t_emit_tdb_s.size() != los_L.size() || t_emit_tdb_s.size() != range_m.size()) {
    throw std::invalid_argument("project_ranges: " + std::to_string(t_emit_tdb_s.size()) +
                                " epochs, " + std::to_string(los_L.size()) +
                                " lines of sight and " + std::to_string(range_m.size()) +
                                " ranges: must be equal");
  }
  throw_if_invalid(options, world);
  std::vector<ProjectionResult> out(t_emit_tdb_s.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, out.size(), 256),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        out[i] = project_range(world, instrument, t_emit_tdb_s[i], los_L[i],
                                               range_m[i], options);
                      }
                    });
  return out;
}

namespace {
void check_table(const ShotTable& shots, const char* who) {
  const std::size_t n = shots.size();
  if (shots.los_L.size() != n || shots.range_m.size() != n || shots.status.size() != n) {
    throw std::invalid_argument(
        std::string(who) + ": shot table columns of different lengths (t_emit_tdb_s " +
        std::to_string(n) + ", los_L " + std::to_string(shots.los_L.size()) + ", range_m " +
        std::to_string(shots.range_m.size()) + ", status " + std::to_string(shots.status.size()) +
        ")");
  }
}
}  // namespace

std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface, const ShotTable& shots,
                                        const ModelOptions& options) {
  check_table(shots, "compute_ranges");
  throw_if_invalid(options, world);
  std::vector<RangeResult> out(shots.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, out.size(), 256),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        out[i] = shots.status[i] == ShotStatus::kValid
                                     ? compute_range(world, instrument, surface,
                                                     shots.t_emit_tdb_s[i], shots.los_L[i], options)
                                     : rejected(shots.status[i]);
                      }
                    });
  return out;
}

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const ShotTable& shots, const ModelOptions& options) {
  check_table(shots, "project_ranges");
  throw_if_invalid(options, world);
  std::vector<ProjectionResult> out(shots.size());
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, out.size(), 256),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        out[i] = shots.status[i] == ShotStatus::kValid
                                     ? project_range(world, instrument, shots.t_emit_tdb_s[i],
                                                     shots.los_L[i], shots.range_m[i], options)
                                     : rejected_projection(shots.status[i]);
                      }
                    });
  return out;
}

}  // namespace xcal::lidar
