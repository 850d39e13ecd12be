// The ray-traced surface-intercept model and the point-cloud projection model (SPEC section 3).
//
// Every vector here is expressed in N axes relative to one inertial point: the body's centre of
// mass at the emission epoch t_e ("body-relative at t_e"). The body's later positions are its
// displacements D_b(tau) = R_b(t_e + tau) - R_b(t_e), taken from the Hermite polynomial's
// increments, and every epoch is the pair (t_e, tau). So no absolute SSB position (1.5e11 m) and
// no absolute epoch sum (6.2e8 s + 2e-6 s) ever enters a difference: the light times keep
// ~1e-22 s of resolution and the positions ~1e-13 m. See docs/models.md for the equations.
#include "lidar/measurement_model.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kC = kSpeedOfLight_m_s;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Batches run in fixed chunks of consecutive shots (boundaries by index, so independent of the
// thread count); inside a chunk each shot starts its down leg from the previous shot's tau_d.
constexpr std::size_t kChunk = 64;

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

// An ephemeris near t_e: the cubic Hermite polynomial of the interval holding t_e (the same
// basis as EphemerisTable), so that a light-time iteration evaluates a polynomial instead of
// searching the table each time. Offsets are kept apart from t_e: p(s_e + tau) - p(s_e) is
// formed from the increments. An offset that leaves the interval (a knot within microseconds of
// t_e) is handed to the table itself.
class Track {
 public:
  Track(const EphemerisTable& table, double t_e) : table_(&table), t_e_(t_e) {
    const auto& samples = table.samples();
    const auto it =
        std::upper_bound(samples.begin(), samples.end(), t_e,
                         [](double value, const StateSample& x) { return value < x.t_tdb_s; });
    std::size_t k = it == samples.begin() ? 0 : static_cast<std::size_t>(it - samples.begin()) - 1;
    k = std::min(k, samples.size() - 2);
    const StateSample& a = samples[k];
    const StateSample& b = samples[k + 1];
    h_ = b.t_tdb_s - a.t_tdb_s;
    s_e_ = t_e - a.t_tdb_s;
    const Eigen::Vector3d dp = b.position_m - a.position_m;
    c1_ = a.velocity_m_s;
    c2_ = (3.0 * dp / h_ - 2.0 * a.velocity_m_s - b.velocity_m_s) / h_;
    c3_ = (-2.0 * dp / h_ + a.velocity_m_s + b.velocity_m_s) / (h_ * h_);
    p_k_ = &a.position_m;
  }
  bool covers(double tau) const { return table_->covers(t_e_, tau); }
  /// P(t_e) for a body-relative table (never used for the SSB table).
  Eigen::Vector3d position_at_emission() const {
    return *p_k_ + s_e_ * (c1_ + s_e_ * (c2_ + s_e_ * c3_));
  }
  /// P(t_e + tau) - P(t_e). Precondition: covers(tau).
  Eigen::Vector3d displacement(double tau) const {
    if (!inside(tau)) return table_->displacement(t_e_, 0.0, tau);
    return tau * (c1_ + c2_ * (2.0 * s_e_ + tau) +
                  c3_ * (3.0 * s_e_ * s_e_ + 3.0 * s_e_ * tau + tau * tau));
  }
  /// dP/dt at t_e + tau. Precondition: covers(tau).
  Eigen::Vector3d velocity(double tau) const {
    if (!inside(tau)) return table_->state(t_e_, tau).velocity_m_s;
    const double s = s_e_ + tau;
    return c1_ + s * (2.0 * c2_ + s * 3.0 * c3_);
  }

 private:
  bool inside(double tau) const { return s_e_ + tau >= 0.0 && s_e_ + tau <= h_; }
  const EphemerisTable* table_;
  double t_e_, s_e_, h_;
  Eigen::Vector3d c1_, c2_, c3_;
  const Eigen::Vector3d* p_k_;
};

