// xcal's ray-traced LIDAR model (lidar/measurement_model.hpp) on geometry read from the SPICE
// test kernels, against the NAIF toolkit's sincpt XCN+S surface intercepts and the LIDAR round
// trip of the shared reference.json (5 mm: the toolkit's answers carry ~3 mm of epoch rounding;
// its up leg has the spacecraft's motion added, see the round-trip test).
// The world's tables are sampled from the kernels around each epoch; the DSK's plates are the
// surface (an exact ray-triangle test over every plate).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>

#include "lidar/aberration.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::reference;
using testing::test_kernels;

constexpr double kToleranceM = 5e-3;

class PlateSurface : public SurfaceIntersector {
 public:
  explicit PlateSurface(const DskPlateModel& m) : m_(m) {}
  bool intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 SurfaceHit* hit) const override {
    double best = std::numeric_limits<double>::infinity();
    for (std::uint32_t p = 0; p < m_.plates.size(); ++p) {
      double t;
      if (plate(o, d, p, 0.0, &t) && t < best) {
        best = t;
        fill(o, d, p, t, hit);
      }
    }
    return std::isfinite(best);
  }
  bool intersect_facet(const Eigen::Vector3d& o, const Eigen::Vector3d& d, int, std::uint32_t f,
                       SurfaceHit* hit) const override {
    double t;
    if (!plate(o, d, f, 1e-9, &t)) return false;
    fill(o, d, f, t, hit);
    return true;
  }

 private:
  // Moller-Trumbore with a barycentric slack `tol`.
  bool plate(const Eigen::Vector3d& o, const Eigen::Vector3d& d, std::uint32_t p, double tol,
             double* t) const {
    const Eigen::Vector3d& a = m_.vertices_m[m_.plates[p][0]];
    const Eigen::Vector3d e1 = m_.vertices_m[m_.plates[p][1]] - a;
    const Eigen::Vector3d e2 = m_.vertices_m[m_.plates[p][2]] - a;
    const Eigen::Vector3d h = d.cross(e2);
    const double det = e1.dot(h);
    if (det == 0.0) return false;
    const Eigen::Vector3d s = o - a;
    const double u = s.dot(h) / det;
    const Eigen::Vector3d q = s.cross(e1);
    const double v = d.dot(q) / det;
    if (u < -tol || v < -tol || u + v > 1.0 + tol) return false;
    *t = e2.dot(q) / det;
    return *t > 0.0;
  }
  void fill(const Eigen::Vector3d& o, const Eigen::Vector3d& d, std::uint32_t p, double t,
            SurfaceHit* hit) const {
    const Eigen::Vector3d& a = m_.vertices_m[m_.plates[p][0]];
    hit->distance_m = t;
    hit->point_A = o + t * d;
    hit->normal_A =
        (m_.vertices_m[m_.plates[p][1]] - a).cross(m_.vertices_m[m_.plates[p][2]] - a).normalized();
    hit->mesh = 0;
    hit->facet = p;
  }
  const DskPlateModel& m_;
};

// The world around `et` from the kernels: tables sampled every `step` s over +-60 s; the body's
// quadratic prime meridian linearised at et (its second-order term is 1e-25 rad over the ~5 us
// of a shot).
World world_at(const KernelSet& k, double et) {
  World w;
  std::vector<StateSample> body, sc;
  std::vector<AttitudeSample> att;
  for (double dt = -60.0; dt <= 60.0; dt += 0.5) {
    const StateResult b = k.state(2101955, 0, et + dt), s = k.state(-64, 2101955, et + dt);
    EXPECT_TRUE(b.ok() && s.ok());
    body.push_back({et + dt, b.position_m, b.velocity_m_s});
    sc.push_back({et + dt, s.position_m, s.velocity_m_s});
    const RotationResult r = k.rotation("XCAL_ORX_SPACECRAFT", "J2000", et + dt);
    EXPECT_TRUE(r.ok());
    const Eigen::Quaterniond q(r.R_to_from);
    att.push_back({et + dt, Eigen::Vector4d(q.w(), q.x(), q.y(), q.z())});
  }
  w.body.ephemeris_ssb = EphemerisTable(body);
  w.spacecraft.ephemeris_body = EphemerisTable(sc);
  w.spacecraft.attitude = AttitudeTable(att);
  const std::vector<double>& ra = k.pool().numbers("BODY2101955_POLE_RA");
  const std::vector<double>& dec = k.pool().numbers("BODY2101955_POLE_DEC");
  const std::vector<double>& pm = k.pool().numbers("BODY2101955_PM");
  const double d0 = et / 86400.0;
  w.body.rotation.pole_ra_deg = ra[0];
  w.body.rotation.pole_ra_rate_deg_cy = ra[1];
  w.body.rotation.pole_dec_deg = dec[0];
  w.body.rotation.pole_dec_rate_deg_cy = dec[1];
  w.body.rotation.pm_w0_deg = pm[0] - pm[2] * d0 * d0;
  w.body.rotation.pm_rate_deg_day = pm[1] + 2.0 * pm[2] * d0;
  return w;
}

