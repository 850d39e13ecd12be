// The measurement models against independent truths (docs/conventions.md): closed-form light-time
// solutions on a sphere and a plane with straight-line motion, co-moving invariance at 30 km/s,
// projection of a ray-traced range back onto the surface, the clock and bias terms, the shot
// statuses, thread-count independence and the boresight partials against finite differences.
// Realistic magnitudes throughout: SSB positions ~1.5e11 m, epochs ~6.2e8 s (ET).
#include "lidar/measurement_model.hpp"

#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>

#include "lidar/frames.hpp"
#include "lidar/shots.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

constexpr double kC = kSpeedOfLight_m_s;
constexpr double kLightTimeTol_s = 1e-12;  // docs/conventions.md: both legs to 1e-12 s
constexpr double kMillimetre = 1e-3;
// What the closed forms and the model reach in double arithmetic (observed ~1e-18 s and
// ~4e-10 m): far inside the spec's 1e-12 s, and tight enough to catch a dropped term of
// order v/c (1e-4 relative, 2e-10 s).
constexpr double kClosedFormTol_s = 1e-16;
constexpr double kClosedFormPointTol_m = 1e-8;
constexpr double kClosedFormRangeTol_m = 0.5 * kC * 2 * kClosedFormTol_s;
constexpr double kBennuRate_deg_day = 2010.489449;

// ------------------------------------------------------------------------------------------
// Analytic surfaces (A frame, metres). The "facets" are tiles of the surface, so that
// intersect_facet reports when the ray leaves its tile and the model has to cast again.

// An analytic surface cut into numbered tiles (its "facets"): a ray stays on a facet while its
// hit stays in the same tile.
class TiledSurface : public SurfaceIntersector {
 public:
  bool intersect_facet(const Eigen::Vector3d& o, const Eigen::Vector3d& d, int mesh,
                       std::uint32_t facet, SurfaceHit* hit) const override {
    SurfaceHit h;
    if (!intersect(o, d, &h) || h.mesh != mesh || h.facet != facet) return false;
    *hit = h;
    return true;
  }
};

class SphereSurface : public TiledSurface {
 public:
  SphereSurface(double radius_m, double tile_m) : radius_(radius_m), tile_(tile_m) {}
  bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 SurfaceHit* hit) const override {
    const double b = o.dot(d);
    const double c = o.squaredNorm() - radius_ * radius_;
    const double disc = b * b - c;
    if (disc < 0.0) return false;
    // Near root, in the form that does not cancel (c > 0: the origin is outside).
    const double s = c / (-b + std::sqrt(disc));
    if (!(s > 0.0)) return false;
    hit->distance_m = s;
    hit->point_A = o + s * d;
    hit->normal_A = hit->point_A.normalized();
    hit->mesh = 0;
    hit->facet = tile_of(hit->point_A);
    return true;
  }
  double distance_to_surface(const Eigen::Vector3d& x_A) const {
    return std::abs(x_A.norm() - radius_);
  }

 private:
  std::uint32_t tile_of(const Eigen::Vector3d& p) const {
    const double lon = std::atan2(p.y(), p.x());
    const double lat = std::asin(std::clamp(p.z() / p.norm(), -1.0, 1.0));
    const auto i = static_cast<std::uint32_t>(std::floor((lon + kPi) * radius_ / tile_));
    const auto j = static_cast<std::uint32_t>(std::floor((lat + kPi) * radius_ / tile_));
    return i * 100000u + j;
  }
  double radius_;
  double tile_;
};

class PlaneSurface : public TiledSurface {
 public:
  /// The plane n . X = offset (n unit, outward), tiled in squares of tile_m.
  PlaneSurface(const Eigen::Vector3d& normal_A, double offset_m, double tile_m)
      : n_(normal_A.normalized()), offset_(offset_m), tile_(tile_m) {
    e1_ = n_.unitOrthogonal();
    e2_ = n_.cross(e1_);
  }
  bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 SurfaceHit* hit) const override {
    const double nd = n_.dot(d);
    if (nd == 0.0) return false;
    const double s = (offset_ - n_.dot(o)) / nd;
    if (!(s > 0.0)) return false;
    hit->distance_m = s;
    hit->point_A = o + s * d;
    hit->normal_A = n_;
    hit->mesh = 0;
    hit->facet = tile_of(hit->point_A);
    return true;
  }
  double distance_to_surface(const Eigen::Vector3d& x_A) const {
    return std::abs(n_.dot(x_A) - offset_);
  }
  const Eigen::Vector3d& normal() const { return n_; }
  double offset() const { return offset_; }

 private:
  std::uint32_t tile_of(const Eigen::Vector3d& p) const {
    const auto i = static_cast<std::int64_t>(std::floor(e1_.dot(p) / tile_)) + 50000;
    const auto j = static_cast<std::int64_t>(std::floor(e2_.dot(p) / tile_)) + 50000;
    return static_cast<std::uint32_t>(i * 100000 + j);
  }
  Eigen::Vector3d n_, e1_, e2_;
  double offset_;
  double tile_;
};

// ------------------------------------------------------------------------------------------
// A world with straight-line motion: the body's SSB position P0 + Vb (t - t0) and the
// spacecraft's body-relative position R0 + Vs (t - t0) (cubic Hermite reproduces them), a
// constant nadir-pointing attitude.

struct Scenario {
  double t0_s = 6.2e8;
  Eigen::Vector3d body_p0_m{1.2e11, -8.0e10, -3.5e10};  // |P0| = 1.41e11 m
  Eigen::Vector3d body_v_m_s{-1.5e4, 2.2e4, 8.0e3};     // 28 km/s
  Eigen::Vector3d sc_p0_m = 950.0 * Eigen::Vector3d(0.3, -0.8, 0.52).normalized();
  Eigen::Vector3d sc_v_m_s{0.05, -0.02, 0.03};
  BodyRotationModel rotation;  // no rotation unless a test sets it
  Eigen::Matrix3d T_A_from_B = Eigen::Matrix3d::Identity();
  Eigen::Vector3d cf_offset_B_m = Eigen::Vector3d::Zero();
  double shape_scale = 1.0;
  double half_span_s = 200.0;
};

Eigen::Matrix3d nadir_R_N_from_S(const Eigen::Vector3d& sc_p_m) {
  const Eigen::Vector3d z = (-sc_p_m).normalized();
  const Eigen::Vector3d x = z.unitOrthogonal();
  Eigen::Matrix3d R;
  R.col(0) = x;
  R.col(1) = z.cross(x);
  R.col(2) = z;
  return R;
}