// The body's rotation over the light time. With constant pole angles T_B_from_N(t_e + tau) =
// R3(Wdot tau) T_B_from_N(t_e) exactly (W's increment is taken apart from t_e, as the frames
// code does); with pole rates the full model is evaluated at (t_e, tau).
class Spin {
 public:
  Spin(const BodyRotationModel& model, double t_e)
      : model_(&model), t_e_(t_e), T_B_from_N_e_(T_B_from_N(model, t_e, 0.0)) {
    constant_pole_ = model.pole_ra_rate_deg_cy == 0.0 && model.pole_dec_rate_deg_cy == 0.0;
    w_dot_rad_s_ = model.pm_rate_deg_day * kDegToRad / kSecondsPerDay;
  }
  Eigen::Matrix3d T_B_from_N_at(double tau) const {
    if (!constant_pole_) return T_B_from_N(*model_, t_e_, tau);
    if (tau == 0.0 || w_dot_rad_s_ == 0.0) return T_B_from_N_e_;
    const double a = w_dot_rad_s_ * tau;
    if (std::abs(a) > 1e-4) return R3(a) * T_B_from_N_e_;
    // Over a light time the turn is ~1e-9 rad: the series to a^4 is exact to double rounding
    // (next terms a^5 / 120, a^6 / 720 < 1e-22) and needs no trigonometry.
    const double a2 = a * a;
    const double c = 1.0 - 0.5 * a2 * (1.0 - a2 / 12.0);
    const double s = a * (1.0 - a2 / 6.0);
    Eigen::Matrix3d out;
    out.row(0) = c * T_B_from_N_e_.row(0) + s * T_B_from_N_e_.row(1);
    out.row(1) = -s * T_B_from_N_e_.row(0) + c * T_B_from_N_e_.row(1);
    out.row(2) = T_B_from_N_e_.row(2);
    return out;
  }
  Eigen::Vector3d omega_N(double tau) const {
    // Constant pole: the spin is Wdot about the pole, B's +Z, i.e. row 2 of T_B_from_N.
    if (!constant_pole_) return body_angular_velocity_N(*model_, t_e_, tau);
    return w_dot_rad_s_ * T_B_from_N_e_.row(2).transpose();
  }

 private:
  const BodyRotationModel* model_;
  double t_e_;
  Eigen::Matrix3d T_B_from_N_e_;
  bool constant_pole_;
  double w_dot_rad_s_;
};

// The body's pose at t_e + tau: x_A = T_A_from_N (x - D_b) / sigma - T_A_from_B R_CF / sigma.
struct BodyPose {
  Eigen::Vector3d D_b;         // body displacement since t_e
  Eigen::Matrix3d T_A_from_N;  // T_A_from_B T_B_from_N(t_e, tau)
};

// Everything one shot needs, evaluated once at t_e (eqs. 3-4).
struct Shot {
  Shot(const World& world, const InstrumentGeometry& instrument, double t_e_in,
       const Eigen::Vector3d& los_L, Aberration aberration)
      : world(&world),
        instrument(&instrument),
        t_e(t_e_in),
        body(world.body.ephemeris_ssb, t_e_in),
        sc(world.spacecraft.ephemeris_body, t_e_in),
        spin(world.body.rotation, t_e_in) {
    inv_scale = 1.0 / world.body.shape_scale;
    cf_A = inv_scale * (world.body.T_A_from_B * world.body.cf_offset_B_m);
    const Eigen::Matrix3d R_N_from_S = world.spacecraft.attitude.R_N_from_S(t_e, 0.0);
    R_N_from_L = R_N_from_S * instrument.R_S_from_L;
    // L(t_e) - R_b(t_e) and V_L = V_b + V_sc (the attitude-rate term at the lever arm, ~1e-4
    // m/s, neglected as SPEC section 3 allows).
    r_L = sc.position_at_emission() + R_N_from_S * instrument.lever_arm_S_m;
    V_L = body.velocity(0.0) + sc.velocity(0.0);
    los_unit_L = los_L.normalized();
    Rx_dx = Rx(instrument.boresight_rad.x());
    Ry_los = Ry(instrument.boresight_rad.y()) * los_unit_L;
    u0_N = (R_N_from_L * (Rx_dx * Ry_los)).normalized();
    u = aberrate(u0_N, V_L, aberration);
  }

