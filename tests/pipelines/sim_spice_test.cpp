// `xcal simulate --spice`'s kernels (pipelines/sim_spice.hpp) read back through the SPICE reader
// (itself checked against the NAIF toolkit in tests/lidar/spice_*): states, pointing, mountings
// and the body's rotation equal the tables they were written from.
#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <random>

#include "lidar/frames.hpp"
#include "lidar/spice/kernel_set.hpp"
#include "pipelines/sim_spice.hpp"

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;

constexpr double kT0_s = 6.2e8;
constexpr double kSpan_s = 3600.0;

// A spacecraft on a 1 km circle about a body that moves at 28 km/s, turning to keep +Z on the
// body: smooth tables of the simulator's kind.
struct Tables {
  std::vector<lidar::StateSample> body, sc;
  std::vector<lidar::AttitudeSample> attitude;
};

Tables make_tables() {
  Tables t;
  const double w = 2.0 * M_PI / 5400.0;
  for (double s = 0.0; s <= kSpan_s; s += 60.0) {
    t.body.push_back({kT0_s + s, Eigen::Vector3d(1.5e11 + 28e3 * s, 2e10, -3e9),
                      Eigen::Vector3d(28e3, 0.0, 0.0)});
  }
  for (double s = 0.0; s <= kSpan_s; s += 10.0) {
    const double a = w * s;
    t.sc.push_back({kT0_s + s, 1000.0 * Eigen::Vector3d(std::cos(a), std::sin(a), 0.1),
                    1000.0 * w * Eigen::Vector3d(-std::sin(a), std::cos(a), 0.0)});
  }
  for (double s = 0.0; s <= kSpan_s; s += 1.0) {
    const Eigen::Quaterniond q(Eigen::AngleAxisd(w * s, Eigen::Vector3d::UnitZ()) *
                               Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 1, 0).normalized()));
    t.attitude.push_back({kT0_s + s, Eigen::Vector4d(q.w(), q.x(), q.y(), q.z())});
  }
  return t;
}

lidar::Campaign make_campaign() {
  lidar::Campaign c;
  c.body.name = "Bennu";
  c.body.rotation.pole_ra_deg = 86.6388;
  c.body.rotation.pole_dec_deg = -65.1086;
  c.body.rotation.pm_w0_deg = 89.6456;
  c.body.rotation.pm_rate_deg_day = 2010.489449;
  c.body.rotation.pole_ra_rate_deg_cy = -0.01;
  lidar::InstrumentConfig gnc;
  gnc.name = "GNC-1";
  const Eigen::Quaterniond m(Eigen::AngleAxisd(0.01, Eigen::Vector3d(0.3, -1, 0.2).normalized()));
  gnc.mount_q_L_to_S = Eigen::Vector4d(m.w(), m.x(), m.y(), m.z());
  c.instruments.push_back(gnc);
  return c;
}

TEST(SimSpice, KernelsReadBackAsTheTablesTheyWereWrittenFrom) {
  const fs::path dir = fs::temp_directory_path() / ("xcal_sim_spice_" + std::to_string(getpid()));
  const Tables t = make_tables();
  lidar::Campaign c = make_campaign();
  std::uint64_t bytes = 0;
  write_spice_geometry(t.body, t.sc, t.attitude, dir.string(), &c, &bytes);
  EXPECT_GT(bytes, 0u);
  ASSERT_EQ(c.spice_kernels.size(), 1u);  // the meta-kernel
  EXPECT_EQ(c.body.spice_id, 2101955);
  EXPECT_EQ(c.spacecraft.spice_id, -64);
  ASSERT_TRUE(c.instruments[0].spice_frame);

  lidar::spice::KernelSet k;
  k.load(c.spice_kernels.front());
  EXPECT_EQ(k.loaded_files().size(), 7u);
  EXPECT_TRUE(k.leap_seconds().from_kernel());
  // The LSK holds the built-in table: the same ET for a UTC epoch.
  EXPECT_EQ(k.str2et("2019-07-06T12:00:00"), lidar::spice::LeapSeconds().str2et("2019-07-06T12:00:00"));
  const lidar::EphemerisTable body(t.body), sc(t.sc);
  const lidar::AttitudeTable att(t.attitude);
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> when(0.0, kSpan_s);
  for (int i = 0; i < 200; ++i) {
    const double et = kT0_s + when(rng);
    const lidar::spice::StateResult s = k.state(-64, 2101955, et);
    ASSERT_TRUE(s.ok()) << s.message;
    // km in the file: the conversion's rounding only.
    EXPECT_LT((s.position_m - sc.state(et).position_m).norm(), 1e-9);
    EXPECT_LT((s.velocity_m_s - sc.state(et).velocity_m_s).norm(), 1e-12);
    const lidar::spice::StateResult b = k.state(2101955, 0, et);
    ASSERT_TRUE(b.ok()) << b.message;
    EXPECT_LT((b.position_m - body.state(et).position_m).norm(), 1e-4);  // 1.5e11 m in km
    const lidar::spice::RotationResult r = k.rotation(*c.spacecraft.spice_frame, "J2000", et);
    ASSERT_TRUE(r.ok()) << r.message;
    EXPECT_LT(Eigen::AngleAxisd(Eigen::Matrix3d(r.R_to_from.transpose() * att.R_N_from_S(et)))
                  .angle(),
              1e-11);
    const lidar::spice::RotationResult pck = k.rotation("J2000", *c.body.spice_frame, et);
    EXPECT_LT((pck.R_to_from - lidar::T_B_from_N(c.body.rotation, et)).cwiseAbs().maxCoeff(),
              1e-9);
  }
  const lidar::spice::RotationResult mount =
      k.rotation(*c.instruments[0].spice_frame, *c.spacecraft.spice_frame, kT0_s + 10.0);
  ASSERT_TRUE(mount.ok()) << mount.message;
  EXPECT_LT((mount.R_to_from - lidar::rotation_from_wxyz(c.instruments[0].mount_q_L_to_S))
                .cwiseAbs()
                .maxCoeff(),
            1e-14);
  // Outside the tables the kernels have nothing either.
  EXPECT_FALSE(k.state(-64, 2101955, kT0_s + kSpan_s + 1.0).ok());
  EXPECT_FALSE(k.rotation(*c.spacecraft.spice_frame, "J2000", kT0_s - 1.0).ok());
  fs::remove_all(dir);
}

}  // namespace
}  // namespace xcal::pipelines