World make_world(const Scenario& s) {
  std::vector<StateSample> body, sc;
  for (double dt : {-s.half_span_s, 0.0, 0.5 * s.half_span_s, s.half_span_s}) {
    body.push_back({s.t0_s + dt, s.body_p0_m + dt * s.body_v_m_s, s.body_v_m_s});
    sc.push_back({s.t0_s + dt, s.sc_p0_m + dt * s.sc_v_m_s, s.sc_v_m_s});
  }
  const Eigen::Vector4d q = wxyz_from_rotation(nadir_R_N_from_S(s.sc_p0_m));
  World w;
  w.body.ephemeris_ssb = EphemerisTable(body);
  w.body.rotation = s.rotation;
  w.body.T_A_from_B = s.T_A_from_B;
  w.body.cf_offset_B_m = s.cf_offset_B_m;
  w.body.shape_scale = s.shape_scale;
  w.spacecraft.ephemeris_body = EphemerisTable(sc);
  w.spacecraft.attitude = AttitudeTable({{s.t0_s - s.half_span_s, q}, {s.t0_s + s.half_span_s, q}});
  return w;
}

InstrumentGeometry make_instrument() {
  InstrumentGeometry g;
  g.R_S_from_L = rotation_from_wxyz(Eigen::Vector4d(0.9998, 0.01, -0.015, 0.008).normalized());
  g.lever_arm_S_m = Eigen::Vector3d(0.5, 0.8, 1.2);
  return g;
}

// The closed-form truth for straight-line motion and a constant attitude: with x = r_L + c tau u
// (body-relative at t_e) and the lidar at r_L + V_L T, both legs are quadratics.
struct Truth {
  double tau_d_s;
  double tau_u_s;
  Eigen::Vector3d S;  // intercept, body-relative at t_e
  Eigen::Vector3d u;
  Eigen::Vector3d r_L;
};

struct Geometry {
  Eigen::Vector3d r_L, V_L, u;
};

Geometry shot_geometry(const Scenario& s, const InstrumentGeometry& g, double t_e,
                       const Eigen::Vector3d& los_L, Aberration model) {
  const double dt = t_e - s.t0_s;  // exact (Sterbenz): t_e is within 200 s of t0
  const Eigen::Matrix3d R_N_from_S = nadir_R_N_from_S(s.sc_p0_m);
  Geometry out;
  out.r_L = s.sc_p0_m + dt * s.sc_v_m_s + R_N_from_S * g.lever_arm_S_m;
  out.V_L = s.body_v_m_s + s.sc_v_m_s;
  const Eigen::Vector3d los =
      Rx(g.boresight_rad.x()) * Ry(g.boresight_rad.y()) * los_L.normalized();
  out.u = aberrate(R_N_from_S * g.R_S_from_L * los, out.V_L, model);
  return out;
}

// Smallest positive root of a t^2 + 2 b t + c = 0 with c > 0, b < 0 (no cancellation).
double near_root(double a, double b, double c) { return c / (-b + std::sqrt(b * b - a * c)); }

double up_leg(const Geometry& geo, double tau_d) {
  // |A + V_L tau_u| = c tau_u with A = L(t_i) - S = (V_L - c u) tau_d:
  // (c^2 - V^2) tau^2 - 2 (A . V) tau - |A|^2 = 0, positive root.
  const Eigen::Vector3d A = (geo.V_L - kC * geo.u) * tau_d;
  const double a = kC * kC - geo.V_L.squaredNorm();
  const double b = A.dot(geo.V_L);
  return (b + std::sqrt(b * b + a * A.squaredNorm())) / a;
}

// Sphere of true radius R centred at c0 + Vb tau (a body-fixed point moving with the body).
Truth sphere_truth(const Scenario& s, const Geometry& geo, double radius_m,
                   const Eigen::Vector3d& c0) {
  const Eigen::Vector3d rc = geo.r_L - c0;
  const Eigen::Vector3d w = kC * geo.u - s.body_v_m_s;
  Truth t;
  t.tau_d_s = near_root(w.squaredNorm(), rc.dot(w), rc.squaredNorm() - radius_m * radius_m);
  t.tau_u_s = up_leg(geo, t.tau_d_s);
  t.S = geo.r_L + kC * t.tau_d_s * geo.u;
  t.u = geo.u;
  t.r_L = geo.r_L;
  return t;
}

// Plane n_N . (x - Vb tau) = d_N.
Truth plane_truth(const Scenario& s, const Geometry& geo, const Eigen::Vector3d& n_N, double d_N) {
  Truth t;
  t.tau_d_s = (d_N - n_N.dot(geo.r_L)) / n_N.dot(kC * geo.u - s.body_v_m_s);
  t.tau_u_s = up_leg(geo, t.tau_d_s);
  t.S = geo.r_L + kC * t.tau_d_s * geo.u;
  t.u = geo.u;
  t.r_L = geo.r_L;
  return t;
}

// A-frame image of a body-relative point at t_e + tau, for the constant-rotation cases.
Eigen::Vector3d to_A(const Scenario& s, const Eigen::Vector3d& x, double tau) {
  const Eigen::Matrix3d T_B_N = T_B_from_N(s.rotation, s.t0_s, 0.0);
  return (s.T_A_from_B * (T_B_N * (x - tau * s.body_v_m_s) - s.cf_offset_B_m)) / s.shape_scale;
}

// A plane through the point 700 m below the spacecraft (at t0), its normal tilted from the
// local vertical by atan(tilt), in the A frame at t0.
PlaneSurface plane_below(const Scenario& s, double tilt, double tile_m) {
  const Eigen::Vector3d up_N = s.sc_p0_m.normalized();
  const Eigen::Vector3d n_N = (up_N + tilt * up_N.unitOrthogonal()).normalized();
  const Eigen::Vector3d n_A = s.T_A_from_B * (T_B_from_N(s.rotation, s.t0_s) * n_N);
  return PlaneSurface(n_A, n_A.dot(to_A(s, s.sc_p0_m - 700.0 * up_N, 0.0)), tile_m);
}

// A spread of lines of sight inside a +-4 deg cone.
std::vector<Eigen::Vector3d> los_fan(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> a(-0.07, 0.07);
  std::vector<Eigen::Vector3d> out;
  for (int i = 0; i < n; ++i) out.push_back(scanning_los_L(a(rng), a(rng)));
  return out;
}