  BodyPose pose(double tau) const {
    BodyPose p;
    p.D_b = tau == 0.0 ? Eigen::Vector3d::Zero().eval() : body.displacement(tau);
    p.T_A_from_N = world->body.T_A_from_B * spin.T_B_from_N_at(tau);
    return p;
  }
  Eigen::Vector3d to_A(const BodyPose& p, const Eigen::Vector3d& x) const {
    return inv_scale * (p.T_A_from_N * (x - p.D_b)) - cf_A;
  }
  // Every table the lidar position needs covers t_e + dt.
  bool covers_all(double dt) const {
    return body.covers(dt) && sc.covers(dt) && world->spacecraft.attitude.covers(t_e, dt);
  }
  // L(t_e + dt) - R_b(t_e) (eq. 3) with the attitude R_N_from_S_d evaluated by the caller.
  Eigen::Vector3d lidar_position(double dt, const Eigen::Matrix3d& R_N_from_S_d) const {
    return body.displacement(dt) + sc.position_at_emission() + sc.displacement(dt) +
           R_N_from_S_d * instrument->lever_arm_S_m;
  }
  Eigen::Vector3d lidar_velocity(double dt) const { return body.velocity(dt) + sc.velocity(dt); }

  const World* world;
  const InstrumentGeometry* instrument;
  double t_e;
  Track body, sc;
  Spin spin;
  double inv_scale;
  Eigen::Vector3d cf_A;
  Eigen::Matrix3d R_N_from_L;
  Eigen::Vector3d r_L, V_L;
  Eigen::Vector3d los_unit_L;
  Eigen::Matrix3d Rx_dx;
  Eigen::Vector3d Ry_los;  // Ry(dy) u_L
  Eigen::Vector3d u0_N;    // fired direction, instrument rest frame, N axes (eq. 4 input)
  Eigen::Vector3d u;       // photon direction in the SSB frame (eq. 4)
};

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

