// report.json as a view of the typed results: a failed scan is the same code as an ok one with
// the sections it did not reach null, every required key is present in both forms, and the
// terminal summary formats the numbers for people.
#include "pipelines/report_json.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <regex>

#include "pipelines/brief_report.hpp"

namespace xcal::pipelines {
namespace {

using json = nlohmann::json;

// The keys every scan entry carries (docs/formats.md, "A scan": the required core).
void expect_required_keys(const json& s) {
  for (const char* k :
       {"id", "instrument", "kind", "status", "n_shots", "n_used", "rejected", "range_to_surface_m",
        "prefit", "precision", "registration", "calibration", "range_jumps", "requirement"}) {
    EXPECT_TRUE(s.contains(k)) << k;
  }
  for (const char* k : {"no_return", "off_dtm", "outlier_5m", "statistical"})
    EXPECT_TRUE(s["rejected"].contains(k)) << k;
  for (const char* k : {"min", "max"}) EXPECT_TRUE(s["range_to_surface_m"].contains(k)) << k;
  for (const char* k : {"mean_m", "sd_m"}) EXPECT_TRUE(s["prefit"].contains(k)) << k;
  for (const char* k : {"sg_sd_m", "sg_window", "sg_order"})
    EXPECT_TRUE(s["precision"].contains(k));
  for (const char* k : {"translation_m", "rotation_mdeg", "iterations", "converged",
                        "weak_directions", "median_abs_point_to_plane_m"})
    EXPECT_TRUE(s["registration"].contains(k)) << k;
  for (const char* k :
       {"range_bias_m", "range_bias_sigma_m", "boresight_mdeg", "boresight_sigma_mdeg"})
    EXPECT_TRUE(s["calibration"].contains(k)) << k;
  for (const char* k : {"count", "fraction", "size_m", "size_sigma_m", "frames"})
    EXPECT_TRUE(s["range_jumps"].contains(k)) << k;
  for (const char* k : {"limit_3sigma_m", "mean_error_ok", "variation_ok"})
    EXPECT_TRUE(s["requirement"].contains(k)) << k;
}

TEST(ReportJson, FailedFlashScanHasEveryRequiredKeyWithNulls) {
  FlashScanResult r;
  r.header.id = "GNC-1-1";
  r.header.instrument = "GNC-1";
  r.header.flash = true;
  r.header.reason = "bad input: gnc1.h5: dataset /range_m: missing";
  r.header.counts.n_shots = 1024;
  r.header.counts.reject(lidar::ShotStatus::kNoReturn, 1024);
  const json s = scan_json(r, nullptr);
  expect_required_keys(s);
  EXPECT_EQ(s["status"], "failed");
  EXPECT_EQ(s["reason"], r.header.reason);
  EXPECT_EQ(s["kind"], "flash");
  EXPECT_EQ(s["n_used"], 0);
  EXPECT_EQ(s["rejected"]["no_return"], 1024);
  EXPECT_TRUE(s["calibration"]["range_bias_m"].is_null());
  EXPECT_TRUE(s["precision"]["sg_sd_m"].is_null());
  EXPECT_TRUE(s["registration"]["translation_m"][0].is_null());
  EXPECT_FALSE(s.contains("tables"));
  // Strict JSON: no NaN anywhere.
  EXPECT_EQ(s.dump().find("NaN"), std::string::npos);
}

TEST(ReportJson, AReasonQuotingInvalidUtf8StillGivesAValidReport) {
  FlashScanResult r;
  r.header.id = "GNC-1-1";
  r.header.instrument = "GNC-1";
  r.header.flash = true;
  r.header.reason = std::string("bad input: x.h5:attribute format: \"\xff\xfe\x01ok\"");
  const json report = {{"scans", json::array({scan_json(r, nullptr)})}};
  EXPECT_THROW(report.dump(), json::type_error);  // what an unguarded writer would do
  const std::string text = report_text(report);
  const json back = json::parse(text);  // valid UTF-8, strict JSON
  const std::string reason = back["scans"][0]["reason"];
  EXPECT_NE(reason.find("\xEF\xBF\xBD"), std::string::npos) << reason;  // U+FFFD
  EXPECT_NE(reason.find("ok"), std::string::npos);
}

TEST(ReportJson, OkScanningScanReportsTheReferenceAndItsTrajectoryCorrection) {
  OlaScanResult r;
  r.header.id = "OLA-01";
  r.header.instrument = "OLA";
  r.header.ok = true;
  r.header.counts.n_shots = 500;
  r.header.counts.n_used = 480;
  r.header.range = {690.0, 710.0, 700.0};
  r.header.prefit = registration::MeanSd{0.03, 0.05, 480};
  r.header.t_begin_s = 6.2e8;
  r.header.t_end_s = 6.2e8 + 300.0;
  r.reference_bias_m = 0.01;
  registration::TrajectoryFitResult t;
  t.last_step.status = registration::LsqStatus::kConverged;
  t.last_step.covariance = Eigen::MatrixXd::Identity(6, 6) * 1e-6;
  t.anchor.c0_m = Eigen::Vector3d(0.1, -0.2, 0.3);
  t.anchor.covariance = Eigen::Matrix<double, 6, 6>::Identity() * 4e-6;
  r.trajectory = t;
  const json s = scan_json(r, json{{"prefit", "prefit.csv"}});
  expect_required_keys(s);
  EXPECT_EQ(s["status"], "ok");
  EXPECT_EQ(s["calibration"]["range_bias_m"], 0.01);
  EXPECT_EQ(s["calibration"]["range_bias_sigma_m"], 0.0);
  EXPECT_DOUBLE_EQ(s["calibration"]["trajectory_correction_m"][2].get<double>(), 0.3);
  // The reported sigma is the anchor's (jackknife-scaled) one, the formal one beside it.
  EXPECT_DOUBLE_EQ(s["calibration"]["trajectory_correction_sigma_m"][0].get<double>(), 2e-3);
  EXPECT_DOUBLE_EQ(s["calibration"]["trajectory_correction_formal_sigma_m"][0].get<double>(), 1e-3);
  EXPECT_EQ(s["tables"]["prefit"], "prefit.csv");
}

TEST(ReportJson, LimbScanCarriesTheSpecKeysAndItsBoresightBesideTheCrossCalibration) {
  FlashScanResult r;
  r.header.id = "GNC-1-L1";
  r.header.instrument = "GNC-1";
  r.header.flash = true;
  r.header.ok = true;
  LimbAnalysis a;
  LimbCrossing c;
  c.kind = "off";
  c.t_predicted_tdb_s = 100.0;
  c.t_observed_tdb_s = 100.25;
  c.sigma_s = 0.02;
  a.crossings = {c};
  a.pointing.ok = true;
  a.pointing.message = "ok";
  a.pointing.timing_offset_s = 0.01;
  a.pointing.timing_offset_sigma_s = 0.005;
  a.pointing.boresight_rad = {1e-5, -2e-5};
  a.pointing.boresight_sigma_rad = {1e-5, 1e-5};
  a.apriori_boresight_mdeg = {1.0, 2.0};
  a.xcal_boresight_mdeg = {1.5, 0.0};
  a.xcal_boresight_sigma_mdeg = {0.3, 0.4};
  a.false_return_rate = 0.01;
  a.missed_return_rate = 0.02;
  LimbBin b;
  b.lo = 0;
  b.hi = 10;
  b.n = 5;
  b.median_m = 0.1;
  b.robust_sd_m = 0.2;
  a.incidence_bins = {b};
  LimbGainState g;
  g.gain = 15;
  g.n_frames = 3;
  a.gain_states = {g};
  r.limb = a;
  const json s = scan_json(r, nullptr);
  expect_required_keys(s);
  EXPECT_EQ(s["activity"], "limb-crossing");
  for (const char* k : {"crossings", "timing_offset_s", "timing_offset_sigma_s", "boresight_mdeg",
                        "boresight_sigma_mdeg", "false_return_rate", "missed_return_rate"}) {
    EXPECT_TRUE(s["limb"].contains(k)) << k;
  }
  for (const char* k : {"kind", "t_predicted_tdb_s", "t_observed_tdb_s", "sigma_s"}) {
    EXPECT_TRUE(s["limb"]["crossings"][0].contains(k)) << k;
  }
  for (const char* k : {"incidence_deg_min", "incidence_deg_max", "n", "median_m", "robust_sd_m"})
    EXPECT_TRUE(s["incidence_bins"][0].contains(k)) << k;
  for (const char* k : {"gain", "n_frames", "median_m", "robust_sd_m"})
    EXPECT_TRUE(s["gain_states"][0].contains(k)) << k;
  // The boresight is the a-priori one plus the crossings' correction (1e-5 rad = 0.573 mdeg).
  const double mdeg = 180.0e3 / 3.14159265358979323846;
  EXPECT_NEAR(s["limb"]["boresight_mdeg"][0].get<double>(), 1.0 + 1e-5 * mdeg, 1e-12);
  EXPECT_NEAR(s["limb"]["boresight_mdeg"][1].get<double>(), 2.0 - 2e-5 * mdeg, 1e-12);
  const double diff = (1.0 + 1e-5 * mdeg - 1.5) / std::hypot(1e-5 * mdeg, 0.3);
  EXPECT_NEAR(s["limb"]["cross_calibration"]["difference_sigmas"][0].get<double>(), diff, 1e-12);
  // A limb scan is not a calibration of the instrument.
  EXPECT_FALSE(scan_estimate(r).ok);
}

TEST(BriefReport, PrintsSigmasBesideEstimatesAndTheReferenceAsAPriori) {
  const json report = {
      {"scans",
       {{{"id", "GNC-1-1"},
         {"instrument", "GNC-1"},
         {"kind", "flash"},
         {"status", "ok"},
         {"calibration",
          {{"range_bias_m", 0.24160969354245015},
           {"range_bias_sigma_m", 0.0123456},
           {"boresight_mdeg", {3.6420763102376505, 1.838793488173594}},
           {"boresight_sigma_mdeg", {0.59, 0.62}}}},
         {"precision", {{"sg_sd_m", 0.4439553347341997}}},
         {"range_jumps", {{"count", 0}}},
         {"requirement",
          {{"limit_3sigma_m", 7.1}, {"mean_error_ok", true}, {"variation_ok", true}}}}}},
      {"instruments",
       {{{"name", "OLA"},
         {"reference", true},
         {"range_bias_m", 0.0},
         {"boresight_mdeg", {0.0, 0.0}},
         {"sg_sd_m_max", 0.0347251621791682}},
        {{"name", "GNC-1"},
         {"range_bias_m", 0.24160969354245015},
         {"range_bias_sigma_m", 0.0123456},
         {"boresight_mdeg", {3.6420763102376505, 1.838793488173594}},
         {"boresight_sigma_mdeg", {0.59, 0.62}},
         {"sg_sd_m_max", 0.4439553347341997},
         {"range_jumps", {{"count", 0}}}}}}};
  const std::string text = brief_report(report, 12.34);
  EXPECT_NE(text.find("bias +0.242 +- 0.012 m"), std::string::npos) << text;
  EXPECT_NE(text.find("[+3.64 +- 0.59, +1.84 +- 0.62] mdeg"), std::string::npos) << text;
  EXPECT_NE(text.find("OLA     reference (a priori)"), std::string::npos) << text;
  EXPECT_NE(text.find("requirement PASS"), std::string::npos) << text;
  EXPECT_NE(text.find("1 scans in 12.3 s"), std::string::npos) << text;
  // No raw doubles: no number with more than 6 significant digits.
  const std::regex long_number("[0-9]\\.[0-9]{7,}");
  EXPECT_FALSE(std::regex_search(text, long_number)) << text;
}

}  // namespace
}  // namespace xcal::pipelines
