// A campaign whose geometry comes from SPICE kernels (campaign.toml [spice], spice_id,
// spice_frame): the world's tables and mountings against the NAIF toolkit's own answers in the
// shared reference.json, CK gaps as no_pointing, and the rules of the file (a table key with the
// SPICE key that replaces it, SPICE keys without kernels, unknown frames and ids).
#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>
#include <string>

#include "lidar/campaign.hpp"
#include "lidar/errors.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/world.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar {
namespace {

namespace fs = std::filesystem;
using spice::testing::kernel;
using spice::testing::reference;

fs::path scratch() {
  const fs::path d = fs::temp_directory_path() / ("xcal_spice_campaign_" + std::to_string(getpid()));
  fs::create_directories(d);
  return d;
}

struct Keys {
  std::string spice = "[spice]\nkernels = [\"" + kernel("xcal_test.tm") + "\"]\n";
  std::string body = "spice_id = 2101955\nspice_frame = \"XCAL_BENNU_FIXED\"\n";
  std::string spacecraft = "spice_id = -64\nspice_frame = \"XCAL_ORX_SPACECRAFT\"\n";
  std::string gnc = "spice_frame = \"XCAL_ORX_GNCL2\"\n";
};

// A campaign folder with empty scan files (only their existence is checked on reading).
std::string write_campaign_file(const std::string& name, const Keys& k) {
  const fs::path dir = scratch() / name;
  fs::create_directories(dir);
  std::ofstream(dir / "frames.h5") << "";
  std::ofstream(dir / "ola.dat") << "";
  std::ofstream out(dir / "campaign.toml");
  out << "[campaign]\nname = \"spice\"\n\n"
      << k.spice << "\n[body]\nname = \"Bennu\"\n"
      << k.body << "\n[[body.dtm]]\npath = \"" << kernel("xcal_test.bds") << "\"\n\n"
      << "[spacecraft]\n"
      << k.spacecraft << "\n[[instrument]]\nname = \"OLA\"\nkind = \"scanning\"\n"
      << "spice_frame = \"XCAL_ORX_OLA_SCAN\"\nlever_arm_m = [0.0, 0.0, 0.0]\n\n"
      << "[[instrument]]\nname = \"GNC-2\"\nkind = \"flash\"\n"
      << k.gnc << "lever_arm_m = [0.5, 0.8, 1.2]\narray_px = [32, 32]\n"
      << "principal_point_px = [15.5, 15.5]\nifov_mrad = 0.818\nintensity_threshold_dn = 500\n\n"
      << "[[scan]]\nid = \"OLA-1\"\ninstrument = \"OLA\"\nl2 = [\"ola.dat\"]\n\n"
      << "[[scan]]\nid = \"GNC-2-1\"\ninstrument = \"GNC-2\"\nframes = \"frames.h5\"\n";
  return (dir / "campaign.toml").string();
}

Eigen::Matrix3d row_major(const nlohmann::json& v) {
  Eigen::Matrix3d m;
  for (int i = 0; i < 9; ++i) m(i / 3, i % 3) = v[i].get<double>();
  return m;
}

double angle_between(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return Eigen::AngleAxisd(Eigen::Matrix3d(a.transpose() * b)).angle();
}

// Resampling tolerance (SpiceTableOptions' 0.1 mm plus the rounding of SSB positions).
constexpr double kPositionTolerance_m = 2e-4;
// The derivative of a Hermite interpolant that agrees to 0.1 mm over <= 60 s intervals.
constexpr double kVelocityTolerance_m_s = 2e-5;
constexpr double kRotationTolerance_rad = 1e-11;
// The PCK's prime meridian (~1e7 deg) in two orders of evaluation.
constexpr double kBodyRotationTolerance_rad = 1e-9;

TEST(SpiceCampaign, WorldTablesMatchToolkitStatesAndRotations) {
  XCAL_REQUIRE_SPICE_DATA();
  const Campaign c = load_campaign(write_campaign_file("good", Keys{}));
  ASSERT_TRUE(c.kernels);
  const World w = load_world(c);
  int states = 0, rotations = 0;
  for (const auto& e : reference()["spkgeo"]) {
    if (e["frame"] != "J2000") continue;
    const int target = e["target"], observer = e["observer"];
    const double et = e["et"];
    const EphemerisTable* table = nullptr;
    if (target == -64 && observer == 2101955) table = &w.spacecraft.ephemeris_body;
    if (target == 2101955 && observer == 0) table = &w.body.ephemeris_ssb;
    if (!table || !table->covers(et) || !w.spacecraft.attitude.covers(et)) continue;
    const State s = table->state(et);
    for (int i = 0; i < 3; ++i) {
      EXPECT_NEAR(s.position_m[i], 1e3 * e["state_km"][i].get<double>(), kPositionTolerance_m)
          << target << " wrt " << observer << " at " << et;
      EXPECT_NEAR(s.velocity_m_s[i], 1e3 * e["state_km"][i + 3].get<double>(),
                  kVelocityTolerance_m_s);
    }
    ++states;
  }
  const InstrumentGeometry gnc2 = instrument_geometry(c.instrument("GNC-2"));
  const InstrumentGeometry ola = instrument_geometry(c.instrument("OLA"));
  for (const auto& e : reference()["pxform"]) {
    const std::string from = e["from"], to = e["to"];
    const double et = e["et"];
    const Eigen::Matrix3d expected = row_major(e["rotation_row_major"]);
    if (from == "XCAL_ORX_SPACECRAFT" && to == "J2000" && w.spacecraft.attitude.covers(et)) {
      EXPECT_LT(angle_between(w.spacecraft.attitude.R_N_from_S(et), expected),
                kRotationTolerance_rad)
          << "attitude at " << et;
      ++rotations;
    } else if (from == "J2000" && to == "XCAL_BENNU_FIXED") {
      EXPECT_LT((T_B_from_N(w.body.rotation, et) - expected).cwiseAbs().maxCoeff(),
                kBodyRotationTolerance_rad)
          << "body at " << et;
      ++rotations;
    } else if (from == "XCAL_ORX_GNCL2" && to == "XCAL_ORX_SPACECRAFT") {
      EXPECT_LT(angle_between(gnc2.R_S_from_L, expected), kRotationTolerance_rad);
      ++rotations;
    } else if (from == "XCAL_ORX_OLA_SCAN" && to == "XCAL_ORX_SPACECRAFT") {
      EXPECT_LT(angle_between(ola.R_S_from_L, expected), kRotationTolerance_rad);
      ++rotations;
    }
  }
  EXPECT_GE(states, 12);
  EXPECT_GE(rotations, 18);
  EXPECT_EQ(w.spacecraft.attitude_uncovered, ShotStatus::kNoPointing);
}

TEST(SpiceCampaign, ShotInCkGapIsRejectedAsNoPointing) {
  XCAL_REQUIRE_SPICE_DATA();
  const Campaign c = load_campaign(write_campaign_file("gap", Keys{}));
  const World w = load_world(c);
  const double gap_et = reference()["ck_gap"]["et"];
  EXPECT_FALSE(w.spacecraft.attitude.covers(gap_et));
  const InstrumentGeometry g = instrument_geometry(c.instrument("GNC-2"));
  const Eigen::Vector3d los = Eigen::Vector3d::UnitZ();
  EXPECT_EQ(project_range(w, g, gap_et, los, 800.0).status, ShotStatus::kNoPointing);
  // Two minutes before the gap the pointing is there: the shot is modelled.
  EXPECT_EQ(project_range(w, g, gap_et - 120.0, los, 800.0).status, ShotStatus::kValid);
  // Past the CK's end the SPK goes on for a day: no pointing, not outside the ephemeris.
  const double after = w.spacecraft.attitude.t_end_s() + 3600.0;
  ASSERT_TRUE(w.spacecraft.ephemeris_body.covers(after));
  EXPECT_EQ(project_range(w, g, after, los, 800.0).status, ShotStatus::kNoPointing);
}

TEST(SpiceCampaign, WriteThenLoadKeepsTheSpiceKeys) {
  XCAL_REQUIRE_SPICE_DATA();
  const Campaign c = load_campaign(write_campaign_file("round", Keys{}));
  const std::string copy = (scratch() / "round" / "copy.toml").string();
  write_campaign(copy, c);
  const Campaign d = load_campaign(copy);
  EXPECT_EQ(d.spice_kernels, c.spice_kernels);
  EXPECT_EQ(d.body.spice_id, c.body.spice_id);
  EXPECT_EQ(d.body.spice_frame, c.body.spice_frame);
  EXPECT_EQ(d.spacecraft.spice_id, c.spacecraft.spice_id);
  EXPECT_EQ(d.spacecraft.spice_frame, c.spacecraft.spice_frame);
  EXPECT_EQ(d.instrument("GNC-2").spice_frame, c.instrument("GNC-2").spice_frame);
  EXPECT_EQ(d.instrument("GNC-2").mount_q_L_to_S, c.instrument("GNC-2").mount_q_L_to_S);
  EXPECT_EQ(d.body.rotation.pm_accel_deg_day2, 1.815e-6);
}

struct BadSpiceCase {
  const char* name;
  Keys keys;
  const char* expect_1;
  const char* expect_2;
};

class BadSpiceCampaign : public ::testing::TestWithParam<BadSpiceCase> {};

TEST_P(BadSpiceCampaign, NamesTheKeysAndLine) {
  XCAL_REQUIRE_SPICE_DATA();
  const BadSpiceCase& b = GetParam();
  const std::string path = write_campaign_file(b.name, b.keys);
  try {
    load_campaign(path);
    FAIL() << "accepted";
  } catch (const InputError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(path), std::string::npos) << what;
    EXPECT_NE(what.find("(line "), std::string::npos) << what;
    EXPECT_NE(what.find(b.expect_1), std::string::npos) << what;
    EXPECT_NE(what.find(b.expect_2), std::string::npos) << what;
  }
}