// The XCN+S entries: xcal's model fires along dvec at et from the spacecraft centre.
template <typename Check>
void for_each_xcn_shot(Check&& check) {
  const KernelSet& k = test_kernels();
  ASSERT_FALSE(k.dsk_models().empty());
  const PlateSurface surface(k.dsk_models().front());
  InstrumentGeometry gnc;
  const RotationResult mount = k.rotation("XCAL_ORX_GNCL1", "XCAL_ORX_SPACECRAFT", 615643200.0);
  ASSERT_TRUE(mount.ok()) << mount.message;  // a TK link: no CK data needed
  gnc.R_S_from_L = mount.R_to_from;
  int n = 0;
  for (const auto& e : reference()["sincpt"]) {
    if (e["abcorr"] != "XCN+S") continue;
    const double et = e["et"];
    const World w = world_at(k, et);
    const Eigen::Vector3d los =
        Eigen::Vector3d(e["dvec"][0], e["dvec"][1], e["dvec"][2]).normalized();
    const RangeResult r = compute_range(w, gnc, surface, et, los);
    ASSERT_EQ(r.status, ShotStatus::kValid) << et;
    check(e, r);
    ++n;
  }
  EXPECT_EQ(n, 6);
}

TEST(SpiceSincpt, InterceptAndDownLegMatchToolkitXcnS) {
  XCAL_REQUIRE_SPICE_DATA();
  for_each_xcn_shot([](const nlohmann::json& e, const RangeResult& r) {
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(r.point_A[c], e["spoint_km"][c].get<double>() * 1000.0, kToleranceM) << e["et"];
    EXPECT_NEAR(r.tau_down_s, e["tau_down_s"].get<double>(), kToleranceM / kSpeedOfLight_m_s);
  });
}

// reference.json's tau_up_s is the geometric distance from the intercept to the spacecraft at
// the intercept epoch over c (the toolkit's state at t_i, no light time): reconstructed from the
// kernels it agrees to 1e-17 s. The spec's up leg, |L(t_d) - S(t_i)| = c (t_d - t_i), also has the
// spacecraft's motion during the leg (2.4 us at ~24 km/s: 3-18 mm of light travel here; without
// it the co-moving invariance of spec section 3 fails). So the toolkit's leg is checked as it
// is, and the model's leg and round trip against it with that motion added in closed form:
// |D + V tau| = c tau for the spacecraft's SSB velocity V, exact for straight-line motion.
TEST(SpiceSincpt, RoundTripRangeMatchesToolkitXcnSWithTheSpacecraftMovingOnTheUpLeg) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  for_each_xcn_shot([&](const nlohmann::json& e, const RangeResult& r) {
    const double et = e["et"];
    // t_i as one double is rounded by 1e-7 s: the relative vectors move by under 1e-8 m in it.
    const double t_i = et + r.tau_down_s;
    const StateResult sc = k.state(-64, 2101955, t_i), body = k.state(2101955, 0, t_i);
    const RotationResult R_N_from_B = k.rotation("XCAL_BENNU_FIXED", "J2000", t_i);
    ASSERT_TRUE(sc.ok() && body.ok() && R_N_from_B.ok());
    const Eigen::Vector3d spoint_B(e["spoint_km"][0].get<double>(), e["spoint_km"][1].get<double>(),
                                   e["spoint_km"][2].get<double>());
    const Eigen::Vector3d D = sc.position_m - R_N_from_B.R_to_from * (1000.0 * spoint_B);
    const double tau_up_ref = e["tau_up_s"].get<double>();
    EXPECT_NEAR(D.norm() / kSpeedOfLight_m_s, tau_up_ref, 1e-15) << et;  // the toolkit's leg
    // (c^2 - V^2) tau^2 - 2 (D.V) tau - D^2 = 0, positive root.
    const Eigen::Vector3d V = body.velocity_m_s + sc.velocity_m_s;
    const double a = kSpeedOfLight_m_s * kSpeedOfLight_m_s - V.squaredNorm(), h = D.dot(V);
    const double tau_up = (h + std::sqrt(h * h + a * D.squaredNorm())) / a;
    EXPECT_GT(std::abs(tau_up - tau_up_ref) * kSpeedOfLight_m_s, 2e-3) << et;  // it matters
    EXPECT_NEAR(r.tau_up_s, tau_up, 1e-3 / kSpeedOfLight_m_s) << et;
    const double round_trip_m = 0.5 * kSpeedOfLight_m_s * (e["tau_down_s"].get<double>() + tau_up);
    EXPECT_NEAR(r.range_m, round_trip_m, kToleranceM) << et;
  });
}