// ------------------------------------------------------------------------------------------

TEST(ModelOptions, ValidateNamesEveryBrokenRule) {
  ModelOptions ok;
  EXPECT_TRUE(ok.validate().empty());
  ModelOptions bad;
  bad.tolerance_s = -1.0;
  bad.max_iterations = 0;
  bad.aberration = static_cast<Aberration>(7);
  const auto problems = bad.validate();
  ASSERT_EQ(problems.size(), 3u);
  EXPECT_NE(problems[0].find("aberration"), std::string::npos);
  EXPECT_NE(problems[1].find("tolerance_s"), std::string::npos);
  EXPECT_NE(problems[2].find("max_iterations = 0"), std::string::npos);
  const World w = make_world(Scenario{});
  const SphereSurface sphere(250.0, 0.5);
  EXPECT_THROW(compute_range(w, make_instrument(), sphere, 6.2e8, {0, 0, 1}, bad),
               std::invalid_argument);
  EXPECT_THROW(project_range(w, make_instrument(), 6.2e8, {0, 0, 1}, 700.0, bad),
               std::invalid_argument);
}

TEST(ComputeRange, SphereMatchesClosedFormLightTimes) {
  Scenario s;
  s.shape_scale = 1.02;
  s.cf_offset_B_m = Eigen::Vector3d(3.0, -2.0, 1.0);
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_w0_deg = 89.6456;
  s.T_A_from_B = T_A_from_B(Eigen::Vector3d(300.0, 24.7, -5.2));
  const World w = make_world(s);
  InstrumentGeometry g = make_instrument();
  g.boresight_rad = Eigen::Vector2d(2e-3, -1e-3);
  const double radius_A = 250.0;
  const SphereSurface sphere(radius_A, 0.5);
  // The sphere's centre is the A origin: R_CF in B, T_N_from_B R_CF in N (constant: no spin).
  const Eigen::Vector3d c0 = T_B_from_N(s.rotation, s.t0_s).transpose() * s.cf_offset_B_m;
  for (Aberration model : {Aberration::kNone, Aberration::kNewtonian, Aberration::kRelativistic}) {
    ModelOptions options;
    options.aberration = model;
    int i = 0;
    for (const Eigen::Vector3d& los : los_fan(25, 3)) {
      const double t_e = s.t0_s + 12.345 + 0.1 * i++;
      const RangeResult r = compute_range(w, g, sphere, t_e, los, options);
      ASSERT_EQ(r.status, ShotStatus::kValid);
      const Truth t =
          sphere_truth(s, shot_geometry(s, g, t_e, los, model), s.shape_scale * radius_A, c0);
      EXPECT_NEAR(r.tau_down_s, t.tau_d_s, kClosedFormTol_s);
      EXPECT_NEAR(r.tau_up_s, t.tau_u_s, kClosedFormTol_s);
      EXPECT_NEAR(r.range_m, 0.5 * kC * (t.tau_d_s + t.tau_u_s), kClosedFormRangeTol_m);
      EXPECT_LT((r.point_A - to_A(s, t.S, t.tau_d_s)).norm(), kClosedFormPointTol_m);
      EXPECT_GT(r.tau_down_s, 2.0e-6);  // ranges near 700 m
      EXPECT_LT(r.tau_down_s, 2.6e-6);
    }
  }
}

TEST(ComputeRange, RotatingSphereAboutItsCentreMatchesClosedForm) {
  // A sphere centred at the centre of mass is unchanged by the rotation: the closed form holds
  // with the body spinning at Bennu's rate.
  Scenario s;
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  int i = 0;
  for (const Eigen::Vector3d& los : los_fan(20, 5)) {
    const double t_e = s.t0_s - 50.0 + 0.37 * i++;
    const RangeResult r = compute_range(w, g, sphere, t_e, los);
    ASSERT_EQ(r.status, ShotStatus::kValid);
    const Truth t = sphere_truth(s, shot_geometry(s, g, t_e, los, Aberration::kRelativistic), 250.0,
                                 Eigen::Vector3d::Zero());
    EXPECT_NEAR(r.tau_down_s, t.tau_d_s, kClosedFormTol_s);
    EXPECT_NEAR(r.tau_up_s, t.tau_u_s, kClosedFormTol_s);
    // The A-frame point is the truth turned by the rotation at t_i.
    const Eigen::Vector3d S_A =
        T_B_from_N(s.rotation, t_e, t.tau_d_s) * (t.S - t.tau_d_s * s.body_v_m_s);
    EXPECT_LT((r.point_A - S_A).norm(), kClosedFormPointTol_m);
  }
}

TEST(ComputeRange, TiltedPlaneMatchesClosedFormLightTimes) {
  Scenario s;
  s.shape_scale = 0.97;
  s.cf_offset_B_m = Eigen::Vector3d(-1.5, 0.5, 2.0);
  s.rotation.pole_ra_deg = 20.0;
  s.rotation.pole_dec_deg = 40.0;
  s.rotation.pm_w0_deg = 120.0;
  s.T_A_from_B = T_A_from_B(Eigen::Vector3d(-150.0, 80.0, 40.0));
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  // A plane 700 m below the spacecraft, tilted by ~20 deg from the line of sight.
  const Eigen::Matrix3d T_A_N = s.T_A_from_B * T_B_from_N(s.rotation, s.t0_s);
  const Eigen::Vector3d up_N = s.sc_p0_m.normalized();
  const Eigen::Vector3d n_N = (up_N + 0.36 * up_N.unitOrthogonal()).normalized();
  const Eigen::Vector3d n_A = T_A_N * n_N;
  const Eigen::Vector3d point_on_plane_N = s.sc_p0_m - 700.0 * up_N;  // at t0
  const double d_A = n_A.dot(to_A(s, point_on_plane_N, 0.0));
  const PlaneSurface plane(n_A, d_A, 0.3);
  // In N, body-relative at t_e: n_N . (x - Vb tau) = sigma (d_A + n_A . T_A_B R_CF / sigma).
  const double d_N = s.shape_scale * d_A + n_A.dot(s.T_A_from_B * s.cf_offset_B_m);
  for (Aberration model : {Aberration::kNewtonian, Aberration::kRelativistic}) {
    ModelOptions options;
    options.aberration = model;
    int i = 0;
    for (const Eigen::Vector3d& los : los_fan(25, 9)) {
      const double t_e = s.t0_s + 0.25 * i++;
      const RangeResult r = compute_range(w, g, plane, t_e, los, options);
      ASSERT_EQ(r.status, ShotStatus::kValid);
      const Truth t = plane_truth(s, shot_geometry(s, g, t_e, los, model), n_N, d_N);
      EXPECT_NEAR(r.tau_down_s, t.tau_d_s, kClosedFormTol_s);
      EXPECT_NEAR(r.tau_up_s, t.tau_u_s, kClosedFormTol_s);
      EXPECT_NEAR(r.range_m, 0.5 * kC * (t.tau_d_s + t.tau_u_s), kClosedFormRangeTol_m);
      EXPECT_LT((r.point_A - to_A(s, t.S, t.tau_d_s)).norm(), kClosedFormPointTol_m);
      EXPECT_LT((r.normal_A - n_A).norm(), 1e-12);
    }
  }
}