Keys with(void (*change)(Keys*)) {
  Keys k;
  change(&k);
  return k;
}

INSTANTIATE_TEST_SUITE_P(
    Cases, BadSpiceCampaign,
    ::testing::Values(
        BadSpiceCase{"both", with([](Keys* k) { k->body += "ephemeris = \"frames.h5\"\n"; }),
                     "body.ephemeris", "body.spice_id"},
        BadSpiceCase{"nokernels", with([](Keys* k) { k->spice = ""; }), "body.spice_id",
                     "[spice]"},
        BadSpiceCase{"noframe",
                     with([](Keys* k) { k->gnc = "spice_frame = \"XCAL_NO_SUCH_FRAME\"\n"; }),
                     "instrument[1].spice_frame", "XCAL_NO_SUCH_FRAME"},
        BadSpiceCase{"nospk",
                     with([](Keys* k) {
                       k->spacecraft = "spice_id = -77\nspice_frame = \"XCAL_ORX_SPACECRAFT\"\n";
                     }),
                     "spacecraft.spice_id", "-77"},
        BadSpiceCase{"notpck",
                     with([](Keys* k) {
                       k->body = "spice_id = 2101955\nspice_frame = \"XCAL_ORX_GNCL1\"\n";
                     }),
                     "body.spice_frame", "PCK"},
        BadSpiceCase{"mountboth",
                     with([](Keys* k) { k->gnc += "mount_q_L_to_S = [1.0, 0.0, 0.0, 0.0]\n"; }),
                     "instrument[1].mount_q_L_to_S", "instrument[1].spice_frame"}),
    [](const ::testing::TestParamInfo<BadSpiceCase>& i) { return std::string(i.param.name); });

}  // namespace
}  // namespace xcal::lidar