bool bad_shot(double t_e, const Eigen::Vector3d& los_L) {
  return !std::isfinite(t_e) || !los_L.allFinite() || !(los_L.squaredNorm() > 0.0);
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
void boresight_partials(const Shot& shot, const ModelOptions& options, const Eigen::Vector3d& S,
                        const Eigen::Vector3d& L_d, const BodyPose& pose_i,
                        const Eigen::Vector3d& normal_A, double tau_d, double tau_u,
                        RangeResult* r) {
  const Eigen::Vector3d dlos_ddx = Eigen::Vector3d::UnitX().cross(shot.Rx_dx * shot.Ry_los);
  const Eigen::Vector3d dlos_ddy = shot.Rx_dx * Eigen::Vector3d::UnitY().cross(shot.Ry_los);
  const Eigen::Matrix3d J =
      aberrate_jacobian(shot.u0_N, shot.V_L, options.aberration) * shot.R_N_from_L;

  // The facet normal in N axes (a uniform scale does not turn normals).
  const Eigen::Vector3d n = (pose_i.T_A_from_N.transpose() * normal_A).normalized();
  const Eigen::Vector3d p_dot =
      shot.body.velocity(tau_d) + shot.spin.omega_N(tau_d).cross(S - pose_i.D_b);
  const double T = tau_d + tau_u;
  const Eigen::Vector3d V_Ld = shot.lidar_velocity(T);
  const Eigen::Vector3d w = (L_d - S).normalized();
  const double down_den = kC * n.dot(shot.u) - n.dot(p_dot);
  const double up_den = kC - w.dot(V_Ld);
  const double range_factor = 0.5 * kC * (1.0 + clock_rate(shot.instrument->clock, shot.t_e, T));

  auto partial = [&](const Eigen::Vector3d& dlos) {
    const Eigen::Vector3d du = J * dlos;
    const double dtau_d = -kC * tau_d * n.dot(du) / down_den;
    const double dtau_u =
        (dtau_d * (w.dot(V_Ld) - kC * w.dot(shot.u)) - kC * tau_d * w.dot(du)) / up_den;
    return range_factor * (dtau_d + dtau_u);
  };
  r->d_range_d_dx_m_per_rad = partial(dlos_ddx);
  r->d_range_d_dy_m_per_rad = partial(dlos_ddy);
}

// The ray-traced model with a first guess for tau_d (NaN: none). Any guess converges to the
// same fixed point; a good one (the previous shot of a scan) saves an iteration and, because the
// ray then barely moves, most re-casts.
RangeResult compute_range_from(const World& world, const InstrumentGeometry& instrument,
                               const SurfaceIntersector& surface, double t_e,
                               const Eigen::Vector3d& los_L, const ModelOptions& options,
                               double tau_guess_s) {
  if (bad_shot(t_e, los_L)) return rejected(ShotStatus::kBadValue);
  if (!world.body.ephemeris_ssb.covers(t_e) || !world.spacecraft.ephemeris_body.covers(t_e) ||
      !world.spacecraft.attitude.covers(t_e)) {
    return rejected(ShotStatus::kOutsideEphemeris);
  }
  const Shot shot(world, instrument, t_e, los_L, options.aberration);
  const double sigma = world.body.shape_scale;

  // Down leg (eqs. 5-7): tau_d is the fixed point of tau -> sigma s_A(tau) / c, where s_A is the
  // distance along the photon line to the surface with the body posed at t_e + tau. The map
  // contracts by about |v_rel . n| / (c |u . n|) ~ 1e-4. Without a guess the first pose is at
  // the photon's closest approach to the centre of mass (a few hundred metres off, so the ray
  // moves by ~2 cm when it converges, instead of the ~6.5 cm the body travels in tau_d). After
  // the first cast the same facet's plane is used; a new cast only when the ray leaves it.
  double tau = tau_guess_s;
  if (!(tau >= 0.0)) tau = std::max(0.0, -shot.r_L.dot(shot.u)) / kC;
  int casts = 0;
  int iterations = 0;
  double tau_d = kNaN;
  SurfaceHit hit;
  bool have_hit = false;
  BodyPose pose;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    if (!shot.body.covers(tau)) return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);
    pose = shot.pose(tau);
    const Eigen::Vector3d origin_A = shot.to_A(pose, shot.r_L);
    const Eigen::Vector3d direction_A = pose.T_A_from_N * shot.u;
    SurfaceHit next;
    const bool on_facet =
        have_hit && surface.intersect_facet(origin_A, direction_A, hit.mesh, hit.facet, &next);
    if (!on_facet) {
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
  const Eigen::Vector3d S = shot.r_L + (kC * tau_d) * shot.u;

  // Up leg (eq. 9): c tau_u = |L(t_e + tau_d + tau_u) - S|, contracting by |V_L| / c ~ 1e-4.
  // The attitude (only the lever arm's turn depends on it) is evaluated at the first estimate
  // of t_d; the iterations move t_d by < 1e-9 s, which turns a 2 m lever arm by < 1e-11 m.
  double tau_u = tau_d;
  double tau_up = kNaN;
  Eigen::Vector3d L_d;
  Eigen::Matrix3d R_N_from_S_d;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    const double T = tau_d + tau_u;
    if (!shot.covers_all(T)) return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);
    if (k == 0) R_N_from_S_d = world.spacecraft.attitude.R_N_from_S(t_e, T);
    L_d = shot.lidar_position(T, R_N_from_S_d);
    const double tau_next = (L_d - S).norm() / kC;
    if (std::abs(tau_next - tau_u) < options.tolerance_s) {
      tau_up = tau_next;
      break;
    }
    tau_u = tau_next;
  }
  if (!std::isfinite(tau_up)) return rejected(ShotStatus::kNotConverged, casts, iterations);
  const double rtlt = tau_d + tau_up;
  if (!shot.covers_all(rtlt)) return rejected(ShotStatus::kOutsideEphemeris, casts, iterations);

  // Eqs. 10-11 (SPEC section 2): rho = c/2 (tau_d + tau_u + delta_clock) + b_L.
  RangeResult r;
  r.status = ShotStatus::kValid;
  r.tau_down_s = tau_d;
  r.tau_up_s = tau_up;
  r.range_m = 0.5 * kC * (rtlt + instrument.clock.delta_s(t_e, rtlt)) + instrument.range_bias_m;
  r.point_A = hit.point_A;
  r.normal_A = hit.normal_A;
  r.mesh = hit.mesh;
  r.facet = hit.facet;
  r.casts = casts;
  r.iterations = iterations;
  r.d_range_d_bias = 1.0;
  boresight_partials(shot, options, S, L_d, pose, hit.normal_A, tau_d, tau_up, &r);
  return r;
}

// Runs f(i, &previous_tau_d) over [0, n) in fixed chunks of kChunk consecutive indices: chunk
// boundaries depend on the index only, so results are the same for every thread count.
template <typename F>
void for_each_chunk(std::size_t n, F&& f) {
  const std::size_t chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, chunks, 1),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t c = range.begin(); c != range.end(); ++c) {
                        double previous_tau_d = kNaN;
                        const std::size_t end = std::min(n, (c + 1) * kChunk);
                        for (std::size_t i = c * kChunk; i < end; ++i) f(i, &previous_tau_d);
                      }
                    });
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
  return compute_range_from(world, instrument, surface, t_emit_tdb_s, los_L, options, kNaN);
}

