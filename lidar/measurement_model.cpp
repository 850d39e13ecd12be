// The ray-traced surface-intercept model and the point-cloud projection model
// (docs/conventions.md).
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
#include <optional>
#include <stdexcept>

#include "lidar/frames.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kC = kSpeedOfLight_m_s;
constexpr double kInvC = 1.0 / kSpeedOfLight_m_s;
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

// What every shot of one call shares: the world, the instrument, the options, and what they fix
// for the whole batch: the shape frame's scale and offset, the boresight rotations of eq. 4
// (Ry(dy), and R_S_from_L Rx(dx) as one matrix), and, when the pole angles have no rates, the
// pole matrix T_E_from_N of eq. 6: then T_B_from_N(t) = R3(W(t)) T_E_from_N, and a shot's pose
// needs only W's sine and cosine.
struct Batch {
  Batch(const World& world_in, const InstrumentGeometry& instrument_in,
        const ModelOptions& options_in)
      : world(world_in), instrument(instrument_in), options(options_in) {
    sigma = world.body.shape_scale;
    inv_scale = 1.0 / sigma;
    sigma_over_c = sigma * kInvC;
    cf_A = inv_scale * (world.body.T_A_from_B * world.body.cf_offset_B_m);
    Ry_dy = Ry(instrument.boresight_rad.y());
    R_S_from_L_dx = instrument.R_S_from_L * Rx(instrument.boresight_rad.x());
    const BodyRotationModel& rotation = world.body.rotation;
    constant_pole = rotation.uniform_spin();
    w_dot_rad_s = rotation.pm_rate_deg_day * kDegToRad / kSecondsPerDay;
    if (constant_pole) {
      // Without pole rates the angles are the constants themselves at every epoch.
      T_E_from_N_pole = T_E_from_N(rotation, 0.0);
      // The spin is Wdot about the pole, B's (and E's) +Z.
      omega_N = w_dot_rad_s * T_E_from_N_pole.row(2).transpose();
    }
  }

  const World& world;
  const InstrumentGeometry& instrument;
  const ModelOptions& options;
  double sigma, inv_scale, sigma_over_c;
  Eigen::Vector3d cf_A;
  Eigen::Matrix3d Ry_dy;          // Ry(dy)
  Eigen::Matrix3d R_S_from_L_dx;  // R_S_from_L Rx(dx)
  bool constant_pole;
  double w_dot_rad_s;
  Eigen::Matrix3d T_E_from_N_pole = Eigen::Matrix3d::Identity();  // when constant_pole
  Eigen::Vector3d omega_N = Eigen::Vector3d::Zero();              // when constant_pole
};

constexpr std::size_t kNoInterval = std::numeric_limits<std::size_t>::max();

// One interval of an ephemeris as the cubic p(s) = p_k + s (c1 + s (c2 + s c3)) in s = t - t_k
// (the EphemerisTable basis).
struct Cubic {
  std::size_t k = kNoInterval;
  double t_k = 0.0, h = 0.0;
  Eigen::Vector3d c1, c2, c3;
  const Eigen::Vector3d* p_k = nullptr;
};

// Where the previous shot of a chunk found each table. The shots of a batch are in time order,
// so each table search starts there (a step or none instead of a binary search), and an
// ephemeris interval's cubic is formed once for all the shots that fall in it (a 10 kHz scan
// has thousands per interval). Neither changes any result: the interval found does not depend
// on where the search starts. The chunk's prime meridian reference (see Spin) changes W by
// rounding only. A cursor lives for one chunk, whose boundaries are fixed by index.
struct Cursor {
  Cubic body, sc;
  std::size_t attitude = 0;
  // W's cosine and sine at a reference epoch of the chunk (constant pole only): see Spin.
  bool have_meridian = false;
  double meridian_t_s = 0.0, cos_w = 1.0, sin_w = 0.0;
};

// cos a and sin a for |a| <= 1e-4 by series to a^4: exact to double rounding (the next terms,
// a^5 / 120 and a^6 / 720, are < 1e-22) and no trigonometry.
void small_turn(double a, double* c, double* s) {
  const double a2 = a * a;
  constexpr double kSixth = 1.0 / 6.0, kTwelfth = 1.0 / 12.0;  // multiplications, not divisions
  *c = 1.0 - 0.5 * a2 * (1.0 - a2 * kTwelfth);
  *s = a * (1.0 - a2 * kSixth);
}

// An ephemeris near t_e: the cubic Hermite polynomial of the interval holding t_e, so that a
// light-time iteration evaluates a polynomial instead of searching the table each time. Offsets
// are kept apart from t_e: p(s_e + tau) - p(s_e) is formed from the increments. An offset that
// leaves the interval (a knot within microseconds of t_e) is handed to the table itself.
class Track {
 public:
  Track(const EphemerisTable& table, double t_e, Cubic* cache) : table_(&table), t_e_(t_e) {
    const auto& samples = table.samples();
    const std::size_t k = table.interval(t_e, cache->k);
    if (k != cache->k) {
      const StateSample& a = samples[k];
      const StateSample& b = samples[k + 1];
      const double h = b.t_tdb_s - a.t_tdb_s;
      const Eigen::Vector3d dp = b.position_m - a.position_m;
      cache->k = k;
      cache->t_k = a.t_tdb_s;
      cache->h = h;
      cache->c1 = a.velocity_m_s;
      cache->c2 = (3.0 * dp / h - 2.0 * a.velocity_m_s - b.velocity_m_s) / h;
      cache->c3 = (-2.0 * dp / h + a.velocity_m_s + b.velocity_m_s) / (h * h);
      cache->p_k = &a.position_m;
    }
    c_ = *cache;
    s_e_ = t_e - c_.t_k;
    // EphemerisTable::covers, term for term.
    from_begin_s_ = t_e - samples.front().t_tdb_s;
    from_end_s_ = t_e - samples.back().t_tdb_s;
  }
  bool covers(double tau) const { return from_begin_s_ + tau >= 0.0 && from_end_s_ + tau <= 0.0; }
  /// P(t_e) for a body-relative table (never used for the SSB table).
  Eigen::Vector3d position_at_emission() const {
    return *c_.p_k + s_e_ * (c_.c1 + s_e_ * (c_.c2 + s_e_ * c_.c3));
  }
  /// P(t_e + tau) - P(t_e). Precondition: covers(tau).
  Eigen::Vector3d displacement(double tau) const {
    if (!inside(tau)) return table_->displacement(t_e_, 0.0, tau);
    return tau * (c_.c1 + c_.c2 * (2.0 * s_e_ + tau) +
                  c_.c3 * (3.0 * s_e_ * s_e_ + 3.0 * s_e_ * tau + tau * tau));
  }
  /// dP/dt at t_e + tau. Precondition: covers(tau).
  Eigen::Vector3d velocity(double tau) const {
    if (!inside(tau)) return table_->state(t_e_, tau).velocity_m_s;
    const double s = s_e_ + tau;
    return c_.c1 + s * (2.0 * c_.c2 + s * 3.0 * c_.c3);
  }
  /// t_e + tau lies in t_e's interval, where displacement(tau) = tau (a1 + tau (a2 + tau a3)).
  bool inside(double tau) const { return s_e_ + tau >= 0.0 && s_e_ + tau <= c_.h; }
  void increment_coefficients(Eigen::Vector3d* a1, Eigen::Vector3d* a2, Eigen::Vector3d* a3) const {
    *a1 = c_.c1 + (2.0 * s_e_) * c_.c2 + (3.0 * s_e_ * s_e_) * c_.c3;
    *a2 = c_.c2 + (3.0 * s_e_) * c_.c3;
    *a3 = c_.c3;
  }