TEST(ComputeRange, CastsAboutOncePerShotAndConvergesInFewIterations) {
  Scenario s;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  const World w = make_world(s);
  const SphereSurface sphere(250.0, 0.2);  // 20 cm tiles: the 6.5-cm body motion leaves some
  int casts = 0, iterations = 0, n = 0;
  for (const Eigen::Vector3d& los : los_fan(200, 13)) {
    const RangeResult r = compute_range(w, make_instrument(), sphere, s.t0_s, los);
    ASSERT_EQ(r.status, ShotStatus::kValid);
    casts += r.casts;
    iterations += r.iterations;
    ++n;
    EXPECT_LE(r.casts, 3);
    EXPECT_LE(r.iterations, 8);
  }
  EXPECT_LT(static_cast<double>(casts) / n, 2.0);
  EXPECT_GE(static_cast<double>(casts) / n, 1.0);
}

// Spacecraft and body co-moving at 30 km/s wrt the SSB (no relative motion, body spinning)
// against the same geometry at rest.
struct CoMovingCase {
  Scenario moving, rest;
};

CoMovingCase co_moving_case() {
  CoMovingCase c;
  Scenario s;
  s.sc_v_m_s = Eigen::Vector3d::Zero();
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  c.rest = s;
  c.rest.body_v_m_s = Eigen::Vector3d::Zero();
  c.moving = s;
  // 30 km/s at right angles to the spacecraft's nadir line: the largest sideways effect.
  c.moving.body_v_m_s = 3.0e4 * s.sc_p0_m.unitOrthogonal();
  return c;
}

TEST(ComputeRange, CoMovingAt30KmPerSecondEqualsStaticCase) {
  const CoMovingCase c = co_moving_case();
  const World moving = make_world(c.moving);
  const World rest = make_world(c.rest);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  for (Aberration model : {Aberration::kNewtonian, Aberration::kRelativistic}) {
    ModelOptions options;
    options.aberration = model;
    for (const Eigen::Vector3d& los : los_fan(20, 17)) {
      const RangeResult a = compute_range(moving, g, sphere, c.rest.t0_s + 3.0, los, options);
      const RangeResult b = compute_range(rest, g, sphere, c.rest.t0_s + 3.0, los, options);
      ASSERT_EQ(a.status, ShotStatus::kValid);
      ASSERT_EQ(b.status, ShotStatus::kValid);
      EXPECT_NEAR(b.range_m, 700.0, 20.0);
      EXPECT_NEAR(a.range_m, b.range_m, kMillimetre);
      EXPECT_LT((a.point_A - b.point_A).norm(), kMillimetre);
    }
  }
}

TEST(ComputeRange, WithoutAberrationCoMovingInterceptSlidesByBetaTimesRange) {
  // The proof that the correction is applied: with it off, the photon drifts sideways in the
  // body's frame by V tau, (v/c) x range = 7 cm at 700 m.
  const CoMovingCase c = co_moving_case();
  const World moving = make_world(c.moving);
  const World rest = make_world(c.rest);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  ModelOptions off;
  off.aberration = Aberration::kNone;
  const double beta = c.moving.body_v_m_s.norm() / kC;
  for (const Eigen::Vector3d& los : los_fan(10, 19)) {
    const RangeResult a = compute_range(moving, g, sphere, c.rest.t0_s, los, off);
    const RangeResult b = compute_range(rest, g, sphere, c.rest.t0_s, los, off);
    ASSERT_EQ(a.status, ShotStatus::kValid);
    const double shift = (a.point_A - b.point_A).norm();
    EXPECT_NEAR(shift, beta * b.range_m, 0.08 * beta * b.range_m);  // 7 cm, within 8 %
    EXPECT_GT(shift, 0.06);
  }
}

TEST(ProjectRange, RayTracedRangeProjectsBackOntoSphereAndPlane) {
  Scenario s;
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_w0_deg = 10.0;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  s.shape_scale = 1.01;
  s.cf_offset_B_m = Eigen::Vector3d(0.5, -0.2, 0.1);
  s.T_A_from_B = T_A_from_B(Eigen::Vector3d(10.0, 24.7, -5.2));
  const World w = make_world(s);
  InstrumentGeometry g = make_instrument();
  g.range_bias_m = 0.42;
  g.boresight_rad = Eigen::Vector2d(4.1, -2.7) * kMdegToRad;
  g.clock.a = 1e-12;
  g.clock.b = 1e-7;
  g.clock.c = 3e-4;
  g.clock.t_ref_s = s.t0_s - 3600.0;
  const SphereSurface sphere(250.0, 0.5);
  const PlaneSurface plane = plane_below(s, 0.3, 0.5);
  for (Aberration model : {Aberration::kNone, Aberration::kNewtonian, Aberration::kRelativistic}) {
    ModelOptions options;
    options.aberration = model;
    int i = 0;
    for (const Eigen::Vector3d& los : los_fan(20, 23)) {
      const double t_e = s.t0_s + 1.7 * i++;
      const RangeResult rs = compute_range(w, g, sphere, t_e, los, options);
      const RangeResult rp = compute_range(w, g, plane, t_e, los, options);
      ASSERT_EQ(rs.status, ShotStatus::kValid);
      ASSERT_EQ(rp.status, ShotStatus::kValid);
      const ProjectionResult ps = project_range(w, g, t_e, los, rs.range_m, options);
      const ProjectionResult pp = project_range(w, g, t_e, los, rp.range_m, options);
      ASSERT_EQ(ps.status, ShotStatus::kValid);
      ASSERT_EQ(pp.status, ShotStatus::kValid);
      EXPECT_LT(sphere.distance_to_surface(ps.point_A), kMillimetre);
      EXPECT_LT(plane.distance_to_surface(pp.point_A), kMillimetre);
      EXPECT_LT((ps.point_A - rs.point_A).norm(), kMillimetre);
      EXPECT_LT((pp.point_A - rp.point_A).norm(), kMillimetre);
      EXPECT_NEAR(ps.tau_down_s, rs.tau_down_s, kLightTimeTol_s);
    }
  }
}

