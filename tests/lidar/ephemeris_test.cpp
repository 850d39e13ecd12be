// Tests of the Hermite ephemeris and slerp attitude tables (lidar/ephemeris.hpp) against exact
// cubics and two-body (Kepler) orbits, the (t, dt) precision contract and the CSV readers.
#include "lidar/ephemeris.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"

namespace xcal::lidar {
namespace {

constexpr double kGmSun_m3_s2 = 1.32712440018e20;
constexpr double kGmBennu_m3_s2 = 4.9;
constexpr double kAu_m = 1.495978707e11;
constexpr double kInterpolationTolerance_m = 1e-4;  // 0.1 mm
constexpr double kDisplacementTolerance_m = 1e-9;

// Two-body orbit about a fixed focus: a, e, orientation, mean anomaly at t0.
struct Kepler {
  double gm, a, e, mean_anomaly0, t0;
  Eigen::Matrix3d R_N_from_perifocal;

  double n() const { return std::sqrt(gm / (a * a * a)); }
  // State at t0 + dt (dt kept apart from t0 so that the truth has no epoch rounding).
  State at(double dt) const {
    const double m = mean_anomaly0 + n() * dt;
    double E = m;
    for (int i = 0; i < 50; ++i) E -= (E - e * std::sin(E) - m) / (1 - e * std::cos(E));
    const double b = a * std::sqrt(1 - e * e);
    const double e_dot = n() / (1 - e * std::cos(E));
    State s;
    s.position_m = R_N_from_perifocal * Eigen::Vector3d(a * (std::cos(E) - e), b * std::sin(E), 0);
    s.velocity_m_s =
        R_N_from_perifocal * Eigen::Vector3d(-a * std::sin(E) * e_dot, b * std::cos(E) * e_dot, 0);
    return s;
  }
  Eigen::Vector3d acceleration(double dt) const {
    const Eigen::Vector3d r = at(dt).position_m;
    return -gm * r / std::pow(r.norm(), 3);
  }
};

Kepler bennu_about_sun() {
  return {kGmSun_m3_s2, 1.126 * kAu_m,
          0.2037,       1.3,
          6.15e8,       R3(-2.06 * kDegToRad) * R1(-6.03 * kDegToRad) * R3(-66.2 * kDegToRad)};
}

Kepler sc_about_bennu() { return {kGmBennu_m3_s2, 1000.0, 0.05, 0.4, 6.15e8, R1(-1.4) * R3(0.3)}; }

EphemerisTable sample(const Kepler& k, double step_s, int n) {
  std::vector<StateSample> samples;
  for (int i = 0; i < n; ++i) {
    const State s = k.at(step_s * i);
    samples.push_back({k.t0 + step_s * i, s.position_m, s.velocity_m_s});
  }
  return EphemerisTable(samples);
}

TEST(Ephemeris, HermiteReproducesACubicExactly) {
  // p(t) = c0 + c1 u + c2 u^2 + c3 u^3, u = t - 1000, on uneven knots.
  const Eigen::Vector3d c0(1e3, -2e3, 5e2), c1(3.0, -1.0, 0.5), c2(0.02, 0.01, -0.03),
      c3(-1e-4, 2e-4, 3e-5);
  const auto p = [&](double u) { return Eigen::Vector3d(c0 + u * (c1 + u * (c2 + u * c3))); };
  const auto v = [&](double u) { return Eigen::Vector3d(c1 + u * (2 * c2 + u * 3 * c3)); };
  std::vector<StateSample> samples;
  for (double u : {0.0, 7.0, 11.5, 30.0, 31.0, 60.0}) samples.push_back({1000 + u, p(u), v(u)});
  const EphemerisTable table(samples);
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> pick(0.0, 60.0);
  for (int i = 0; i < 500; ++i) {
    const double u = pick(rng);
    const State s = table.state(1000.0, u);
    EXPECT_NEAR((s.position_m - p(u)).norm(), 0.0, 1e-9 * p(u).norm());
    EXPECT_NEAR((s.velocity_m_s - v(u)).norm(), 0.0, 1e-9 * v(u).norm());
  }
  EXPECT_EQ(table.t_begin_s(), 1000.0);
  EXPECT_EQ(table.t_end_s(), 1060.0);
}

TEST(Ephemeris, HeliocentricKeplerOrbitInterpolatesBelowATenthOfAMillimetre) {
  const Kepler k = bennu_about_sun();
  const EphemerisTable table = sample(k, 60.0, 60);
  double worst_m = 0.0, worst_v = 0.0;
  for (int i = 0; i + 1 < 60; ++i) {
    const double dt = 60.0 * i + 30.0;  // midpoints: the Hermite error is largest there
    const State truth = k.at(dt);
    const State s = table.state(k.t0, dt);
    worst_m = std::max(worst_m, (s.position_m - truth.position_m).norm());
    worst_v = std::max(worst_v, (s.velocity_m_s - truth.velocity_m_s).norm());
  }
  EXPECT_LT(worst_m, kInterpolationTolerance_m);
  // The samples' positions are doubles near 1.7e11 m (3e-5 m resolution): their rounding enters
  // the interpolant's derivative as (3e-5 m / 60 s) * O(1), about 1e-6 m/s (4e-12 m over a
  // light time).
  EXPECT_LT(worst_v, 5e-6);  // m/s
}

TEST(Ephemeris, SpacecraftKeplerOrbitInterpolatesBelowATenthOfAMillimetre) {
  const Kepler k = sc_about_bennu();
  const EphemerisTable table = sample(k, 10.0, 200);
  for (int i = 0; i + 1 < 200; ++i) {
    const double dt = 10.0 * i + 5.0;
    const State truth = k.at(dt);
    const State s = table.state(k.t0 + 10.0 * i, 5.0);
    EXPECT_LT((s.position_m - truth.position_m).norm(), kInterpolationTolerance_m) << i;
    EXPECT_LT((s.velocity_m_s - truth.velocity_m_s).norm(), 1e-8) << i;
  }
}

TEST(Ephemeris, DisplacementOverALightTimeKeepsFullPrecisionAtSsbDistance) {
  const Kepler k = bennu_about_sun();
  const EphemerisTable table = sample(k, 60.0, 20);
  const double tau = 2.3e-6;
  for (double offset : {17.3, 59.9999995, 120.0, 300.25}) {
    const double t = k.t0 + offset;  // an absolute epoch, as the models pass it
    const double dt_true = t - k.t0;
    const Eigen::Vector3d expected =
        k.at(dt_true).velocity_m_s * tau + 0.5 * k.acceleration(dt_true) * tau * tau;
    const Eigen::Vector3d d = table.displacement(t, 0.0, tau);
    EXPECT_NEAR((d - expected).norm(), 0.0, kDisplacementTolerance_m) << offset;
    // Offsets on either side of t, and antisymmetry.
    const Eigen::Vector3d d2 = table.displacement(t, -tau, tau);
    EXPECT_NEAR((d2 - 2.0 * k.at(dt_true).velocity_m_s * tau).norm(), 0.0,
                kDisplacementTolerance_m);
    EXPECT_EQ(table.displacement(t, tau, 0.0), (-d).eval());
  }
  // Across a knot (t just before sample 1, t + tau after it).
  const double t_knot = k.t0 + 60.0;
  const double t = t_knot - 1e-6;
  const Eigen::Vector3d d = table.displacement(t, 0.0, tau);
  EXPECT_NEAR((d - k.at(60.0).velocity_m_s * tau).norm(), 0.0, kDisplacementTolerance_m);
}

TEST(Ephemeris, DisplacementAcrossManyIntervalsIsAdditive) {
  const Kepler k = bennu_about_sun();
  const EphemerisTable table = sample(k, 60.0, 20);
  const double t = k.t0 + 400.0;
  const Eigen::Vector3d ab = table.displacement(t, -250.0, 10.0);
  const Eigen::Vector3d bc = table.displacement(t, 10.0, 500.0);
  const Eigen::Vector3d ac = table.displacement(t, -250.0, 500.0);
  EXPECT_NEAR((ab + bc - ac).norm(), 0.0, 1e-8);  // 2e7 m spans: 1e-15 relative
  // Against the difference of absolute positions (which carries 3e-5 m rounding).
  const Eigen::Vector3d absolute =
      table.state(t, 500.0).position_m - table.state(t, -250.0).position_m;
  EXPECT_NEAR((ac - absolute).norm(), 0.0, 1e-4);
  // Against the orbit itself.
  EXPECT_NEAR((ac - (k.at(900.0).position_m - k.at(150.0).position_m)).norm(), 0.0,
              kInterpolationTolerance_m);
}

TEST(Ephemeris, CoversUsesTheSplitEpoch) {
  const Kepler k = sc_about_bennu();
  const EphemerisTable table = sample(k, 10.0, 3);
  EXPECT_TRUE(table.covers(k.t0, 0.0));
  EXPECT_TRUE(table.covers(k.t0 + 20.0, 0.0));
  EXPECT_FALSE(table.covers(k.t0 + 20.0, 1e-6));
  EXPECT_FALSE(table.covers(k.t0, -1e-6));
  EXPECT_TRUE(table.covers(k.t0 + 20.0, -1e-6));
  EXPECT_THROW(table.state(k.t0 + 20.0, 1e-3), std::out_of_range);
  EXPECT_FALSE(EphemerisTable().covers(0.0));
}

TEST(Ephemeris, ConstructorRefusesBadSamples) {
  EXPECT_THROW(EphemerisTable(std::vector<StateSample>{
                   {0.0, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()}}),
               std::invalid_argument);
  EXPECT_THROW(EphemerisTable(std::vector<StateSample>{
                   {1.0, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()},
                   {1.0, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()}}),
               std::invalid_argument);
}

TEST(Attitude, SlerpFollowsTheGreatCircle) {
  // 0 and 90 deg about z: the midpoint is 45 deg, a quarter 22.5 deg.
  const Eigen::Vector4d q0(1, 0, 0, 0);
  const Eigen::Vector4d q1(std::cos(kPi / 4), 0, 0, std::sin(kPi / 4));
  const AttitudeTable table({{100.0, q0}, {110.0, q1}});
  const Eigen::Vector3d x = table.R_N_from_S(100.0, 2.5) * Eigen::Vector3d::UnitX();
  EXPECT_NEAR(std::atan2(x.y(), x.x()), kPi / 8, 1e-14);
  const Eigen::Vector4d mid = table.q_S_to_N(105.0);
  EXPECT_NEAR((mid - Eigen::Vector4d(std::cos(kPi / 8), 0, 0, std::sin(kPi / 8))).norm(), 0.0,
              1e-14);
}

TEST(Attitude, SignContinuityAvoidsTheLongWayRound) {
  // The second sample is the same small rotation written with the other sign: without the
  // flip, slerp would swing through 360 deg minus 10 deg.
  const double a = 10.0 * kDegToRad;
  const Eigen::Vector4d q0(1, 0, 0, 0);
  const Eigen::Vector4d q1_neg(-std::cos(a / 2), -std::sin(a / 2), 0, 0);
  const AttitudeTable table({{0.0, q0}, {1.0, q1_neg}});
  EXPECT_GT(table.samples()[1].q_wxyz[0], 0.0);
  const Eigen::Matrix3d mid = table.R_N_from_S(0.5);
  EXPECT_NEAR(Eigen::AngleAxisd(mid).angle(), a / 2, 1e-12);
  EXPECT_NEAR((mid - Rx(a / 2)).norm(), 0.0, 1e-12);
}

TEST(Attitude, StateCarriesItsIntervalsRateAndNoHintChangesTheAnswer) {
  // 3 rad in 10 s about a tilted axis (0.3 rad/s), then 2 rad back in the next 10 s.
  const Eigen::Vector3d axis = Eigen::Vector3d(0.2, -0.5, 0.8).normalized();
  const auto q_at = [&](double angle) {
    const Eigen::Vector3d v = std::sin(angle / 2) * axis;
    return Eigen::Vector4d(std::cos(angle / 2), v.x(), v.y(), v.z());
  };
  const AttitudeTable table({{100.0, q_at(0.0)}, {110.0, q_at(3.0)}, {120.0, q_at(1.0)}});
  const AttitudeState a = table.state(104.0, 1);
  EXPECT_EQ(a.interval, 0u);
  EXPECT_EQ(a.s_s, 4.0);
  EXPECT_EQ(a.h_s, 10.0);
  EXPECT_TRUE(a.R_N_from_S == table.R_N_from_S(104.0));  // bitwise
  EXPECT_LT((a.omega_S_rad_s - 0.3 * axis).norm(), 1e-15);
  // The rate turns the attitude as slerp does: R(t + dt) = R(t) exp([omega_S dt]x).
  const Eigen::Matrix3d turned =
      a.R_N_from_S * Eigen::AngleAxisd(2.0 * a.omega_S_rad_s.norm(), axis).toRotationMatrix();
  EXPECT_LT((turned - table.R_N_from_S(104.0, 2.0)).norm(), 1e-14);
  EXPECT_LT((table.state(115.0).omega_S_rad_s + 0.2 * axis).norm(), 1e-15);
  EXPECT_THROW(table.state(121.0), std::out_of_range);
  // The interval is that of upper_bound whatever the search starts from.
  for (const std::size_t hint : {std::size_t{0}, std::size_t{1}, std::size_t{7}, SIZE_MAX}) {
    EXPECT_EQ(table.interval(100.0, hint), 0u);
    EXPECT_EQ(table.interval(109.5, hint), 0u);
    EXPECT_EQ(table.interval(110.0, hint), 1u);
    EXPECT_EQ(table.interval(120.0, hint), 1u);
    EXPECT_EQ(table.state(115.0, hint).interval, 1u);
  }
}

TEST(Ephemeris, IntervalIsTheSameFromEveryHint) {
  std::vector<StateSample> samples;
  for (int k = 0; k < 40; ++k)
    samples.push_back({10.0 * k, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()});
  const EphemerisTable table(samples);
  for (const double t : {0.0, 5.0, 10.0, 123.0, 389.0, 390.0}) {
    const std::size_t expected = std::min<std::size_t>(static_cast<std::size_t>(t / 10.0), 38);
    for (const std::size_t hint : {std::size_t{0}, std::size_t{11}, std::size_t{12},
                                   std::size_t{38}, std::size_t{39}, SIZE_MAX}) {
      EXPECT_EQ(table.interval(t, hint), expected) << "t " << t << " hint " << hint;
    }
  }
}

TEST(Attitude, ConstructorNormalisesAndRefusesZero) {
  const AttitudeTable table(
      {{0.0, Eigen::Vector4d(2, 0, 0, 0)}, {1.0, Eigen::Vector4d(1, 0, 0, 0)}});
  EXPECT_EQ(table.samples()[0].q_wxyz, Eigen::Vector4d(1, 0, 0, 0));
  EXPECT_THROW(AttitudeTable({{0.0, Eigen::Vector4d::Zero()}, {1.0, Eigen::Vector4d(1, 0, 0, 0)}}),
               std::invalid_argument);
  EXPECT_FALSE(table.covers(1.0, 1e-9));
}

// --- CSV ---------------------------------------------------------------------------------------

std::string temp_file(const std::string& name, const std::string& text) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    ("xcal_ephemeris_test_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string path = (dir / name).string();
  std::ofstream(path) << text;
  return path;
}

TEST(EphemerisCsv, RoundTripIsExact) {
  const Kepler k = bennu_about_sun();
  const EphemerisTable table = sample(k, 60.0, 5);
  const std::string path = temp_file("round.csv", "");
  write_ephemeris_csv(path, table.samples(), {"Bennu wrt SSB", "test"});
  const EphemerisTable back = read_ephemeris_csv(path);
  ASSERT_EQ(back.samples().size(), table.samples().size());
  for (std::size_t i = 0; i < back.samples().size(); ++i) {
    EXPECT_EQ(back.samples()[i].t_tdb_s, table.samples()[i].t_tdb_s);
    EXPECT_EQ(back.samples()[i].position_m, table.samples()[i].position_m);
    EXPECT_EQ(back.samples()[i].velocity_m_s, table.samples()[i].velocity_m_s);
  }
  std::vector<AttitudeSample> att = {{1.0, Eigen::Vector4d(0.5, 0.5, 0.5, 0.5)},
                                     {2.0, Eigen::Vector4d(std::sqrt(0.5), 0, std::sqrt(0.5), 0)}};
  const std::string apath = temp_file("att.csv", "");
  write_attitude_csv(apath, att);
  const AttitudeTable aback = read_attitude_csv(apath);
  EXPECT_EQ(aback.samples()[1].q_wxyz, att[1].q_wxyz);
}

// Reads `text` as an ephemeris (or attitude) table and returns the InputError's what().
std::string csv_error(const std::string& name, const std::string& text, bool attitude = false) {
  const std::string path = temp_file(name, text);
  try {
    if (attitude) {
      read_attitude_csv(path);
    } else {
      read_ephemeris_csv(path);
    }
  } catch (const InputError& e) {
    EXPECT_EQ(e.path(), path);
    return e.what();
  }
  return "no error";
}

const char* kHeader = "t_tdb_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s\n";

TEST(EphemerisCsv, BadTablesNameFileAndPhysicalLine) {
  const std::string good_row = "1,0,0,0,0,0,0\n";
  // Comments and blank lines count as physical lines.
  std::string e =
      csv_error("nan.csv", std::string("# c\n\n") + kHeader + good_row + "2,0,abc,0,0,0,0\n");
  EXPECT_NE(e.find("nan.csv:line 5:"), std::string::npos) << e;
  EXPECT_NE(e.find("y_m"), std::string::npos) << e;
  e = csv_error("cols.csv", std::string(kHeader) + good_row + "2,0,0,0,0,0\n");
  EXPECT_NE(e.find("cols.csv:line 3:"), std::string::npos) << e;
  EXPECT_NE(e.find("6 columns, expected 7"), std::string::npos) << e;
  e = csv_error("time.csv", std::string(kHeader) + good_row + "3,0,0,0,0,0,0\n3,0,0,0,0,0,0\n");
  EXPECT_NE(e.find("time.csv:line 4:"), std::string::npos) << e;
  EXPECT_NE(e.find("does not increase"), std::string::npos) << e;
  e = csv_error("header.csv", "t,x,y,z,vx,vy,vz\n" + good_row);
  EXPECT_NE(e.find("header.csv:line 1:"), std::string::npos) << e;
  e = csv_error("trail.csv", std::string(kHeader) + good_row + "2,0,0,0,0,0,0x\n");
  EXPECT_NE(e.find("trail.csv:line 3:"), std::string::npos) << e;
  e = csv_error("inf.csv", std::string(kHeader) + good_row + "2,0,0,inf,0,0,0\n");
  EXPECT_NE(e.find("inf.csv:line 3:"), std::string::npos) << e;
  e = csv_error("one.csv", std::string(kHeader) + good_row);
  EXPECT_NE(e.find("at least 2 samples"), std::string::npos) << e;
  e = csv_error("empty.csv", "# nothing\n");
  EXPECT_NE(e.find("no header"), std::string::npos) << e;
  EXPECT_THROW(read_ephemeris_csv("/nonexistent/xcal/eph.csv"), InputError);
}

TEST(AttitudeCsv, NonUnitQuaternionNamesTheLine) {
  const std::string header = "t_tdb_s,qw,qx,qy,qz\n";
  const std::string e =
      csv_error("q.csv", "# q_S_to_N\n" + header + "0,1,0,0,0\n1,1.00001,0,0,0\n", true);
  EXPECT_NE(e.find("q.csv:line 4:"), std::string::npos) << e;
  EXPECT_NE(e.find("norm"), std::string::npos) << e;
  // 1e-7 off is within the 1e-6 tolerance, and CRLF line ends are accepted.
  const std::string path =
      temp_file("ok.csv", "t_tdb_s,qw,qx,qy,qz\r\n0,1.0000001,0,0,0\r\n1,1,0,0,0\r\n");
  EXPECT_NO_THROW(read_attitude_csv(path));
}

}  // namespace
}  // namespace xcal::lidar