 private:
  const EphemerisTable* table_;
  // A copy of the cursor's interval (104 bytes), so that a shot stays valid while later shots
  // of its chunk move the cursor on (the ray streams prepare a chunk's shots before tracing).
  Cubic c_;
  double t_e_, s_e_;
  double from_begin_s_, from_end_s_;
};

// The body's rotation over the light time. With constant pole angles T_B_from_N(t_e + tau) =
// R3(Wdot tau) T_B_from_N(t_e) exactly (W's increment is taken apart from t_e, as the frames
// code does), and T_B_from_N(t_e) = R3(W(t_e)) T_E_from_N with the batch's pole matrix; with
// pole rates the full model is evaluated at (t_e, tau).
// W(t_e) itself is W(t_ref) + Wdot (t_e - t_ref) from the chunk's reference epoch t_ref while
// that turn is below 1e-4 rad (0.25 s at Bennu's 4e-4 rad/s: a 64-shot chunk at 10 kHz spans
// 6.4 ms), its sine and cosine by series and the sum formulas, so a shot needs neither the
// reduction of W modulo 360 deg nor a sine: t_e - t_ref is exact (two nearby doubles) and the
// error is that of the sum formulas, ~1e-16 rad, as for a direct evaluation. Beyond 1e-4 rad
// (sparse shots) W is evaluated at t_e, which becomes the reference.
class Spin {
 public:
  Spin(const Batch& batch, double t_e, Cursor* cursor) : batch_(&batch), t_e_(t_e) {
    const BodyRotationModel& model = batch.world.body.rotation;
    if (!batch.constant_pole) {
      T_B_from_N_e_ = T_B_from_N(model, t_e, 0.0);
      return;
    }
    const double turn = batch.w_dot_rad_s * (t_e - cursor->meridian_t_s);
    double c, s;
    if (cursor->have_meridian && std::abs(turn) <= 1e-4) {
      double c_turn, s_turn;
      small_turn(turn, &c_turn, &s_turn);
      c = cursor->cos_w * c_turn - cursor->sin_w * s_turn;
      s = cursor->sin_w * c_turn + cursor->cos_w * s_turn;
    } else {
      const double w = prime_meridian_rad(model, t_e);
      c = std::cos(w);
      s = std::sin(w);
      cursor->have_meridian = true;
      cursor->meridian_t_s = t_e;
      cursor->cos_w = c;
      cursor->sin_w = s;
    }
    const Eigen::Matrix3d& E = batch.T_E_from_N_pole;
    T_B_from_N_e_.row(0) = c * E.row(0) + s * E.row(1);
    T_B_from_N_e_.row(1) = -s * E.row(0) + c * E.row(1);
    T_B_from_N_e_.row(2) = E.row(2);
  }
  Eigen::Matrix3d T_B_from_N_at(double tau) const {
    if (!batch_->constant_pole) return T_B_from_N(batch_->world.body.rotation, t_e_, tau);
    if (tau == 0.0 || batch_->w_dot_rad_s == 0.0) return T_B_from_N_e_;
    const double a = batch_->w_dot_rad_s * tau;
    if (std::abs(a) > 1e-4) return R3(a) * T_B_from_N_e_;
    // Over a light time the turn is ~1e-9 rad: the series.
    double c, s;
    small_turn(a, &c, &s);
    Eigen::Matrix3d out;
    out.row(0) = c * T_B_from_N_e_.row(0) + s * T_B_from_N_e_.row(1);
    out.row(1) = -s * T_B_from_N_e_.row(0) + c * T_B_from_N_e_.row(1);
    out.row(2) = T_B_from_N_e_.row(2);
    return out;
  }
  Eigen::Vector3d omega_N(double tau) const {
    if (!batch_->constant_pole)
      return body_angular_velocity_N(batch_->world.body.rotation, t_e_, tau);
    return batch_->omega_N;
  }

 private:
  const Batch* batch_;
  double t_e_;
  Eigen::Matrix3d T_B_from_N_e_;
};

// The body's pose at t_e + tau: x_A = T_A_from_N (x - D_b) / sigma - T_A_from_B R_CF / sigma.
struct BodyPose {
  Eigen::Vector3d D_b;         // body displacement since t_e
  Eigen::Matrix3d T_A_from_N;  // T_A_from_B T_B_from_N(t_e, tau)
};

// Everything one shot needs, evaluated once at t_e (eqs. 3-4).
struct Shot {
  Shot(const Batch& batch_in, Cursor* cursor, double t_e_in, const Eigen::Vector3d& los_L)
      : batch(&batch_in),
        t_e(t_e_in),
        body(batch_in.world.body.ephemeris_ssb, t_e_in, &cursor->body),
        sc(batch_in.world.spacecraft.ephemeris_body, t_e_in, &cursor->sc),
        spin(batch_in, t_e_in, cursor),
        aberration(fired_N(batch_in, cursor, t_e_in, los_L), velocity_at_emission(),
                   batch_in.options.aberration) {
    // L(t_e) - R_b(t_e).
    sc_e = sc.position_at_emission();
    r_L = sc_e + lever_N;
    u = aberration.direction();
    // Within t_e's intervals L(t_e + dt) - L(t_e) is one cubic in dt (see lidar_position).
    Eigen::Vector3d b1, b2, b3;
    body.increment_coefficients(&b1, &b2, &b3);
    sc.increment_coefficients(&up_a1, &up_a2, &up_a3);
    up_a1 += b1 + lever_rate_N;
    up_a2 += b2;
    up_a3 += b3;
  }