TEST(ProjectRange, MatchesClosedFormDownLegForStraightLineMotion) {
  // Given the exact round trip of the sphere case, the projection must return the closed-form
  // tau_d and intercept.
  const Scenario s;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  for (const Eigen::Vector3d& los : los_fan(10, 29)) {
    const double t_e = s.t0_s + 5.0;
    const Geometry geo = shot_geometry(s, g, t_e, los, Aberration::kRelativistic);
    const Truth t = sphere_truth(s, geo, 250.0, Eigen::Vector3d::Zero());
    const double range = 0.5 * kC * (t.tau_d_s + t.tau_u_s);
    const ProjectionResult p = project_range(w, g, t_e, los, range);
    ASSERT_EQ(p.status, ShotStatus::kValid);
    EXPECT_NEAR(p.tau_down_s, t.tau_d_s, kClosedFormTol_s);
    EXPECT_LT((p.point_A - to_A(s, t.S, t.tau_d_s)).norm(), kClosedFormPointTol_m);
    EXPECT_EQ(p.iterations, 1);  // no clock drift: one step
  }
}

TEST(ComputeRange, ClockDriftAndRangeBiasEnterAsSpecified) {
  const Scenario s;
  const World w = make_world(s);
  const SphereSurface sphere(250.0, 0.5);
  const InstrumentGeometry plain = make_instrument();
  const Eigen::Vector3d los = scanning_los_L(0.01, -0.02);
  const double t_e = s.t0_s + 1.0;
  const RangeResult base = compute_range(w, plain, sphere, t_e, los);
  ASSERT_EQ(base.status, ShotStatus::kValid);
  const double T = base.tau_down_s + base.tau_up_s;

  InstrumentGeometry rate = plain;
  rate.clock.b = 1e-7;  // drift(t_d) - drift(t_e) = b T
  const RangeResult with_rate = compute_range(w, rate, sphere, t_e, los);
  EXPECT_NEAR(with_rate.range_m - base.range_m, 0.5 * kC * 1e-7 * T, 1e-9);

  InstrumentGeometry quad = plain;
  quad.clock.a = 2e-12;
  quad.clock.c = 5.0;  // a constant offset cancels in drift(t_d) - drift(t_e)
  quad.clock.t_ref_s = s.t0_s - 86400.0;
  const RangeResult with_quad = compute_range(w, quad, sphere, t_e, los);
  const double dt_ref = t_e - quad.clock.t_ref_s;
  EXPECT_NEAR(with_quad.range_m - base.range_m, 0.5 * kC * 2e-12 * (2 * dt_ref * T + T * T), 1e-9);

  InstrumentGeometry biased = plain;
  biased.range_bias_m = 0.42;
  const RangeResult with_bias = compute_range(w, biased, sphere, t_e, los);
  EXPECT_NEAR(with_bias.range_m - base.range_m, 0.42, 1e-9);
  EXPECT_EQ(with_bias.d_range_d_bias, 1.0);
  // Light times are geometry only.
  EXPECT_EQ(with_bias.tau_down_s, base.tau_down_s);
  EXPECT_EQ(with_rate.tau_up_s, base.tau_up_s);

  // The projection inverts them: the bias and drift come off before the geometry.
  for (const InstrumentGeometry& g : {rate, quad, biased}) {
    const RangeResult r = compute_range(w, g, sphere, t_e, los);
    const ProjectionResult p = project_range(w, g, t_e, los, r.range_m);
    ASSERT_EQ(p.status, ShotStatus::kValid);
    EXPECT_LT((p.point_A - base.point_A).norm(), kMillimetre);
  }
}

TEST(ComputeRange, MissesAndOutsideEphemerisGetTheirStatus) {
  Scenario s;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  // Pointing 60 deg off nadir misses a 250 m sphere seen from 950 m.
  const RangeResult miss = compute_range(w, g, sphere, s.t0_s, scanning_los_L(1.0, 0.0));
  EXPECT_EQ(miss.status, ShotStatus::kOffDtm);
  EXPECT_TRUE(std::isnan(miss.range_m));
  EXPECT_TRUE(std::isnan(miss.d_range_d_dx_m_per_rad));
  EXPECT_EQ(miss.casts, 1);
  const Eigen::Vector3d los(0, 0, 1);
  EXPECT_EQ(compute_range(w, g, sphere, s.t0_s - 300.0, los).status, ShotStatus::kOutsideEphemeris);
  // Inside the tables at t_e, outside by t_d (the round trip is 4.6 us).
  const double t_late = s.t0_s + s.half_span_s - 3e-6;
  EXPECT_EQ(compute_range(w, g, sphere, t_late, los).status, ShotStatus::kOutsideEphemeris);
  EXPECT_EQ(project_range(w, g, t_late, los, 700.0).status, ShotStatus::kOutsideEphemeris);
  EXPECT_EQ(project_range(w, g, s.t0_s + 400.0, los, 700.0).status, ShotStatus::kOutsideEphemeris);
  // An attitude table shorter than the ephemerides.
  World short_attitude = w;
  const Eigen::Vector4d q = w.spacecraft.attitude.q_S_to_N(s.t0_s);
  short_attitude.spacecraft.attitude = AttitudeTable({{s.t0_s - 10.0, q}, {s.t0_s + 10.0, q}});
  EXPECT_EQ(compute_range(short_attitude, g, sphere, s.t0_s + 20.0, los).status,
            ShotStatus::kOutsideEphemeris);
  EXPECT_EQ(compute_range(short_attitude, g, sphere, s.t0_s + 5.0, los).status, ShotStatus::kValid);
  // One iteration cannot converge (its step is the whole light time).
  ModelOptions one;
  one.max_iterations = 1;
  EXPECT_EQ(compute_range(w, g, sphere, s.t0_s, los, one).status, ShotStatus::kNotConverged);
  // Impossible observed ranges.
  EXPECT_EQ(project_range(w, g, s.t0_s, los, std::nan("")).status, ShotStatus::kBadValue);
  EXPECT_EQ(project_range(w, g, s.t0_s, los, -5.0).status, ShotStatus::kBadValue);
  EXPECT_TRUE(std::isnan(project_range(w, g, s.t0_s, los, -5.0).point_A.x()));
}

