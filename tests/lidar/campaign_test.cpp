// Tests of the campaign reader and writer (lidar/campaign.hpp): every key of the full fixture,
// the defaults of the minimal one, a write/load round trip, and one bad fixture per rule with
// its file, key and line checked.
#include "lidar/campaign.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <utility>

#include "lidar/errors.hpp"
#include "lidar/time.hpp"

namespace xcal::lidar {
namespace {

namespace fs = std::filesystem;

const std::string kFixtures = std::string(XCAL_SOURCE_DIR) + "/fixtures";
const std::string kFull = kFixtures + "/campaign_full";

std::string full_path(const std::string& relative) {
  return (fs::path(kFull) / relative).lexically_normal().string();
}

TEST(Campaign, FullFixtureReadsEveryKey) {
  const Campaign c = load_campaign(kFull + "/campaign.toml");
  EXPECT_EQ(c.name, "full-fixture");
  EXPECT_EQ(fs::path(c.directory), fs::path(kFull).lexically_normal());

  EXPECT_EQ(c.body.name, "Bennu");
  EXPECT_EQ(c.body.ephemeris_path, full_path("ephemeris/body_ssb.csv"));
  EXPECT_EQ(c.body.rotation.pole_ra_deg, 86.6388);
  EXPECT_EQ(c.body.rotation.pole_dec_deg, -65.1086);
  EXPECT_EQ(c.body.rotation.pm_w0_deg, 89.6456);
  EXPECT_EQ(c.body.rotation.pm_rate_deg_day, 2010.489449);
  EXPECT_EQ(c.body.rotation.pole_ra_rate_deg_cy, -0.25);
  EXPECT_EQ(c.body.rotation.pole_dec_rate_deg_cy, 0.125);
  EXPECT_EQ(c.body.shape_frame_ypr_mdeg, Eigen::Vector3d(0.0, 24.7, -5.2));
  EXPECT_EQ(c.body.cf_offset_m, Eigen::Vector3d(0.5, -0.25, 1.0));  // integer accepted
  EXPECT_EQ(c.body.shape_scale, 0.9995);
  ASSERT_EQ(c.body.dtms.size(), 2u);
  EXPECT_EQ(c.body.dtms[0].path, full_path("dtm/tile_gnc1.ply"));
  EXPECT_EQ(c.body.dtms[0].units, "m");
  EXPECT_EQ(c.body.dtms[0].units_to_m, 1.0);
  EXPECT_EQ(c.body.dtms[1].path, full_path("dtm/global.obj"));  // "./dtm/../dtm/" normalised
  EXPECT_EQ(c.body.dtms[1].units, "km");
  EXPECT_EQ(c.body.dtms[1].units_to_m, 1000.0);

  EXPECT_EQ(c.spacecraft.ephemeris_path, full_path("ephemeris/sc_body.csv"));
  EXPECT_EQ(c.spacecraft.attitude_path, full_path("ephemeris/attitude.csv"));

  ASSERT_EQ(c.instruments.size(), 3u);
  const InstrumentConfig& ola = c.instrument("OLA");
  EXPECT_EQ(ola.kind, InstrumentKind::kScanning);
  EXPECT_EQ(ola.mount_q_L_to_S, Eigen::Vector4d(1, 0, 0, 0));
  EXPECT_EQ(ola.lever_arm_m, Eigen::Vector3d(-0.60, 0.30, 1.50));
  EXPECT_EQ(ola.range_bias_m, 0.012);
  EXPECT_EQ(ola.boresight_mdeg, Eigen::Vector2d(1.5, -2.25));
  EXPECT_EQ(ola.clock.a, 1e-12);
  EXPECT_EQ(ola.clock.b, 2e-9);
  EXPECT_EQ(ola.clock.c, 3e-6);
  EXPECT_EQ(ola.clock.t_ref_s, 615686400.0);
  EXPECT_EQ(ola.requirement.fixed_m, 0.05);
  EXPECT_EQ(ola.requirement.fraction_of_range, 0.002);
  EXPECT_EQ(ola.requirement.sigma, 2.0);

  const InstrumentConfig& gnc1 = c.instrument("GNC-1");
  EXPECT_EQ(gnc1.kind, InstrumentKind::kFlash);
  EXPECT_NEAR((gnc1.mount_q_L_to_S - Eigen::Vector4d(std::sqrt(0.5), 0, std::sqrt(0.5), 0)).norm(),
              0.0, 1e-16);
  EXPECT_EQ(gnc1.range_bias_m, 0.0);                        // default
  EXPECT_EQ(gnc1.boresight_mdeg, Eigen::Vector2d::Zero());  // default
  EXPECT_EQ(gnc1.clock.a, 0.0);
  EXPECT_EQ(gnc1.clock.b, 1e-8);
  EXPECT_EQ(gnc1.clock.c, 0.0);
  // Day-of-year UTC string: 2019-187 is 2019-07-06; 615686469.183974 s (see time_test.cpp).
  EXPECT_EQ(gnc1.clock.t_ref_s, utc_to_tdb_s(UtcEpoch{2019, 7, 6, 12, 0, 0.0}));
  EXPECT_NEAR(gnc1.clock.t_ref_s, 615686469.183974019, 2e-7);
  EXPECT_EQ(gnc1.requirement.fixed_m, 0.10);  // defaults
  EXPECT_EQ(gnc1.requirement.fraction_of_range, 0.01);
  EXPECT_EQ(gnc1.requirement.sigma, 3.0);
  EXPECT_EQ(gnc1.array_width_px, 128);
  EXPECT_EQ(gnc1.array_height_px, 128);
  EXPECT_EQ(gnc1.principal_point_px, Eigen::Vector2d(63.5, 63.5));
  EXPECT_DOUBLE_EQ(gnc1.ifov_rad, 0.818e-3);  // mrad / 1000 rounds once
  EXPECT_EQ(gnc1.intensity_threshold_dn, 500.0);

  const InstrumentConfig& gnc2 = c.instrument("GNC-2");
  EXPECT_EQ(gnc2.range_bias_m, -0.3);
  EXPECT_EQ(gnc2.clock.c, -1e-7);
  // A TOML date-time literal in UTC: 2019-07-06T00:00:00Z.
  EXPECT_EQ(gnc2.clock.t_ref_s, utc_to_tdb_s(UtcEpoch{2019, 7, 6, 0, 0, 0.0}));
  EXPECT_EQ(gnc2.array_width_px, 64);
  EXPECT_EQ(gnc2.array_height_px, 32);
  EXPECT_EQ(gnc2.principal_point_px, Eigen::Vector2d(31.5, 15.5));
  EXPECT_DOUBLE_EQ(gnc2.ifov_rad, 0.9e-3);
  EXPECT_EQ(gnc2.intensity_threshold_dn, 250.5);
  EXPECT_THROW(c.instrument("GNC-3"), std::out_of_range);

  ASSERT_EQ(c.scans.size(), 3u);
  EXPECT_EQ(c.scans[0].id, "OLA-01");
  EXPECT_EQ(c.scans[0].instrument, "OLA");
  ASSERT_EQ(c.scans[0].l2_paths.size(), 2u);
  EXPECT_EQ(c.scans[0].l2_paths[0], full_path("lidar/ola_01a.dat"));
  EXPECT_EQ(c.scans[0].l2_paths[1], full_path("lidar/ola_01b.dat"));
  EXPECT_TRUE(c.scans[0].frames_paths.empty());
  EXPECT_EQ(c.scans[1].frames_paths, std::vector<std::string>{full_path("lidar/gnc1_1.h5")});
  ASSERT_TRUE(c.scans[1].telemetry_path.has_value());
  EXPECT_EQ(*c.scans[1].telemetry_path, full_path("lidar/gnc1_1_telemetry.csv"));
  EXPECT_EQ(c.scans[2].frames_paths, std::vector<std::string>{full_path("lidar/gnc2_1.h5")});
  EXPECT_FALSE(c.scans[2].telemetry_path.has_value());
}

TEST(Campaign, MinimalFixtureTakesTheDefaults) {
  const Campaign c = load_campaign(kFull + "/minimal.toml");
  EXPECT_EQ(c.body.rotation.pole_ra_rate_deg_cy, 0.0);
  EXPECT_EQ(c.body.rotation.pole_dec_rate_deg_cy, 0.0);
  EXPECT_EQ(c.body.shape_frame_ypr_mdeg, Eigen::Vector3d::Zero());
  EXPECT_EQ(c.body.cf_offset_m, Eigen::Vector3d::Zero());
  EXPECT_EQ(c.body.shape_scale, 1.0);
  const InstrumentConfig& ola = c.instrument("OLA");
  EXPECT_EQ(ola.range_bias_m, 0.0);
  EXPECT_EQ(ola.boresight_mdeg, Eigen::Vector2d::Zero());
  EXPECT_EQ(ola.clock.a, 0.0);
  EXPECT_EQ(ola.clock.b, 0.0);
  EXPECT_EQ(ola.clock.c, 0.0);
  EXPECT_EQ(ola.clock.t_ref_s, 0.0);
  EXPECT_EQ(ola.requirement.fixed_m, 0.10);
  EXPECT_EQ(ola.requirement.fraction_of_range, 0.01);
  EXPECT_EQ(ola.requirement.sigma, 3.0);
  EXPECT_FALSE(c.scans[1].telemetry_path.has_value());
  EXPECT_EQ(c.spacecraft.attitude_sigma_urad, 0.0);
}

void expect_same(const Campaign& a, const Campaign& b) {
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.body.name, b.body.name);
  EXPECT_EQ(a.body.ephemeris_path, b.body.ephemeris_path);
  EXPECT_EQ(a.body.rotation.pole_ra_deg, b.body.rotation.pole_ra_deg);
  EXPECT_EQ(a.body.rotation.pole_dec_deg, b.body.rotation.pole_dec_deg);
  EXPECT_EQ(a.body.rotation.pm_w0_deg, b.body.rotation.pm_w0_deg);
  EXPECT_EQ(a.body.rotation.pm_rate_deg_day, b.body.rotation.pm_rate_deg_day);
  EXPECT_EQ(a.body.rotation.pole_ra_rate_deg_cy, b.body.rotation.pole_ra_rate_deg_cy);
  EXPECT_EQ(a.body.rotation.pole_dec_rate_deg_cy, b.body.rotation.pole_dec_rate_deg_cy);
  EXPECT_EQ(a.body.shape_frame_ypr_mdeg, b.body.shape_frame_ypr_mdeg);
  EXPECT_EQ(a.body.cf_offset_m, b.body.cf_offset_m);
  EXPECT_EQ(a.body.shape_scale, b.body.shape_scale);
  ASSERT_EQ(a.body.dtms.size(), b.body.dtms.size());
  for (std::size_t i = 0; i < a.body.dtms.size(); ++i) {
    EXPECT_EQ(a.body.dtms[i].path, b.body.dtms[i].path);
    EXPECT_EQ(a.body.dtms[i].units, b.body.dtms[i].units);
    EXPECT_EQ(a.body.dtms[i].units_to_m, b.body.dtms[i].units_to_m);
  }
  EXPECT_EQ(a.spacecraft.ephemeris_path, b.spacecraft.ephemeris_path);
  EXPECT_EQ(a.spacecraft.attitude_path, b.spacecraft.attitude_path);
  EXPECT_EQ(a.spacecraft.attitude_sigma_urad, b.spacecraft.attitude_sigma_urad);
  ASSERT_EQ(a.instruments.size(), b.instruments.size());
  for (std::size_t i = 0; i < a.instruments.size(); ++i) {
    const InstrumentConfig &x = a.instruments[i], &y = b.instruments[i];
    EXPECT_EQ(x.name, y.name);
    EXPECT_EQ(x.kind, y.kind);
    EXPECT_EQ(x.mount_q_L_to_S, y.mount_q_L_to_S);
    EXPECT_EQ(x.lever_arm_m, y.lever_arm_m);
    EXPECT_EQ(x.range_bias_m, y.range_bias_m);
    EXPECT_EQ(x.boresight_mdeg, y.boresight_mdeg);
    EXPECT_EQ(x.clock.a, y.clock.a);
    EXPECT_EQ(x.clock.b, y.clock.b);
    EXPECT_EQ(x.clock.c, y.clock.c);
    EXPECT_EQ(x.clock.t_ref_s, y.clock.t_ref_s);
    EXPECT_EQ(x.requirement.fixed_m, y.requirement.fixed_m);
    EXPECT_EQ(x.requirement.fraction_of_range, y.requirement.fraction_of_range);
    EXPECT_EQ(x.requirement.sigma, y.requirement.sigma);
    if (x.kind == InstrumentKind::kFlash) {
      EXPECT_EQ(x.array_width_px, y.array_width_px);
      EXPECT_EQ(x.array_height_px, y.array_height_px);
      EXPECT_EQ(x.principal_point_px, y.principal_point_px);
      EXPECT_EQ(x.ifov_rad, y.ifov_rad);
      EXPECT_EQ(x.intensity_threshold_dn, y.intensity_threshold_dn);
    }
  }
  ASSERT_EQ(a.scans.size(), b.scans.size());
  for (std::size_t i = 0; i < a.scans.size(); ++i) {
    EXPECT_EQ(a.scans[i].id, b.scans[i].id);
    EXPECT_EQ(a.scans[i].instrument, b.scans[i].instrument);
    EXPECT_EQ(a.scans[i].l2_paths, b.scans[i].l2_paths);
    EXPECT_EQ(a.scans[i].frames_paths, b.scans[i].frames_paths);
    EXPECT_EQ(a.scans[i].activity, b.scans[i].activity);
    EXPECT_EQ(a.scans[i].telemetry_path, b.scans[i].telemetry_path);
  }
}

fs::path temp_dir() {
  const fs::path dir =
      fs::temp_directory_path() / ("xcal_campaign_test_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  return dir;
}

TEST(Campaign, WriteThenLoadGivesTheSameCampaign) {
  Campaign c = load_campaign(kFull + "/campaign.toml");
  // Values that decimal text cannot hold exactly unless written with 17 digits.
  c.instruments[0].range_bias_m = 1.0 / 3.0;
  c.instruments[1].ifov_rad = 0.8180000000000001e-3;
  c.instruments[2].ifov_rad = std::nextafter(0.9e-3, 1.0);
  c.instruments[1].clock.t_ref_s = 615686469.18397403;
  c.body.rotation.pm_rate_deg_day = 2010.4894490000001;
  c.name = "quote \" and backslash \\ in a name";
  c.spacecraft.attitude_sigma_urad = 100.0 / 7.0;  // needs 17 digits too
  // Written to another folder: paths are written relative to it and resolve to the same files.
  const std::string out = (temp_dir() / "sub" / "campaign.toml").string();
  fs::create_directories(fs::path(out).parent_path());
  write_campaign(out, c);
  const Campaign back = load_campaign(out);
  expect_same(c, back);
  // Writing what was read gives the same text (the writer is deterministic).
  const std::string out2 = (temp_dir() / "campaign2.toml").string();
  write_campaign(out2, back);
  expect_same(c, load_campaign(out2));
  EXPECT_FALSE(fs::exists(out + ".tmp-" + std::to_string(::getpid())));
}

TEST(Campaign, FramesListAndActivityReadBackAsWritten) {
  Campaign c = load_campaign(kFixtures + "/campaign_full/campaign.toml");
  ASSERT_GE(c.scans.size(), 3u);
  ASSERT_EQ(c.scans[1].frames_paths.size(), 1u);
  EXPECT_EQ(c.scans[1].activity, ScanActivity::kCrossCalibration);
  // Two files (listed in any order: the run merges them by epoch) and a limb-crossing scan.
  c.scans[1].frames_paths = {c.scans[2].frames_paths.front(), c.scans[1].frames_paths.front()};
  c.scans[2].activity = ScanActivity::kLimbCrossing;
  const std::string out = (temp_dir() / "frames_list.toml").string();
  write_campaign(out, c);
  const Campaign d = load_campaign(out);
  EXPECT_EQ(d.scans[1].frames_paths, c.scans[1].frames_paths);
  EXPECT_EQ(d.scans[2].activity, ScanActivity::kLimbCrossing);
  EXPECT_EQ(d.scans[0].activity, ScanActivity::kCrossCalibration);
}

TEST(Campaign, AttitudeSigmaIsReadAndAnIntegerIsAccepted) {
  std::ifstream in(kFixtures + "/bad_campaigns/negative_attitude_sigma.toml");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string bad = "attitude_sigma_urad = -20.0";
  ASSERT_NE(text.find(bad), std::string::npos);
  // The fixture's paths are relative to fixtures/bad_campaigns: make them absolute.
  for (std::string::size_type at = 0; (at = text.find("\"../campaign_full/", at)) != text.npos;)
    text.replace(at + 1, 2, kFixtures), at += kFixtures.size();
  for (const auto& [value, expected] :
       {std::pair<std::string, double>{"35", 35.0}, {"12.5", 12.5}, {"0.0", 0.0}}) {
    std::string t = text;
    t.replace(t.find(bad), bad.size(), "attitude_sigma_urad = " + value);
    const std::string path = (temp_dir() / "attitude_sigma.toml").string();
    std::ofstream(path) << t;
    EXPECT_EQ(load_campaign(path).spacecraft.attitude_sigma_urad, expected) << value;
  }
}

TEST(Campaign, WriterRefusesWhatTheFileCannotSay) {
  Campaign c = load_campaign(kFull + "/campaign.toml");
  c.body.dtms[0].units_to_m = 0.001;  // "mm" is not a unit the file knows
  const std::string out = (temp_dir() / "refused.toml").string();
  EXPECT_THROW(write_campaign(out, c), std::invalid_argument);
  EXPECT_FALSE(fs::exists(out));  // whole or not at all
}

struct BadCase {
  const char* file;  // fixtures/bad_campaigns/<file>.toml
  const char* key;
  int line;  // 0: no line (a missing top-level table)
  const char* message;
};

// Keys are 0-based indices into arrays of tables ([[instrument]], [[scan]], [[body.dtm]]). A
// missing key is reported at its table's header line.
const BadCase kBadCases[] = {
    {"unknown_key", "body.pole_ra_dg", 10, "unknown key"},
    {"unknown_key_in_clock", "instrument[0].clock.tref", 31, "unknown key"},
    {"unknown_table", "spacecarft", 22, "unknown key"},
    {"missing_file", "body.dtm[1].path", 19, "not found"},
    {"wrong_type", "body.pole_ra_deg", 9, "must be a number, got a string"},
    {"bad_units", "body.dtm[1].units", 20, "must be \"m\" or \"km\", got \"mm\""},
    {"non_unit_quaternion", "instrument[1].mount_q_L_to_S", 35, "unit quaternion"},
    {"duplicate_instrument", "instrument[1].name", 33, "already used"},
    {"unknown_instrument", "scan[1].instrument", 49, "no [[instrument]] is called \"GNC-3\""},
    {"missing_required", "body.pm_w0_deg", 6, "missing"},
    {"flash_key_on_scanning", "instrument[0].ifov_mrad", 31, "flash LIDAR key"},
    {"bad_utc", "instrument[0].clock.t_ref", 31, "month 13"},
    {"wrong_array_length", "instrument[1].lever_arm_m", 36, "must have 3 elements, got 2"},
    {"bad_kind", "instrument[0].kind", 28, "must be \"scanning\" or \"flash\""},
    {"duplicate_scan", "scan[1].id", 48, "already used"},
    {"scanning_scan_without_l2", "scan[0].frames", 45, "flash scan key"},
    {"empty_l2", "scan[0].l2", 45, "at least one"},
    {"flash_scan_without_frames", "scan[1].frames", 47, "missing"},
    {"float_pixel_count", "instrument[1].array_px[0]", 37, "must be an integer, got a float"},
    {"bad_scale", "body.shape_scale", 13, "must be > 0"},
    {"missing_spacecraft", "spacecraft", 46, "missing"},  // end of the 46-line file
    {"negative_attitude_sigma", "spacecraft.attitude_sigma_urad", 25, "must be >= 0, got -20"},
    {"attitude_sigma_not_a_number", "spacecraft.attitude_sigma_urad", 25,
     "must be a number, got a string"},
    {"bad_activity", "scan[1].activity", 50, "must be \"cross-calibration\" or \"limb-crossing\""},
    {"duplicate_frames", "scan[1].frames[1]", 50, "names the same file as scan[1].frames[0]"},
};

class BadCampaign : public testing::TestWithParam<BadCase> {};

TEST_P(BadCampaign, NamesFileKeyAndLine) {
  const BadCase& c = GetParam();
  const std::string path = kFixtures + "/bad_campaigns/" + c.file + ".toml";
  ASSERT_TRUE(fs::exists(path)) << path;
  try {
    load_campaign(path);
    FAIL() << "no error for " << path;
  } catch (const InputError& e) {
    const std::string where =
        c.line > 0 ? std::string("key ") + c.key + " (line " + std::to_string(c.line) + ")"
                   : std::string("key ") + c.key;
    EXPECT_EQ(e.path(), path);
    EXPECT_EQ(e.where(), where) << e.what();
    EXPECT_NE(std::string(e.what()).find(c.message), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).rfind(path + ":" + where + ": ", 0), 0u) << e.what();
  }
}

INSTANTIATE_TEST_SUITE_P(Fixtures, BadCampaign, testing::ValuesIn(kBadCases),
                         [](const testing::TestParamInfo<BadCase>& info) {
                           return std::string(info.param.file);
                         });

TEST(Campaign, SyntaxErrorNamesTheLine) {
  const std::string path = kFixtures + "/bad_campaigns/syntax_error.toml";
  try {
    load_campaign(path);
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_EQ(e.path(), path);
    EXPECT_EQ(e.where(), "line 3") << e.what();
    EXPECT_NE(std::string(e.what()).find("not valid TOML"), std::string::npos) << e.what();
  }
}

TEST(Campaign, MissingFileIsAnInputError) {
  EXPECT_THROW(load_campaign(kFixtures + "/no_such_campaign.toml"), InputError);
}

TEST(Clock, DriftAndDeltaFollowTheQuadratic) {
  ClockModel clock;
  clock.a = 1e-12;
  clock.b = 2e-9;
  clock.c = 3e-6;
  clock.t_ref_s = 6.0e8;
  const double u = 1000.0;
  EXPECT_DOUBLE_EQ(clock.drift_s(6.0e8 + u), 1e-12 * u * u + 2e-9 * u + 3e-6);
  // delta over a light time: 2 a u dt + a dt^2 + b dt, without 6e8 s rounding.
  const double dt = 4.7e-6;
  EXPECT_NEAR(clock.delta_s(6.0e8 + u, dt), dt * (2e-12 * u + 1e-12 * dt + 2e-9), 1e-28);
  EXPECT_EQ(ClockModel{}.delta_s(6.0e8, dt), 0.0);
}

}  // namespace
}  // namespace xcal::lidar