  // The fired direction R_N_from_S R_S_from_L Rx(dx) Ry(dy) u_L (eq. 4's input, the
  // instrument's rest frame, N axes; unit to rounding: rotations of a unit vector), with the
  // attitude at t_e. Runs in the initialiser list, after body, sc and spin.
  Eigen::Vector3d fired_N(const Batch& b, Cursor* cursor, double t, const Eigen::Vector3d& los_L) {
    const InstrumentGeometry& instrument = b.instrument;
    const AttitudeTable& attitude = b.world.spacecraft.attitude;
    const AttitudeState a = attitude.state(t, cursor->attitude);
    cursor->attitude = a.interval;
    R_N_from_S = a.R_N_from_S;
    lever_N = a.R_N_from_S * instrument.lever_arm_S_m;
    lever_rate_N = a.R_N_from_S * a.omega_S_rad_s.cross(instrument.lever_arm_S_m);
    attitude_s = a.s_s;
    attitude_h = a.h_s;
    attitude_from_begin_s = t - attitude.samples().front().t_tdb_s;
    attitude_from_end_s = t - attitude.samples().back().t_tdb_s;
    Ry_los = b.Ry_dy * los_L.normalized();
    return R_N_from_S * (b.R_S_from_L_dx * Ry_los);
  }
  // V_L = V_b + V_sc at t_e (the attitude-rate term at the lever arm, ~1e-4 m/s, neglected as
  // docs/conventions.md allows).
  Eigen::Vector3d velocity_at_emission() {
    V_L = body.velocity(0.0) + sc.velocity(0.0);
    return V_L;
  }

  BodyPose pose(double tau) const {
    BodyPose p;
    p.D_b = tau == 0.0 ? Eigen::Vector3d::Zero().eval() : body.displacement(tau);
    p.T_A_from_N = batch->world.body.T_A_from_B * spin.T_B_from_N_at(tau);
    return p;
  }
  Eigen::Vector3d to_A(const BodyPose& p, const Eigen::Vector3d& x) const {
    return batch->inv_scale * (p.T_A_from_N * (x - p.D_b)) - batch->cf_A;
  }
  // Every table the lidar position needs covers t_e + dt (each table's covers(), term for term).
  bool covers_all(double dt) const {
    return body.covers(dt) && sc.covers(dt) && attitude_from_begin_s + dt >= 0.0 &&
           attitude_from_end_s + dt <= 0.0;
  }
  // The lever arm R_N_from_S(t_e + dt) R_L in N. Within t_e's attitude interval slerp turns at
  // the constant rate omega_S, R_N_from_S(t_e + dt) = R_N_from_S(t_e) exp([omega_S dt]x), so no
  // second attitude evaluation is needed: R_L(t_e) + dt R_N_from_S (omega_S x R_L). Over a
  // round trip (dt ~ 5 us) the turn itself is small (1e-9 m at 1e-4 rad/s and a 2 m arm, 1e-8 m
  // at 1e-3 rad/s) and the neglected second-order term, |omega_S dt|^2 |R_L| / 2, is < 3e-15 m
  // even at 0.01 rad/s: below the rounding of the positions. Past the interval's end the rate
  // changes, and the table is evaluated.
  bool attitude_inside(double dt) const {
    return attitude_s + dt >= 0.0 && attitude_s + dt <= attitude_h;
  }
  Eigen::Vector3d lever_arm_N(double dt) const {
    if (attitude_inside(dt)) return lever_N + dt * lever_rate_N;
    return batch->world.spacecraft.attitude.R_N_from_S(t_e, dt) * batch->instrument.lever_arm_S_m;
  }
  // L(t_e + dt) - R_b(t_e) (eq. 3). While t_e + dt stays in t_e's intervals of both ephemerides
  // and of the attitude, the two Hermite increments and the lever arm's turn add up to one
  // cubic, r_L + dt (a1 + dt (a2 + dt a3)), formed once per shot (the same sums as the tracks'
  // own increments, in another order: equal to double rounding).
  Eigen::Vector3d lidar_position(double dt) const {
    if (body.inside(dt) && sc.inside(dt) && attitude_inside(dt)) {
      return r_L + dt * (up_a1 + dt * (up_a2 + dt * up_a3));
    }
    return body.displacement(dt) + sc_e + sc.displacement(dt) + lever_arm_N(dt);
  }
  Eigen::Vector3d lidar_velocity(double dt) const { return body.velocity(dt) + sc.velocity(dt); }