// The reception cases, NONE and CN+S: the surface point seen from the spacecraft at et along
// dvec, with light leaving it at et - lt. Solved with xcal's pieces (kernel states and frames,
// lidar::aberrate, the plates): the apparent direction in N de-aberrated with the spacecraft's
// SSB velocity (aberrate with -V inverts it to O(v^2 / c^2), 4 um at 700 m), a ray from the
// spacecraft in the body frame at et - lt (the body moved back by V_b lt), iterated on lt.
void check_reception_intercepts(const std::string& abcorr) {
  const KernelSet& k = test_kernels();
  ASSERT_FALSE(k.dsk_models().empty());
  const PlateSurface surface(k.dsk_models().front());
  const bool corrected = abcorr == "CN+S";
  int n = 0;
  for (const auto& e : reference()["sincpt"]) {
    if (e["abcorr"] != abcorr) continue;
    const double et = e["et"];
    const StateResult sc = k.state(-64, 2101955, et), body = k.state(2101955, 0, et);
    const RotationResult R_N_from_L = k.rotation("XCAL_ORX_GNCL1", "J2000", et);
    ASSERT_TRUE(sc.ok() && body.ok() && R_N_from_L.ok());
    const Eigen::Vector3d apparent_N =
        R_N_from_L.R_to_from *
        Eigen::Vector3d(e["dvec"][0], e["dvec"][1], e["dvec"][2]).normalized();
    const Eigen::Vector3d V_sc = body.velocity_m_s + sc.velocity_m_s;
    const Eigen::Vector3d w_N =
        corrected ? aberrate(apparent_N, -V_sc, lidar::Aberration::kNewtonian) : apparent_N;
    double lt_s = 0.0;
    SurfaceHit hit;
    Eigen::Matrix3d R_B_from_N = Eigen::Matrix3d::Identity();
    for (int it = 0; it < (corrected ? 6 : 1); ++it) {
      const RotationResult R = k.rotation("J2000", "XCAL_BENNU_FIXED", et - lt_s);
      ASSERT_TRUE(R.ok());
      R_B_from_N = R.R_to_from;
      const Eigen::Vector3d origin_B = R_B_from_N * (sc.position_m + body.velocity_m_s * lt_s);
      ASSERT_TRUE(surface.intersect(origin_B, R_B_from_N * w_N, &hit)) << et;
      if (corrected) lt_s = hit.distance_m / kSpeedOfLight_m_s;
    }
    for (int c = 0; c < 3; ++c) {
      EXPECT_NEAR(hit.point_A[c], e["spoint_km"][c].get<double>() * 1000.0, kToleranceM) << et;
      // srfvec: the apparent vector (direction dvec, length c lt), body frame at et - lt.
      const Eigen::Vector3d srfvec_B = R_B_from_N * (apparent_N * hit.distance_m);
      EXPECT_NEAR(srfvec_B[c], e["srfvec_km"][c].get<double>() * 1000.0, kToleranceM) << et;
    }
    ++n;
  }
  EXPECT_EQ(n, 6);
}

TEST(SpiceSincpt, GeometricInterceptMatchesToolkitNone) {
  XCAL_REQUIRE_SPICE_DATA();
  check_reception_intercepts("NONE");
}

TEST(SpiceSincpt, ReceptionInterceptMatchesToolkitCnS) {
  XCAL_REQUIRE_SPICE_DATA();
  check_reception_intercepts("CN+S");
}

}  // namespace
}  // namespace xcal::lidar::spice