TEST(ComputeRanges, ShotTableKeepsRejectedStatusesAndModelsTheRest) {
  const Scenario s;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  ShotTable shots;
  const auto los = los_fan(4, 31);
  shots.push_back(s.t0_s, 700.0, los[0], 800.0f, 0, 0, ShotStatus::kValid);
  shots.push_back(s.t0_s + 0.1, NAN, los[1], 0.0f, 1, 0, ShotStatus::kNoReturn);
  shots.push_back(s.t0_s + 0.2, 700.0, los[2], 800.0f, 2, 0, ShotStatus::kValid);
  shots.push_back(s.t0_s + 500.0, 700.0, los[3], 800.0f, 3, 0, ShotStatus::kValid);
  const auto ranges = compute_ranges(w, g, sphere, shots);
  const auto points = project_ranges(w, g, shots);
  ASSERT_EQ(ranges.size(), 4u);
  ASSERT_EQ(points.size(), 4u);
  EXPECT_EQ(ranges[0].status, ShotStatus::kValid);
  EXPECT_EQ(ranges[1].status, ShotStatus::kNoReturn);
  EXPECT_TRUE(std::isnan(ranges[1].range_m));
  EXPECT_EQ(ranges[2].status, ShotStatus::kValid);
  EXPECT_EQ(ranges[3].status, ShotStatus::kOutsideEphemeris);
  EXPECT_EQ(points[0].status, ShotStatus::kValid);
  EXPECT_EQ(points[1].status, ShotStatus::kNoReturn);
  EXPECT_EQ(points[3].status, ShotStatus::kOutsideEphemeris);
  const RangeResult single = compute_range(w, g, sphere, s.t0_s + 0.2, los[2]);
  // The batch starts each shot from its predecessor's light time: the same fixed point, to
  // far below the tolerance.
  EXPECT_NEAR(ranges[2].range_m, single.range_m, 1e-8);
  EXPECT_THROW(compute_ranges(w, g, sphere, std::vector<double>{1.0, 2.0}, los),
               std::invalid_argument);
}

// The shared line-of-sight layout (flash tables) models exactly what the per-shot one does:
// the batch reads shots.los(i), whatever the layout. A table whose columns disagree, in either
// layout, is a programming error named in the message.
TEST(ComputeRanges, SharedLineOfSightTableGivesBitwiseThePerShotResults) {
  const Scenario s;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.5);
  const auto fan = los_fan(4, 41);
  ShotTable per_shot, shared;
  for (std::size_t i = 0; i < 12; ++i) {
    per_shot.push_back(s.t0_s + 0.1 * static_cast<double>(i / 4), 700.0, fan[i % 4], 800.0f,
                       static_cast<std::uint32_t>(i / 4), static_cast<std::uint16_t>(i % 4),
                       ShotStatus::kValid);
  }
  shared = per_shot;
  shared.los_L.clear();
  shared.los_table_L = fan;
  for (std::size_t i = 0; i < 12; ++i) shared.los_id.push_back(static_cast<std::uint32_t>(i % 4));
  ASSERT_TRUE(shared.validate().empty());
  ASSERT_EQ(shared.los_layout(), LosLayout::kShared);
  const auto a = compute_ranges(w, g, sphere, per_shot);
  const auto b = compute_ranges(w, g, sphere, shared);
  const auto pa = project_ranges(w, g, per_shot);
  const auto pb = project_ranges(w, g, shared);
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].status, ShotStatus::kValid);
    EXPECT_EQ(std::memcmp(&a[i].range_m, &b[i].range_m, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(pa[i].point_A.data(), pb[i].point_A.data(), 3 * sizeof(double)), 0);
  }

  ShotTable out_of_table = shared;
  out_of_table.los_id[7] = 4;
  try {
    (void)compute_ranges(w, g, sphere, out_of_table);
    ADD_FAILURE() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("los_id[7] = 4: must be < los_table_L.size() = 4"),
              std::string::npos)
        << e.what();
  }
  ShotTable both = shared;
  both.los_L = per_shot.los_L;
  EXPECT_THROW(project_ranges(w, g, both), std::invalid_argument);
  ShotTable short_range = per_shot;
  short_range.range_m.pop_back();
  ASSERT_EQ(short_range.validate().size(), 1u);
  EXPECT_EQ(short_range.validate()[0], "range_m has 11 entries: must be size() = 12");
  EXPECT_THROW(project_ranges(w, g, short_range), std::invalid_argument);
}

TEST(ComputeRanges, OneAndTwoThreadsGiveBitwiseEqualResults) {
  Scenario s;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.05);
  const auto los = los_fan(3000, 37);
  std::vector<double> t;
  for (std::size_t i = 0; i < los.size(); ++i) t.push_back(s.t0_s + 1e-4 * i);
  std::vector<RangeResult> one, two;
  std::vector<ProjectionResult> p_one, p_two;
  tbb::task_arena(1).execute([&] { one = compute_ranges(w, g, sphere, t, los); });
  tbb::task_arena(2).execute([&] { two = compute_ranges(w, g, sphere, t, los); });
  std::vector<double> ranges;
  for (const RangeResult& r : one) ranges.push_back(r.range_m);
  tbb::task_arena(1).execute([&] { p_one = project_ranges(w, g, t, los, ranges); });
  tbb::task_arena(2).execute([&] { p_two = project_ranges(w, g, t, los, ranges); });
  ASSERT_EQ(one.size(), two.size());
  for (std::size_t i = 0; i < one.size(); ++i) {
    ASSERT_EQ(one[i].status, ShotStatus::kValid);
    EXPECT_EQ(std::memcmp(&one[i].range_m, &two[i].range_m, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(one[i].point_A.data(), two[i].point_A.data(), 3 * sizeof(double)), 0);
    EXPECT_EQ(
        std::memcmp(&one[i].d_range_d_dx_m_per_rad, &two[i].d_range_d_dx_m_per_rad, sizeof(double)),
        0);
    EXPECT_EQ(std::memcmp(p_one[i].point_A.data(), p_two[i].point_A.data(), 3 * sizeof(double)), 0);
  }
}