  const Batch* batch;
  double t_e;
  Track body, sc;
  Spin spin;
  // Set by fired_N and velocity_at_emission while `aberration` is initialised.
  Eigen::Matrix3d R_N_from_S;
  Eigen::Vector3d lever_N, lever_rate_N;  // R_N_from_S R_L and its rate, at t_e
  double attitude_s, attitude_h;          // t_e - t_k and the length of t_e's attitude interval
  double attitude_from_begin_s, attitude_from_end_s;
  Eigen::Vector3d V_L;
  Eigen::Vector3d Ry_los;               // Ry(dy) u_L
  AberrationAt aberration;              // eq. 4 at (fired direction, V_L)
  Eigen::Vector3d sc_e;                 // R_sc(t_e)
  Eigen::Vector3d r_L;                  // L(t_e) - R_b(t_e)
  Eigen::Vector3d u;                    // photon direction in the SSB frame (eq. 4)
  Eigen::Vector3d up_a1, up_a2, up_a3;  // L(t_e + dt) - L(t_e) within t_e's intervals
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
// du = J_aberration R_N_from_L d(Rx(dx) Ry(dy) u_L), with dRx(a)/da v = e_x x (Rx(a) v) =
// Rx(a) (e_x x v) (Rx turns about e_x).
void boresight_partials(const Shot& shot, const Eigen::Vector3d& S, const Eigen::Vector3d& L_d,
                        const BodyPose& pose_i, const Eigen::Vector3d& normal_A, double tau_d,
                        double tau_u, RangeResult* r) {
  const Batch& batch = *shot.batch;
  // Rx(dx) d(Ry(dy) u_L) for each angle, still to be turned by R_S_from_L Rx(dx).
  const Eigen::Vector3d dlos_ddx = Eigen::Vector3d::UnitX().cross(shot.Ry_los);
  const Eigen::Vector3d dlos_ddy = Eigen::Vector3d::UnitY().cross(shot.Ry_los);

  // The facet normal in N axes (a uniform scale does not turn normals). dtau_d is homogeneous
  // of degree 0 in n, so n need not be normalised (T_A_from_N is a rotation anyway).
  const Eigen::Vector3d n = pose_i.T_A_from_N.transpose() * normal_A;
  const Eigen::Vector3d p_dot =
      shot.body.velocity(tau_d) + shot.spin.omega_N(tau_d).cross(S - pose_i.D_b);
  const double T = tau_d + tau_u;
  const Eigen::Vector3d V_Ld = shot.lidar_velocity(T);
  // |L_d - S| = c tau_u: the up leg's last step computed tau_u from this very L_d.
  const Eigen::Vector3d w = (L_d - S) * (1.0 / (kC * tau_u));
  const double c_tau_d = kC * tau_d;
  const double down_factor = -c_tau_d / (kC * n.dot(shot.u) - n.dot(p_dot));
  const double inv_up_den = 1.0 / (kC - w.dot(V_Ld));
  const double w_dot_V = w.dot(V_Ld) - kC * w.dot(shot.u);
  const double range_factor = 0.5 * kC * (1.0 + clock_rate(batch.instrument.clock, shot.t_e, T));

  auto partial = [&](const Eigen::Vector3d& dlos) {
    const Eigen::Vector3d du =
        shot.aberration.jacobian_times(shot.R_N_from_S * (batch.R_S_from_L_dx * dlos));
    const double dtau_d = down_factor * n.dot(du);
    const double dtau_u = (dtau_d * w_dot_V - c_tau_d * w.dot(du)) * inv_up_den;
    return range_factor * (dtau_d + dtau_u);
  };
  r->d_range_d_dx_m_per_rad = partial(dlos_ddx);
  r->d_range_d_dy_m_per_rad = partial(dlos_ddy);
}

// Light time past t_e within which a table gap also rejects the shot: the Tracks check their
// tables' spans only, so a leg is never interpolated across a gap (1500 km of round trip).
constexpr double kGapGuard_s = 0.01;

// Why the tables cannot model a shot emitted at t_e, or kValid: the ephemerides' spans and gaps
// (outside_ephemeris), then the attitude's (the world's attitude_uncovered status).
ShotStatus table_status(const World& world, double t_e) {
  const EphemerisTable& body = world.body.ephemeris_ssb;
  const EphemerisTable& sc = world.spacecraft.ephemeris_body;
  const AttitudeTable& attitude = world.spacecraft.attitude;
  if (!body.covers(t_e) || !sc.covers(t_e)) return ShotStatus::kOutsideEphemeris;
  if (!attitude.covers(t_e)) return world.spacecraft.attitude_uncovered;
  const bool guard_in_span = body.covers(t_e, kGapGuard_s) && sc.covers(t_e, kGapGuard_s);
  if ((!body.gaps().empty() || !sc.gaps().empty()) && !guard_in_span &&
      t_e + kGapGuard_s < std::min(body.t_end_s(), sc.t_end_s())) {
    return ShotStatus::kOutsideEphemeris;
  }
  if (!attitude.gaps().empty() && !attitude.covers(t_e, kGapGuard_s) &&
      t_e + kGapGuard_s < attitude.t_end_s()) {
    return world.spacecraft.attitude_uncovered;
  }
  return ShotStatus::kValid;
}

// The light-time legs are fixed points tau = g(tau) of maps that contract by ~1e-4 (|v| / c).
// From an iterate tau0 with g(tau0) = tau0 + step, Newton's step on g(tau) - tau with the map's
// slope g' (computed exactly from the geometry, see the callers) gives tau* = tau0 + step / (1 -
// g') with an error of about g'' step^2 / 2 plus the slope's error times step. g'' is below
// 1 / s by many orders (accelerations and spin over c), and the slopes are exact to ~1e-6 of
// themselves (neglected: the lever arm's turn, pole motion within a step): the bound below is
// 1e-4 of the tolerance, so the result is as converged as the step test's (whose last step
// leaves an error of g' times the tolerance). With a good first guess (the previous shot of a
// scan) this saves each leg its second, confirming, iteration: the model's cost per shot fell
// by a fifth on the models benchmark.
bool newton_converged(double step, double slope, double tolerance_s) {
  if (!(std::abs(slope) < 0.1)) return false;
  const double error_s = 1e-6 * std::abs(slope * step) + step * step * 1.0;  // g'' <= 1 / s
  return error_s < 1e-4 * tolerance_s;
}

// The down leg's first iteration (eqs. 5-7): the body posed at the first guess of tau_d and the
// photon line in the A frame, the ray the first cast traces.
struct FirstRay {
  double tau = 0.0;
  BodyPose pose;
  Eigen::Vector3d origin_A, direction_A;
};

// Down leg (eqs. 5-7): tau_d is the fixed point of tau -> sigma s_A(tau) / c, where s_A is the
// distance along the photon line to the surface with the body posed at t_e + tau. The map
// contracts by about |v_rel . n| / (c |u . n|) ~ 1e-4. Without a guess (NaN) the first pose is
// at the photon's closest approach to the centre of mass (a few hundred metres off, so the ray
// moves by ~2 cm when it converges, instead of the ~6.5 cm the body travels in tau_d).
double first_tau(const Shot& shot, double tau_guess_s) {
  if (tau_guess_s >= 0.0) return tau_guess_s;
  return std::max(0.0, -shot.r_L.dot(shot.u)) * kInvC;
}

FirstRay first_ray(const Shot& shot, double tau) {
  FirstRay f;
  f.tau = tau;
  f.pose = shot.pose(tau);
  f.origin_A = shot.to_A(f.pose, shot.r_L);
  f.direction_A = f.pose.T_A_from_N * shot.u;
  return f;
}

// The first ray's cast when it was traced ahead, with the other rays of its chunk (ray streams).
struct TracedRay {
  bool hit = false;
  SurfaceHit surface_hit;
};

// What a shot's legs cost: surface casts and light-time iterations (RangeResult's counts).
struct LegWork {
  int casts = 0;
  int iterations = 0;
};

// The photon line of the down leg's iteration k in the A frame, with the body posed at tau (the
// first ray at k = 0). False when the body's ephemeris does not cover tau.
inline bool down_ray(const Shot& shot, const FirstRay& first, int k, double tau, BodyPose* pose,
                     Eigen::Vector3d* origin_A, Eigen::Vector3d* direction_A) {
  if (k == 0) {
    *pose = first.pose;
    *origin_A = first.origin_A;
    *direction_A = first.direction_A;
    return true;
  }
  if (!shot.body.covers(tau)) return false;
  *pose = shot.pose(tau);
  *origin_A = shot.to_A(*pose, shot.r_L);
  *direction_A = pose->T_A_from_N * shot.u;
  return true;
}

// The surface along the ray into *hit: the first ray's cast when traced ahead, else the plane of
// the previous hit's facet while the ray stays on it, else a new cast. False on a miss.
inline bool cast_down(const SurfaceIntersector& surface, const Eigen::Vector3d& origin_A,
                      const Eigen::Vector3d& direction_A, const TracedRay* traced, bool have_hit,
                      SurfaceHit* hit, LegWork* work) {
  SurfaceHit next;
  if (traced != nullptr) {
    ++work->casts;
    if (!traced->hit) return false;
    next = traced->surface_hit;
  } else {
    const bool on_facet =
        have_hit && surface.intersect_facet(origin_A, direction_A, hit->mesh, hit->facet, &next);
    if (!on_facet) {
      ++work->casts;
      if (!surface.intersect(origin_A, direction_A, &next)) return false;
    }
  }
  *hit = next;
  return true;
}

// Newton's step on the down leg's map from tau (newton_converged); on success *tau_d, and the
// pose and hit moved to it. The map's slope at the hit: the facet's material point moves at p_dot
// along the fixed photon line, d tau_next / d tau = (n . p_dot) / (c n . u) (n in N axes; the
// scale cancels).
inline bool newton_down(const Batch& batch, const Shot& shot, double tau, double tau_next,
                        BodyPose* pose, SurfaceHit* hit, double* tau_d) {
  const Eigen::Vector3d n_N = pose->T_A_from_N.transpose() * hit->normal_A;
  const double nu = n_N.dot(shot.u);
  if (!(std::abs(nu) > 1e-3)) return false;
  const double step = tau_next - tau;
  const Eigen::Vector3d x_N = shot.r_L + (kC * tau_next) * shot.u;
  const Eigen::Vector3d V_b = shot.body.velocity(tau);
  const Eigen::Vector3d p_dot = V_b + shot.spin.omega_N(tau).cross(x_N - pose->D_b);
  const double slope = n_N.dot(p_dot) / (kC * nu);
  if (!newton_converged(step, slope, batch.options.tolerance_s)) return false;
  const double delta = step / (1.0 - slope);
  *tau_d = tau + delta;
  // The pose at tau_d: the body moved by V_b delta (sub-micrometre); its turn over delta,
  // ~1e-14 rad, is below rounding. The facet and its normal are the same (A frame).
  pose->D_b += V_b * delta;
  hit->point_A = shot.to_A(*pose, shot.r_L + (kC * *tau_d) * shot.u);
  hit->distance_m = *tau_d / batch.sigma_over_c;
  return true;
}

// The down leg's solution: tau_d, the hit facet at the intercept and the body's pose there.
struct DownLeg {
  ShotStatus status = ShotStatus::kNotConverged;
  double tau_d = kNaN;
  SurfaceHit hit;
  BodyPose pose;
};

// Down leg (eqs. 5-7) from the first ray: the fixed point of tau -> sigma s_A(tau) / c.
inline DownLeg down_leg(const Batch& batch, const Shot& shot, const SurfaceIntersector& surface,
                        const FirstRay& first, const TracedRay* traced, LegWork* work) {
  const ModelOptions& options = batch.options;
  DownLeg leg;
  double tau = first.tau;
  bool have_hit = false;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++work->iterations;
    Eigen::Vector3d origin_A, direction_A;
    if (!down_ray(shot, first, k, tau, &leg.pose, &origin_A, &direction_A)) {
      leg.status = ShotStatus::kOutsideEphemeris;
      return leg;
    }
    if (!cast_down(surface, origin_A, direction_A, k == 0 ? traced : nullptr, have_hit, &leg.hit,
                   work)) {
      leg.status = ShotStatus::kOffDtm;
      return leg;
    }
    have_hit = true;
    const double tau_next = leg.hit.distance_m * batch.sigma_over_c;
    if (std::abs(tau_next - tau) < options.tolerance_s) {
      leg.tau_d = tau_next;
      break;
    }
    if (newton_down(batch, shot, tau, tau_next, &leg.pose, &leg.hit, &leg.tau_d)) break;
    tau = tau_next;
  }
  if (std::isfinite(leg.tau_d)) leg.status = ShotStatus::kValid;
  return leg;
}