ProjectionResult project_range(const World& world, const InstrumentGeometry& instrument,
                               double t_emit_tdb_s, const Eigen::Vector3d& los_L, double range_m,
                               const ModelOptions& options) {
  throw_if_invalid(options, world);
  const double t_e = t_emit_tdb_s;
  if (bad_shot(t_e, los_L) || !std::isfinite(range_m) ||
      !(range_m - instrument.range_bias_m > 0.0)) {
    return rejected_projection(ShotStatus::kBadValue);
  }
  if (!world.body.ephemeris_ssb.covers(t_e) || !world.spacecraft.ephemeris_body.covers(t_e) ||
      !world.spacecraft.attitude.covers(t_e)) {
    return rejected_projection(ShotStatus::kOutsideEphemeris);
  }
  const Shot shot(world, instrument, t_e, los_L, options.aberration);

  // RTLT = 2 (rho - b_L) / c - delta_clock(t_e, RTLT): delta_clock depends on t_d, so iterate
  // (it contracts by |drift'| ~ 1e-7; one step when the clock has no drift).
  const double rtlt_clock = 2.0 * (range_m - instrument.range_bias_m) / kC;
  double rtlt = rtlt_clock;
  double rtlt_converged = kNaN;
  int iterations = 0;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++iterations;
    if (!shot.covers_all(rtlt)) {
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
  if (!shot.covers_all(rtlt)) {
    return rejected_projection(ShotStatus::kOutsideEphemeris, iterations);
  }

  // tau_d + |L_d - S| / c = RTLT with S = r_L + c tau_d u and L_d = L(t_e + RTLT) fixed by the
  // RTLT: with A = L_d - r_L, squaring |A - c tau_d u| = c (RTLT - tau_d) leaves a linear
  // equation, tau_d = (c RTLT - |A|)(c RTLT + |A|) / (2 c (c RTLT - A . u)) (exact, factored so
  // that nothing cancels).
  const Eigen::Vector3d A =
      shot.lidar_position(rtlt, world.spacecraft.attitude.R_N_from_S(t_e, rtlt)) - shot.r_L;
  const double ct = kC * rtlt;
  const double a_norm = A.norm();
  const double denominator = 2.0 * kC * (ct - A.dot(shot.u));
  const double tau_d = (ct - a_norm) * (ct + a_norm) / denominator;
  if (!(denominator > 0.0) || !(tau_d > 0.0) || !(tau_d < rtlt)) {
    // The lidar moved farther than the light did: the range cannot be explained.
    return rejected_projection(ShotStatus::kBadValue, iterations);
  }

  ProjectionResult r;
  r.status = ShotStatus::kValid;
  r.tau_down_s = tau_d;
  r.iterations = iterations;
  r.point_A = shot.to_A(shot.pose(tau_d), shot.r_L + (kC * tau_d) * shot.u);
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
  for_each_chunk(out.size(), [&](std::size_t i, double* previous_tau_d) {
    out[i] = compute_range_from(world, instrument, surface, t_emit_tdb_s[i], los_L[i], options,
                                *previous_tau_d);
    if (out[i].status == ShotStatus::kValid) *previous_tau_d = out[i].tau_down_s;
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
  for_each_chunk(out.size(), [&](std::size_t i, double*) {
    out[i] = project_range(world, instrument, t_emit_tdb_s[i], los_L[i], range_m[i], options);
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
  for_each_chunk(out.size(), [&](std::size_t i, double* previous_tau_d) {
    if (shots.status[i] != ShotStatus::kValid) {
      out[i] = rejected(shots.status[i]);
      return;
    }
    out[i] = compute_range_from(world, instrument, surface, shots.t_emit_tdb_s[i], shots.los_L[i],
                                options, *previous_tau_d);
    if (out[i].status == ShotStatus::kValid) *previous_tau_d = out[i].tau_down_s;
  });
  return out;
}

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const ShotTable& shots, const ModelOptions& options) {
  check_table(shots, "project_ranges");
  throw_if_invalid(options, world);
  std::vector<ProjectionResult> out(shots.size());
  for_each_chunk(out.size(), [&](std::size_t i, double*) {
    out[i] = shots.status[i] == ShotStatus::kValid
                 ? project_range(world, instrument, shots.t_emit_tdb_s[i], shots.los_L[i],
                                 shots.range_m[i], options)
                 : rejected_projection(shots.status[i]);
  });
  return out;
}

}  // namespace xcal::lidar