/// A surface that counts the rays it is given as streams (intersect_block) and one by one.
class CountingSurface : public SurfaceIntersector {
 public:
  explicit CountingSurface(const SurfaceIntersector& inner) : inner_(inner) {}
  bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 SurfaceHit* hit) const override {
    ++single_;
    return inner_.intersect(o, d, hit);
  }
  bool intersect_facet(const Eigen::Vector3d& o, const Eigen::Vector3d& d, int mesh,
                       std::uint32_t facet, SurfaceHit* hit) const override {
    return inner_.intersect_facet(o, d, mesh, facet, hit);
  }
  void intersect_block(std::size_t n, const Eigen::Vector3d* o, const Eigen::Vector3d* d,
                       SurfaceHit* hits, char* flags) const override {
    streamed_ += n;
    for (std::size_t i = 0; i < n; ++i) flags[i] = inner_.intersect(o[i], d[i], &hits[i]);
  }
  std::size_t single() const { return single_; }
  std::size_t streamed() const { return streamed_; }

 private:
  const SurfaceIntersector& inner_;
  mutable std::atomic<std::size_t> single_{0}, streamed_{0};
};

TEST(ComputeRanges, RangeGuessesTraceChunksAsStreamsAndConvergeToTheSameRanges) {
  Scenario s;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  const World w = make_world(s);
  const InstrumentGeometry g = make_instrument();
  const SphereSurface sphere(250.0, 0.05);  // 5 cm tiles: a first ray off by centimetres re-casts
  const auto los = los_fan(3000, 37);
  std::vector<double> t;
  for (std::size_t i = 0; i < los.size(); ++i) t.push_back(s.t0_s + 1e-4 * i);
  const CountingSurface plain(sphere);
  const std::vector<RangeResult> sequential = compute_ranges(w, g, plain, t, los);
  EXPECT_EQ(plain.streamed(), 0u);
  // Guesses as a flash LIDAR measures them: the model range plus metre-level noise and a
  // 2.9 m jump; one shot of the third chunk (64 shots each) without a guess.
  std::mt19937_64 rng(17);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::vector<double> guess;
  for (std::size_t i = 0; i < t.size(); ++i)
    guess.push_back(sequential[i].range_m + noise(rng) + (i % 500 < 100 ? 2.9 : 0.0));
  guess[130] = std::nan("");
  const CountingSurface counted(sphere);
  const std::vector<RangeResult> streamed = compute_ranges(w, g, counted, t, los, guess);
  EXPECT_EQ(counted.streamed(), t.size() - 64);  // every chunk but the third
  int casts_seq = 0, casts_str = 0;
  double worst_m = 0.0;
  for (std::size_t i = 0; i < t.size(); ++i) {
    ASSERT_EQ(streamed[i].status, ShotStatus::kValid);
    worst_m = std::max(worst_m, std::abs(streamed[i].range_m - sequential[i].range_m));
    EXPECT_LT((streamed[i].point_A - sequential[i].point_A).norm(), 1e-6);
    casts_seq += sequential[i].casts;
    casts_str += streamed[i].casts;
  }
  std::printf(
      "  streams: max |range - sequential| = %.3g m, casts per shot %.4f (sequential %.4f)\n",
      worst_m, static_cast<double>(casts_str) / t.size(),
      static_cast<double>(casts_seq) / t.size());
  // The same fixed point to far below the tolerance (1e-12 s is 0.3 mm of range).
  EXPECT_LT(worst_m, 1e-7);
  // Metre-level guesses cost few re-casts even on 5 cm tiles (the first ray is within a
  // fraction of a millimetre of the last).
  EXPECT_LT(static_cast<double>(casts_str) / t.size(), 1.05);
  EXPECT_LT(casts_str, casts_seq + static_cast<int>(t.size()) / 50);
  // Any number of threads, the same bits.
  std::vector<RangeResult> one, two;
  tbb::task_arena(1).execute([&] { one = compute_ranges(w, g, sphere, t, los, guess); });
  tbb::task_arena(2).execute([&] { two = compute_ranges(w, g, sphere, t, los, guess); });
  for (std::size_t i = 0; i < t.size(); ++i)
    ASSERT_EQ(std::memcmp(&one[i].range_m, &two[i].range_m, sizeof(double)), 0);
  EXPECT_THROW(compute_ranges(w, g, sphere, t, los, std::vector<double>(3, 700.0)),
               std::invalid_argument);
}