// The up leg's solution: tau_u and the lidar's position L_d at t_e + tau_d + tau_u.
struct UpLeg {
  ShotStatus status = ShotStatus::kNotConverged;
  double tau_u = kNaN;
  Eigen::Vector3d L_d;
};

// Up leg (eq. 9): c tau_u = |L(t_e + tau_d + tau_u) - S|, contracting by |V_L| / c ~ 1e-4.
// The lever arm's turn comes from t_e's attitude and its rate (Shot::lever_arm_N): no second
// attitude evaluation.
inline UpLeg up_leg(const Shot& shot, const Eigen::Vector3d& S, double tau_d,
                    const ModelOptions& options, LegWork* work) {
  UpLeg leg;
  double tau_u = tau_d;
  for (int k = 0; k < options.max_iterations; ++k) {
    ++work->iterations;
    const double T = tau_d + tau_u;
    if (!shot.covers_all(T)) {
      leg.status = ShotStatus::kOutsideEphemeris;
      return leg;
    }
    leg.L_d = shot.lidar_position(T);
    const double dist = (leg.L_d - S).norm();
    const double tau_next = dist * kInvC;
    const double step = tau_next - tau_u;
    if (std::abs(step) < options.tolerance_s) {
      leg.tau_u = tau_next;
      break;
    }
    // Slope of the map: d |L(T) - S| / c d tau_u = w . V_L / c, w the unit vector S -> L_d.
    const Eigen::Vector3d V = shot.lidar_velocity(T);
    const double slope = (leg.L_d - S).dot(V) / (dist * kC);
    if (newton_converged(step, slope, options.tolerance_s)) {
      const double delta = step / (1.0 - slope);
      leg.tau_u = tau_u + delta;
      leg.L_d += V * delta;  // L at t_e + tau_d + tau_u, so that |L_d - S| = c tau_u
      break;
    }
    tau_u = tau_next;
  }
  if (std::isfinite(leg.tau_u)) leg.status = ShotStatus::kValid;
  return leg;
}

