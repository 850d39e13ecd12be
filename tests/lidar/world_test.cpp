// The geometry bundle: a campaign's tables and body parameters land in the World unchanged, and
// an instrument's a-priori geometry is converted with the spec's conventions.
#include "lidar/world.hpp"

#include <gtest/gtest.h>

#include <filesystem>

#include "lidar/errors.hpp"
#include "lidar/frames.hpp"

namespace xcal::lidar {
namespace {

TEST(InstrumentGeometry, ConvertsMountLeverArmBiasAndBoresight) {
  InstrumentConfig c;
  // 90 deg about +Z: L's +X lies along S's +Y.
  c.mount_q_L_to_S = Eigen::Vector4d(std::sqrt(0.5), 0.0, 0.0, std::sqrt(0.5));
  c.lever_arm_m = Eigen::Vector3d(-0.6, 0.3, 1.5);
  c.range_bias_m = 0.25;
  c.boresight_mdeg = Eigen::Vector2d(4.1, -2.7);
  c.clock.b = 1e-7;
  const InstrumentGeometry g = instrument_geometry(c);
  EXPECT_LT((g.R_S_from_L * Eigen::Vector3d::UnitX() - Eigen::Vector3d::UnitY()).norm(), 1e-15);
  EXPECT_LT((g.R_S_from_L * Eigen::Vector3d::UnitZ() - Eigen::Vector3d::UnitZ()).norm(), 1e-15);
  EXPECT_EQ(g.lever_arm_S_m, c.lever_arm_m);
  EXPECT_EQ(g.range_bias_m, 0.25);
  EXPECT_EQ(g.clock.b, 1e-7);
  EXPECT_NEAR(g.boresight_rad.x(), 4.1e-3 * kPi / 180.0, 1e-18);
  EXPECT_NEAR(g.boresight_rad.y(), -2.7e-3 * kPi / 180.0, 1e-18);
}

TEST(LoadWorld, ReadsTheCampaignTablesAndBodyParameters) {
  const std::filesystem::path dir = std::filesystem::path(testing::TempDir()) / "xcal_world_test";
  std::filesystem::create_directories(dir);
  const double t0 = 6.2e8;
  const Eigen::Vector3d p0(1.2e11, -8.0e10, -3.5e10), v(-1.5e4, 2.2e4, 8.0e3);
  write_ephemeris_csv((dir / "body.csv").string(), {{t0, p0, v}, {t0 + 60.0, p0 + 60.0 * v, v}});
  write_ephemeris_csv((dir / "sc.csv").string(),
                      {{t0, {900.0, 10.0, -5.0}, {0.1, 0.0, 0.0}},
                       {t0 + 60.0, {906.0, 10.0, -5.0}, {0.1, 0.0, 0.0}}});
  const Eigen::Vector4d q = Eigen::Vector4d(0.9, 0.1, -0.3, 0.2).normalized();
  write_attitude_csv((dir / "att.csv").string(), {{t0, q}, {t0 + 60.0, q}});
  Campaign c;
  c.body.ephemeris_path = (dir / "body.csv").string();
  c.body.rotation.pole_ra_deg = 86.6388;
  c.body.rotation.pm_rate_deg_day = 2010.489449;
  c.body.shape_frame_ypr_mdeg = Eigen::Vector3d(0.0, 24.7, -5.2);
  c.body.cf_offset_m = Eigen::Vector3d(1.0, 2.0, 3.0);
  c.body.shape_scale = 1.01;
  c.spacecraft.ephemeris_path = (dir / "sc.csv").string();
  c.spacecraft.attitude_path = (dir / "att.csv").string();
  const World w = load_world(c);
  EXPECT_EQ(w.body.rotation.pole_ra_deg, 86.6388);
  EXPECT_EQ(w.body.rotation.pm_rate_deg_day, 2010.489449);
  EXPECT_LT((w.body.T_A_from_B - T_A_from_B(c.body.shape_frame_ypr_mdeg)).norm(), 1e-15);
  EXPECT_EQ(w.body.cf_offset_B_m, c.body.cf_offset_m);
  EXPECT_EQ(w.body.shape_scale, 1.01);
  // The 17-digit CSV round trip is exact.
  EXPECT_EQ(w.body.ephemeris_ssb.state(t0).position_m, p0);
  EXPECT_LT((w.body.ephemeris_ssb.displacement(t0, 0.0, 30.0) - 30.0 * v).norm(), 1e-6);
  EXPECT_LT(
      (w.spacecraft.ephemeris_body.state(t0, 30.0).position_m - Eigen::Vector3d(903.0, 10.0, -5.0))
          .norm(),
      1e-9);
  EXPECT_LT((w.spacecraft.attitude.R_N_from_S(t0, 10.0) - rotation_from_wxyz(q)).norm(), 1e-12);
  // A missing table is an input error naming the file.
  c.spacecraft.attitude_path = (dir / "missing.csv").string();
  try {
    load_world(c);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.csv"), std::string::npos);
  }
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace xcal::lidar