TEST(ComputeRanges, PartialsOffLeavesThemNaNAndEverythingElseBitwiseEqual) {
  Scenario s;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  World w = make_world(s);
  // An attitude turning at 1 mrad/s, so that the lever arm turns over the round trip too.
  std::vector<AttitudeSample> attitude;
  for (int k = -4; k <= 4; ++k) {
    const double dt = 0.25 * s.half_span_s * k;
    attitude.push_back(
        {s.t0_s + dt, wxyz_from_rotation(nadir_R_N_from_S(s.sc_p0_m) * Rx(1e-3 * dt))});
  }
  w.spacecraft.attitude = AttitudeTable(attitude);
  InstrumentGeometry g = make_instrument();
  g.boresight_rad = Eigen::Vector2d(3e-3, -2e-3);
  const SphereSurface sphere(250.0, 0.05);
  const auto los = los_fan(2000, 43);
  std::vector<double> t;
  for (std::size_t i = 0; i < los.size(); ++i) t.push_back(s.t0_s + 1e-4 * i);
  ModelOptions off;
  off.compute_partials = false;
  const std::vector<RangeResult> with = compute_ranges(w, g, sphere, t, los);
  const std::vector<RangeResult> without = compute_ranges(w, g, sphere, t, los, off);
  ASSERT_EQ(with.size(), without.size());
  const auto same = [](const RangeResult& a, const RangeResult& b) {
    EXPECT_EQ(a.status, b.status);
    EXPECT_EQ(std::memcmp(&a.range_m, &b.range_m, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(&a.tau_down_s, &b.tau_down_s, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(&a.tau_up_s, &b.tau_up_s, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(a.point_A.data(), b.point_A.data(), 3 * sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(a.normal_A.data(), b.normal_A.data(), 3 * sizeof(double)), 0);
    EXPECT_EQ(a.mesh, b.mesh);
    EXPECT_EQ(a.facet, b.facet);
    EXPECT_EQ(a.casts, b.casts);
    EXPECT_EQ(a.iterations, b.iterations);
    EXPECT_TRUE(std::isfinite(a.d_range_d_dx_m_per_rad) && std::isfinite(a.d_range_d_dy_m_per_rad));
    EXPECT_TRUE(std::isnan(b.d_range_d_dx_m_per_rad) && std::isnan(b.d_range_d_dy_m_per_rad));
  };
  for (std::size_t i = 0; i < with.size(); ++i) {
    ASSERT_EQ(with[i].status, ShotStatus::kValid);
    same(with[i], without[i]);
  }
  same(compute_range(w, g, sphere, t[7], los[7]), compute_range(w, g, sphere, t[7], los[7], off));
}

TEST(ComputeRange, BoresightPartialsMatchFiniteDifferences) {
  Scenario s;
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  const World w = make_world(s);
  InstrumentGeometry g = make_instrument();
  g.boresight_rad = Eigen::Vector2d(3e-3, -2e-3);
  g.clock.b = 1e-7;
  const SphereSurface sphere(250.0, 1e6);  // one tile: the finite differences stay on it
  const PlaneSurface plane = plane_below(s, 0.4, 1e6);
  constexpr double kStep_rad = 1e-5;
  for (const SurfaceIntersector* surface : {static_cast<const SurfaceIntersector*>(&sphere),
                                            static_cast<const SurfaceIntersector*>(&plane)}) {
    for (const Eigen::Vector3d& los : los_fan(10, 41)) {
      const double t_e = s.t0_s + 2.0;
      const RangeResult r = compute_range(w, g, *surface, t_e, los);
      ASSERT_EQ(r.status, ShotStatus::kValid);
      double fd[2];
      for (int k = 0; k < 2; ++k) {
        InstrumentGeometry plus = g, minus = g;
        plus.boresight_rad[k] += kStep_rad;
        minus.boresight_rad[k] -= kStep_rad;
        fd[k] = (compute_range(w, plus, *surface, t_e, los).range_m -
                 compute_range(w, minus, *surface, t_e, los).range_m) /
                (2 * kStep_rad);
      }
      // Truncation (curvature, h^2 ~ 1e-10 relative) and round-off (~1e-11 m / h); observed
      // agreement ~3e-7 m/rad. Tight enough to see a dropped v/c term (1e-4 relative).
      const double tol_x = 1e-6 * std::abs(fd[0]) + 1e-5;
      const double tol_y = 1e-6 * std::abs(fd[1]) + 1e-5;
      EXPECT_NEAR(r.d_range_d_dx_m_per_rad, fd[0], tol_x);
      EXPECT_NEAR(r.d_range_d_dy_m_per_rad, fd[1], tol_y);
      // Not a trivially small partial: tens to hundreds of metres per radian.
      EXPECT_GT(std::hypot(fd[0], fd[1]), 10.0);
    }
  }
}

TEST(ProjectRanges, PartialsMatchFiniteDifferencesWithEveryEffectOn) {
  Scenario s;
  s.rotation.pole_ra_deg = 86.6388;
  s.rotation.pole_dec_deg = -65.1086;
  s.rotation.pm_rate_deg_day = kBennuRate_deg_day;
  s.T_A_from_B = Ry(0.3) * Rx(-0.2);
  s.cf_offset_B_m = Eigen::Vector3d(1.5, -0.7, 0.4);
  s.shape_scale = 1.002;
  const World w = make_world(s);
  InstrumentGeometry g = make_instrument();
  g.boresight_rad = Eigen::Vector2d(3e-3, -2e-3);
  g.range_bias_m = 0.42;
  g.clock.a = 1e-9;
  g.clock.b = 1e-7;
  g.clock.t_ref_s = s.t0_s - 50.0;
  const std::vector<Eigen::Vector3d> los = los_fan(12, 43);
  const std::vector<double> t_e(los.size(), s.t0_s + 2.0);
  std::vector<double> range_m;
  for (std::size_t i = 0; i < los.size(); ++i) range_m.push_back(650.0 + 20.0 * i);
  for (Aberration model : {Aberration::kNewtonian, Aberration::kRelativistic}) {
    ModelOptions options;
    options.aberration = model;
    std::vector<Eigen::Matrix3d> J;
    const auto at = project_ranges(w, g, t_e, los, range_m, &J, options);
    const auto plain = project_ranges(w, g, t_e, los, range_m, options);
    const Eigen::Vector3d steps(1e-3, 1e-6, 1e-6);
    std::vector<ProjectionResult> plus[3], minus[3];
    for (int k = 0; k < 3; ++k) {
      InstrumentGeometry gp = g, gm = g;
      if (k == 0) {
        gp.range_bias_m += steps(0);
        gm.range_bias_m -= steps(0);
      } else {
        gp.boresight_rad[k - 1] += steps(k);
        gm.boresight_rad[k - 1] -= steps(k);
      }
      plus[k] = project_ranges(w, gp, t_e, los, range_m, options);
      minus[k] = project_ranges(w, gm, t_e, los, range_m, options);
    }
    for (std::size_t i = 0; i < los.size(); ++i) {
      ASSERT_EQ(at[i].status, ShotStatus::kValid);
      // The same points as without the partials.
      EXPECT_EQ(at[i].point_A, plain[i].point_A);
      for (int k = 0; k < 3; ++k) {
        const Eigen::Vector3d fd = (plus[k][i].point_A - minus[k][i].point_A) / (2 * steps(k));
        // Round-off ~1e-10 m / h, truncation ~h^2: 1e-6 relative sees a dropped v/c term (the
        // body's motion over the change of tau_d is 8e-5 of the bias column).
        EXPECT_LT((J[i].col(k) - fd).norm(), 1e-6 * fd.norm() + 2e-4 * (k > 0)) << i << " " << k;
      }
      EXPECT_NEAR(J[i].col(0).norm(), 1.0 / s.shape_scale, 1e-3);  // the line of sight back
      EXPECT_GT(J[i].col(1).norm(), 600.0);                        // ~ range, m per rad
    }
  }
  // Rejected shots: NaN partials.
  std::vector<Eigen::Matrix3d> J;
  const auto bad = project_ranges(w, g, {s.t0_s}, {los[0]}, {0.1}, &J);
  EXPECT_EQ(bad[0].status, ShotStatus::kBadValue);
  EXPECT_TRUE(J[0].array().isNaN().all());
}

}  // namespace
}  // namespace xcal::lidar