// Eqs. 10-11 (docs/conventions.md): rho = c/2 (tau_d + tau_u + delta_clock) + b_L, with the hit
// and, when asked for, the boresight partials.
inline RangeResult valid_range(const Batch& batch, const Shot& shot, const DownLeg& down,
                               const Eigen::Vector3d& S, const UpLeg& up, const LegWork& work) {
  const InstrumentGeometry& instrument = batch.instrument;
  const double rtlt = down.tau_d + up.tau_u;
  RangeResult r;
  r.status = ShotStatus::kValid;
  r.tau_down_s = down.tau_d;
  r.tau_up_s = up.tau_u;
  r.range_m =
      0.5 * kC * (rtlt + instrument.clock.delta_s(shot.t_e, rtlt)) + instrument.range_bias_m;
  r.point_A = down.hit.point_A;
  r.normal_A = down.hit.normal_A;
  r.mesh = down.hit.mesh;
  r.facet = down.hit.facet;
  r.casts = work.casts;
  r.iterations = work.iterations;
  r.d_range_d_bias = 1.0;
  if (batch.options.compute_partials) {
    boresight_partials(shot, S, up.L_d, down.pose, down.hit.normal_A, down.tau_d, up.tau_u, &r);
  }
  return r;
}

// The ray-traced model of one shot from its first ray (the body covers first.tau), whose cast
// is `traced` when traced ahead, else done here. Any first guess converges to the same fixed
// point; a good one (the previous shot of a scan, or the measured range) saves an iteration and,
// because the ray then barely moves, most re-casts: after the first cast the same facet's plane
// is used; a new cast only when the ray leaves it.
RangeResult range_of_shot(const Batch& batch, const Shot& shot, const SurfaceIntersector& surface,
                          const FirstRay& first, const TracedRay* traced) {
  LegWork work;
  const DownLeg down = down_leg(batch, shot, surface, first, traced, &work);
  if (down.status != ShotStatus::kValid) return rejected(down.status, work.casts, work.iterations);
  // The intercept S(t_i) on the photon line (eq. 8), body-relative at t_e.
  const Eigen::Vector3d S = shot.r_L + (kC * down.tau_d) * shot.u;
  const UpLeg up = up_leg(shot, S, down.tau_d, batch.options, &work);
  if (up.status != ShotStatus::kValid) return rejected(up.status, work.casts, work.iterations);
  if (!shot.covers_all(down.tau_d + up.tau_u)) {
    return rejected(ShotStatus::kOutsideEphemeris, work.casts, work.iterations);
  }
  return valid_range(batch, shot, down, S, up, work);
}

// A shot's set-up and its first ray from a first guess for tau_d (NaN: none) into *shot and
// *first; or, for a shot that cannot be modelled, its rejection.
std::optional<RangeResult> prepare_shot(const Batch& batch, Cursor* cursor, double t_e,
                                        const Eigen::Vector3d& los_L, double tau_guess_s,
                                        std::optional<Shot>* shot, FirstRay* first) {
  shot->reset();
  if (bad_shot(t_e, los_L)) return rejected(ShotStatus::kBadValue);
  if (const ShotStatus st = table_status(batch.world, t_e); st != ShotStatus::kValid)
    return rejected(st);
  const Shot& s = shot->emplace(batch, cursor, t_e, los_L);
  const double tau = first_tau(s, tau_guess_s);
  if (!s.body.covers(tau)) {
    shot->reset();
    return rejected(ShotStatus::kOutsideEphemeris, 0, 1);
  }
  *first = first_ray(s, tau);
  return std::nullopt;
}

// The ray-traced model of one shot with a first guess for tau_d (NaN: none), cast here.
RangeResult compute_range_from(const Batch& batch, Cursor* cursor,
                               const SurfaceIntersector& surface, double t_e,
                               const Eigen::Vector3d& los_L, double tau_guess_s) {
  std::optional<Shot> shot;
  FirstRay first;
  if (auto rejection = prepare_shot(batch, cursor, t_e, los_L, tau_guess_s, &shot, &first))
    return *rejection;
  return range_of_shot(batch, *shot, surface, first, nullptr);
}

// d point_A / d (b_L, dx, dy) of a converged projection (columns), first-order perturbation of
// tau_d = N / D, N = (c T)^2 - |A|^2, D = 2 c (c T - A . u), A = L(t_e + T) - r_L, T the RTLT:
//   bias:      dT = -2 / (c (1 + drift'(t_d))) db, dA = V_Ld dT, du = 0;
//   boresight: dT = 0, dA = 0, du = J_aberration R_N_from_L d(Rx(dx) Ry(dy) u_L) (as for the
//              range's partials);
//   dN = 2 c T c dT - 2 A . dA, dD = 2 c (c dT - dA . u - A . du), dtau_d = (dN - tau_d dD) / D;
//   S = r_L + c tau_d u: dS = c dtau_d u + c tau_d du;
//   point_A = T_A_from_N(tau_d) (S - D_b(tau_d)) / sigma - cf_A, the body turning and moving
//   under S: d point_A = T_A_from_N (dS - p_dot dtau_d) / sigma, p_dot = V_b + omega x (S - D_b).
Eigen::Matrix3d projection_partials(const Shot& shot, const BodyPose& pose_i,
                                    const Eigen::Vector3d& A, const Eigen::Vector3d& S, double rtlt,
                                    double tau_d) {
  const Batch& batch = *shot.batch;
  const double ct = kC * rtlt;
  const double D = 2.0 * kC * (ct - A.dot(shot.u));
  const Eigen::Vector3d p_dot =
      shot.body.velocity(tau_d) + shot.spin.omega_N(tau_d).cross(S - pose_i.D_b);
  auto d_point = [&](double dtau_d, const Eigen::Vector3d& du) -> Eigen::Vector3d {
    const Eigen::Vector3d dS = (kC * dtau_d) * shot.u + (kC * tau_d) * du;
    return batch.inv_scale * (pose_i.T_A_from_N * (dS - p_dot * dtau_d));
  };
  Eigen::Matrix3d J;
  {
    const double dT = -2.0 / (kC * (1.0 + clock_rate(batch.instrument.clock, shot.t_e, rtlt)));
    const Eigen::Vector3d dA = shot.lidar_velocity(rtlt) * dT;
    const double dN = 2.0 * ct * kC * dT - 2.0 * A.dot(dA);
    const double dD = 2.0 * kC * (kC * dT - dA.dot(shot.u));
    J.col(0) = d_point((dN - tau_d * dD) / D, Eigen::Vector3d::Zero());
  }
  const Eigen::Vector3d dlos[2] = {Eigen::Vector3d::UnitX().cross(shot.Ry_los),
                                   Eigen::Vector3d::UnitY().cross(shot.Ry_los)};
  for (int k = 0; k < 2; ++k) {
    const Eigen::Vector3d du =
        shot.aberration.jacobian_times(shot.R_N_from_S * (batch.R_S_from_L_dx * dlos[k]));
    const double dD = -2.0 * kC * A.dot(du);
    J.col(k + 1) = d_point(-tau_d * dD / D, du);
  }
  return J;
}

ProjectionResult project_range_from(const Batch& batch, Cursor* cursor, double t_e,
                                    const Eigen::Vector3d& los_L, double range_m,
                                    Eigen::Matrix3d* d_point_A_d_theta = nullptr) {
  if (d_point_A_d_theta) d_point_A_d_theta->setConstant(kNaN);
  const InstrumentGeometry& instrument = batch.instrument;
  const ModelOptions& options = batch.options;
  if (bad_shot(t_e, los_L) || !std::isfinite(range_m) ||
      !(range_m - instrument.range_bias_m > 0.0)) {
    return rejected_projection(ShotStatus::kBadValue);
  }
  if (const ShotStatus st = table_status(batch.world, t_e); st != ShotStatus::kValid)
    return rejected_projection(st);
  const Shot shot(batch, cursor, t_e, los_L);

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
  const Eigen::Vector3d A = shot.lidar_position(rtlt) - shot.r_L;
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
  const BodyPose pose_i = shot.pose(tau_d);
  const Eigen::Vector3d S = shot.r_L + (kC * tau_d) * shot.u;
  r.point_A = shot.to_A(pose_i, S);
  if (d_point_A_d_theta) *d_point_A_d_theta = projection_partials(shot, pose_i, A, S, rtlt, tau_d);
  return r;
}

// Runs f(i, &cursor) over [0, n) in fixed chunks of kChunk consecutive indices (the projection
// model's batches): chunk boundaries depend on the index only, so results are the same for every
// thread count.
template <typename F>
void for_each_chunk(std::size_t n, F&& f) {
  const std::size_t chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, chunks, 1),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t c = range.begin(); c != range.end(); ++c) {
                        Cursor cursor;
                        const std::size_t end = std::min(n, (c + 1) * kChunk);
                        for (std::size_t i = c * kChunk; i < end; ++i) f(i, &cursor);
                      }
                    });
}

// Throws std::invalid_argument unless the batch's per-shot vectors (epochs, lines of sight and
// a third column named `what`) have equal sizes.
void require_equal_sizes(const char* who, std::size_t epochs, std::size_t lines_of_sight,
                         std::size_t others, const char* what) {
  if (epochs == lines_of_sight && epochs == others) return;
  throw std::invalid_argument(std::string(who) + ": " + std::to_string(epochs) + " epochs, " +
                              std::to_string(lines_of_sight) + " lines of sight and " +
                              std::to_string(others) + " " + what + ": must be equal");
}

// What compute_ranges knows of shot i before modelling it.
struct ShotInput {
  ShotStatus status = ShotStatus::kValid;  // not kValid: not modelled, the result carries it
  double t_e = kNaN;
  Eigen::Vector3d los_L = Eigen::Vector3d::Zero();
  double range_guess_m = kNaN;  // NaN or <= 0: none
};

// compute_ranges over [0, n) in fixed chunks of kChunk consecutive indices (as for_each_chunk:
// the same results for every thread count). A chunk whose every shot to
// model has a range guess is done as one ray stream: its shots are prepared first (each first
// ray posed at tau = guess / c), the rays traced together (SurfaceIntersector::intersect_block,
// coherent for a flash frame's row or a stretch of an OLA line), then each shot iterates on from
// its traced first ray exactly as with its own cast. Other chunks go shot after shot, each
// guessing from the previous shot's tau_d. The guess is as good as the previous shot's: a
// measured range is within metres of the model's (noise, bias, jumps), which poses the body
// within 1e-8 s of t_d, and moves the first ray by the body's motion over that, a fraction of a
// millimetre.
template <typename InputAt>
std::vector<RangeResult> ranges_by_chunks(const Batch& batch, const SurfaceIntersector& surface,
                                          std::size_t n, InputAt input_at) {
  std::vector<RangeResult> out(n);
  const std::size_t chunks = (n + kChunk - 1) / kChunk;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, chunks, 1),
      [&](const tbb::blocked_range<std::size_t>& range) {
        std::vector<ShotInput> in(kChunk);
        std::vector<std::optional<Shot>> shots(kChunk);
        std::vector<FirstRay> first(kChunk);
        std::vector<Eigen::Vector3d> origins_A, directions_A;
        std::vector<std::size_t> slot;
        std::vector<SurfaceHit> hits(kChunk);
        std::vector<char> flags(kChunk);
        for (std::size_t c = range.begin(); c != range.end(); ++c) {
          const std::size_t begin = c * kChunk, end = std::min(n, begin + kChunk);
          bool all_guessed = true;
          for (std::size_t i = begin; i < end; ++i) {
            in[i - begin] = input_at(i);
            const ShotInput& s = in[i - begin];
            if (s.status == ShotStatus::kValid && !(s.range_guess_m > 0.0)) all_guessed = false;
          }
          Cursor cursor;
          if (!all_guessed) {
            double previous_tau_d = kNaN;
            for (std::size_t i = begin; i < end; ++i) {
              const ShotInput& s = in[i - begin];
              if (s.status != ShotStatus::kValid) {
                out[i] = rejected(s.status);
                continue;
              }
              out[i] = compute_range_from(batch, &cursor, surface, s.t_e, s.los_L, previous_tau_d);
              if (out[i].status == ShotStatus::kValid) previous_tau_d = out[i].tau_down_s;
            }
            continue;
          }
          origins_A.clear();
          directions_A.clear();
          slot.clear();
          for (std::size_t i = begin; i < end; ++i) {
            const std::size_t j = i - begin;
            const ShotInput& s = in[j];
            if (s.status != ShotStatus::kValid) {
              out[i] = rejected(s.status);
              continue;
            }
            if (auto rejection = prepare_shot(batch, &cursor, s.t_e, s.los_L,
                                              s.range_guess_m * kInvC, &shots[j], &first[j])) {
              out[i] = *rejection;
              continue;
            }
            origins_A.push_back(first[j].origin_A);
            directions_A.push_back(first[j].direction_A);
            slot.push_back(j);
          }
          surface.intersect_block(slot.size(), origins_A.data(), directions_A.data(), hits.data(),
                                  flags.data());
          for (std::size_t q = 0; q < slot.size(); ++q) {
            const std::size_t j = slot[q];
            TracedRay traced;
            traced.hit = flags[q] != 0;
            traced.surface_hit = hits[q];
            out[begin + j] = range_of_shot(batch, *shots[j], surface, first[j], &traced);
          }
        }
      });
  return out;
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

std::vector<double> model_ranges_m(const std::vector<RangeResult>& results) {
  std::vector<double> out(results.size());
  for (std::size_t i = 0; i < results.size(); ++i) out[i] = results[i].range_m;
  return out;
}

RangeResult compute_range(const World& world, const InstrumentGeometry& instrument,
                          const SurfaceIntersector& surface, double t_emit_tdb_s,
                          const Eigen::Vector3d& los_L, const ModelOptions& options) {
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  Cursor cursor;
  return compute_range_from(batch, &cursor, surface, t_emit_tdb_s, los_L, kNaN);
}

ProjectionResult project_range(const World& world, const InstrumentGeometry& instrument,
                               double t_emit_tdb_s, const Eigen::Vector3d& los_L, double range_m,
                               const ModelOptions& options) {
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  Cursor cursor;
  return project_range_from(batch, &cursor, t_emit_tdb_s, los_L, range_m);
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
  // No guesses: every chunk goes shot after shot (ranges_by_chunks).
  return compute_ranges(world, instrument, surface, t_emit_tdb_s, los_L,
                        std::vector<double>(t_emit_tdb_s.size(), kNaN), options);
}

std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface,
                                        const std::vector<double>& t_emit_tdb_s,
                                        const std::vector<Eigen::Vector3d>& los_L,
                                        const std::vector<double>& range_guess_m,
                                        const ModelOptions& options) {
  require_equal_sizes("compute_ranges", t_emit_tdb_s.size(), los_L.size(), range_guess_m.size(),
                      "range guesses");
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  return ranges_by_chunks(batch, surface, t_emit_tdb_s.size(), [&](std::size_t i) {
    ShotInput s;
    s.t_e = t_emit_tdb_s[i];
    s.los_L = los_L[i];
    s.range_guess_m = range_guess_m[i];
    return s;
  });
}

namespace {
// project_ranges, with each shot's partials into *d_point_A_d_theta unless it is null.
std::vector<ProjectionResult> projections(const World& world, const InstrumentGeometry& instrument,
                                          const std::vector<double>& t_emit_tdb_s,
                                          const std::vector<Eigen::Vector3d>& los_L,
                                          const std::vector<double>& range_m,
                                          std::vector<Eigen::Matrix3d>* d_point_A_d_theta,
                                          const ModelOptions& options) {
  require_equal_sizes("project_ranges", t_emit_tdb_s.size(), los_L.size(), range_m.size(),
                      "ranges");
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  std::vector<ProjectionResult> out(t_emit_tdb_s.size());
  if (d_point_A_d_theta) d_point_A_d_theta->resize(out.size());
  for_each_chunk(out.size(), [&](std::size_t i, Cursor* cursor) {
    out[i] = project_range_from(batch, cursor, t_emit_tdb_s[i], los_L[i], range_m[i],
                                d_point_A_d_theta ? &(*d_point_A_d_theta)[i] : nullptr);
  });
  return out;
}
}  // namespace

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const std::vector<double>& t_emit_tdb_s,
                                             const std::vector<Eigen::Vector3d>& los_L,
                                             const std::vector<double>& range_m,
                                             const ModelOptions& options) {
  return projections(world, instrument, t_emit_tdb_s, los_L, range_m, nullptr, options);
}

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const std::vector<double>& t_emit_tdb_s,
                                             const std::vector<Eigen::Vector3d>& los_L,
                                             const std::vector<double>& range_m,
                                             std::vector<Eigen::Matrix3d>* d_point_A_d_theta,
                                             const ModelOptions& options) {
  if (!d_point_A_d_theta) throw std::invalid_argument("project_ranges: no partials output");
  return projections(world, instrument, t_emit_tdb_s, los_L, range_m, d_point_A_d_theta, options);
}

namespace {
void check_table(const ShotTable& shots, const char* who) {
  const std::vector<std::string> errors = shots.validate();
  if (!errors.empty()) {
    throw std::invalid_argument(std::string(who) + ": invalid shot table: " + errors.front());
  }
}
}  // namespace

std::vector<RangeResult> compute_ranges(const World& world, const InstrumentGeometry& instrument,
                                        const SurfaceIntersector& surface, const ShotTable& shots,
                                        const ModelOptions& options) {
  check_table(shots, "compute_ranges");
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  // The measured ranges are the guesses (ray streams, see ranges_by_chunks).
  return ranges_by_chunks(batch, surface, shots.size(), [&](std::size_t i) {
    ShotInput s;
    s.status = shots.status[i];
    if (s.status != ShotStatus::kValid) return s;
    s.t_e = shots.t_emit_tdb_s[i];
    s.los_L = shots.los(i);
    s.range_guess_m = shots.range_m[i];
    return s;
  });
}

std::vector<ProjectionResult> project_ranges(const World& world,
                                             const InstrumentGeometry& instrument,
                                             const ShotTable& shots, const ModelOptions& options) {
  check_table(shots, "project_ranges");
  throw_if_invalid(options, world);
  const Batch batch(world, instrument, options);
  std::vector<ProjectionResult> out(shots.size());
  for_each_chunk(out.size(), [&](std::size_t i, Cursor* cursor) {
    out[i] = shots.status[i] == ShotStatus::kValid
                 ? project_range_from(batch, cursor, shots.t_emit_tdb_s[i], shots.los(i),
                                      shots.range_m[i])
                 : rejected_projection(shots.status[i]);
  });
  return out;
}

}  // namespace xcal::lidar
