// Tests of `xcal simulate` on the quick preset (simulated once per suite into a temp folder):
// truth.json has SPEC section 8's keys; the campaign reads back through the project's readers;
// noiseless shots project onto the truth terrain; what was written has the statistics that were
// asked for (bias, noise SD, jitter, jumps, the intensity-noise relation, OLA noise, OD error).
#include "pipelines/simulate.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

#include "dtm/mesh_checks.hpp"
#include "dtm/mesh_io.hpp"
#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/telemetry.hpp"
#include "lidar/world.hpp"
#include "pipelines/sim_world.hpp"
#include "registration/statistics.hpp"

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// The documented GNC pixel noise (docs/simulate.md), written out independently of the code.
double documented_pixel_sd_m(double dn) {
  if (dn >= 400.0) return std::max(0.2, 0.7 - 0.4 * (dn - 400.0) / 900.0);
  return 0.7 * std::exp((400.0 - dn) / 206.0);
}

class SimulateQuick : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ =
        new std::string(::testing::TempDir() + "/xcal_simulate_test_" + std::to_string(::getpid()));
    fs::remove_all(*dir_);
    SimulateOptions options;
    options.preset = "quick";
    options.seed = 1;
    options.out_dir = *dir_;
    options.progress = false;
    truth_ = new std::shared_ptr<SimulationTruth>();
    summary_ = new SimulateSummary(simulate_campaign(options, truth_));
    std::ifstream in(summary_->truth_path);
    truth_json_ = new json(json::parse(in));
    campaign_ = new lidar::Campaign(lidar::load_campaign(summary_->campaign_path));
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete campaign_;
    delete truth_json_;
    delete summary_;
    delete truth_;
    delete dir_;
  }
  static const SimulationTruth& truth() { return **truth_; }
  static const lidar::ScanConfig& scan(const std::string& id) {
    for (const auto& s : campaign_->scans)
      if (s.id == id) return s;
    throw std::out_of_range(id);
  }
  static lidar::InstrumentGeometry truth_geometry(const std::string& instrument) {
    const SimInstruments& i = truth().instruments;
    if (instrument == "GNC-1") return i.gnc1_truth;
    if (instrument == "GNC-2") return i.gnc2_truth;
    return i.ola_truth;
  }

  static std::string* dir_;
  static std::shared_ptr<SimulationTruth>* truth_;
  static SimulateSummary* summary_;
  static json* truth_json_;
  static lidar::Campaign* campaign_;
};
std::string* SimulateQuick::dir_ = nullptr;
std::shared_ptr<SimulationTruth>* SimulateQuick::truth_ = nullptr;
SimulateSummary* SimulateQuick::summary_ = nullptr;
json* SimulateQuick::truth_json_ = nullptr;
lidar::Campaign* SimulateQuick::campaign_ = nullptr;

TEST_F(SimulateQuick, WritesTruthJsonWithTheSpecKeys) {
  ASSERT_TRUE(summary_->ok) << summary_->message;
  const json& t = *truth_json_;
  EXPECT_EQ(t.at("format"), "xcal-truth");
  EXPECT_EQ(t.at("version"), 1);
  for (const char* name : {"GNC-1", "GNC-2", "OLA"}) {
    const json& i = t.at("instruments").at(name);
    EXPECT_TRUE(i.at("range_bias_m").is_number()) << name;
    ASSERT_EQ(i.at("boresight_mdeg").size(), 2u) << name;
    for (const char* k : {"a", "b", "c", "t_ref"}) EXPECT_TRUE(i.at("clock").at(k).is_number());
  }
  // GNC: a few tenths of a metre of bias, different per unit; a few mdeg of boresight.
  const double b1 = t["instruments"]["GNC-1"]["range_bias_m"],
               b2 = t["instruments"]["GNC-2"]["range_bias_m"];
  EXPECT_GT(std::abs(b1), 0.1);
  EXPECT_LT(std::abs(b1), 0.5);
  EXPECT_GT(std::abs(b2), 0.1);
  EXPECT_LT(std::abs(b2), 0.5);
  EXPECT_GT(std::abs(b1 - b2), 0.05);
  for (const char* name : {"GNC-1", "GNC-2"})
    for (double a : t["instruments"][name]["boresight_mdeg"]) {
      EXPECT_GE(std::abs(a), 1.0);
      EXPECT_LE(std::abs(a), 6.0);
    }
  // 19.3 ns of round trip.
  EXPECT_NEAR(t["instruments"]["GNC-2"]["jump_m"].get<double>(), 0.5 * 299792458.0 * 19.3e-9, 1e-9);
  EXPECT_EQ(t["instruments"]["OLA"]["range_bias_m"], 0.0);
  // Every scan of the campaign has its truth, with the keys of its kind.
  ASSERT_EQ(t.at("scans").size(), campaign_->scans.size());
  EXPECT_EQ(campaign_->scans.size(), 5u);
  for (const auto& s : campaign_->scans) {
    const json& st = t["scans"].at(s.id);
    ASSERT_TRUE(st.at("noise_sd_m").is_number()) << s.id;
    if (s.instrument == "OLA") {
      EXPECT_NEAR(st["noise_sd_m"].get<double>(), 0.03, 0.002);
      continue;
    }
    EXPECT_GT(st["noise_sd_m"].get<double>(), 0.3);
    EXPECT_LT(st["noise_sd_m"].get<double>(), 0.8);
    const auto frames = st.at("frames").get<int>();
    int previous = -1;
    for (int f : st.at("jump_frames")) {
      EXPECT_GT(f, previous);
      EXPECT_LT(f, frames);
      previous = f;
    }
    if (s.instrument == "GNC-1") {
      EXPECT_TRUE(st["jump_frames"].empty());
    }
  }
}

TEST_F(SimulateQuick, CampaignReadsBackThroughTheProjectReaders) {
  const lidar::Campaign& c = *campaign_;
  EXPECT_EQ(c.name, "quick");
  ASSERT_EQ(c.instruments.size(), 3u);
  const lidar::InstrumentConfig& g1 = c.instrument("GNC-1");
  EXPECT_EQ(g1.range_bias_m, 0.0);  // a-priori
  EXPECT_EQ(g1.boresight_mdeg, Eigen::Vector2d::Zero());
  EXPECT_EQ(g1.clock.b, (*truth_json_)["instruments"]["GNC-1"]["clock"]["b"].get<double>());
  EXPECT_EQ(g1.intensity_threshold_dn, 500.0);
  EXPECT_NE(c.body.shape_frame_ypr_mdeg, Eigen::Vector3d::Zero());
  EXPECT_NE(c.body.cf_offset_m, Eigen::Vector3d::Zero());
  const lidar::World world = lidar::load_world(c);
  EXPECT_GT(world.body.ephemeris_ssb.samples().size(), 5u);
  // DTMs: tiles in metres (binary PLY), a coarse global model in km (OBJ), closed.
  ASSERT_GE(c.body.dtms.size(), 2u);
  EXPECT_EQ(c.body.dtms.back().units, "km");
  const dtm::TriangleMesh global = dtm::read_mesh(c.body.dtms.back().path, 1000.0);
  const dtm::MeshReport report = dtm::check_mesh(global);
  EXPECT_TRUE(report.closed && report.outward) << report.message;
  for (std::size_t i = 0; i + 1 < c.body.dtms.size(); ++i) {
    EXPECT_EQ(c.body.dtms[i].units, "m");
    EXPECT_GT(dtm::read_mesh(c.body.dtms[i].path, 1.0).num_facets(), 1000u);
  }
  std::size_t ola_shots = 0;
  for (const auto& s : c.scans) {
    const lidar::InstrumentConfig& ins = c.instrument(s.instrument);
    if (ins.kind == lidar::InstrumentKind::kFlash) {
      const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_path);
      EXPECT_TRUE(f.validate().empty());
      EXPECT_EQ(f.num_frames(), 1500u);  // 150 s at 10 Hz
      EXPECT_EQ(f.height, 32);
      EXPECT_EQ(f.doe_mode.front(), 2);
      ASSERT_TRUE(s.telemetry_path.has_value());
      const auto rows = lidar::read_telemetry_csv(*s.telemetry_path);
      const lidar::TelemetryCheck check =
          lidar::check_telemetry(f, rows, ins.intensity_threshold_dn);
      EXPECT_TRUE(check.ok) << check.message;
      // About a 6x6 spot per frame, near the array centre.
      const auto spots = lidar::detect_spots(f, 100);
      ASSERT_EQ(spots.size(), 1u);
      EXPECT_GE(spots[0].area_px, 30);
      EXPECT_LE(spots[0].area_px, 36);
      EXPECT_NEAR(f.window_origin_px[100][0] + spots[0].centroid_col, 63.5, 1.0);
      // Every shot lies inside the ephemerides.
      EXPECT_TRUE(world.spacecraft.ephemeris_body.covers(f.t_emit_tdb_s.front()));
      EXPECT_TRUE(world.spacecraft.attitude.covers(f.t_emit_tdb_s.back()));
    } else {
      const lidar::OlaScan scan = lidar::read_ola_scan(s.l2_paths, ins);
      ASSERT_FALSE(scan.files.empty());
      EXPECT_TRUE(scan.files[0].label_checked);
      EXPECT_TRUE(scan.warnings.empty());
      const auto counts = scan.shots.count_by_status();
      const double n = static_cast<double>(scan.shots.size());
      const double no_return = counts[static_cast<int>(lidar::ShotStatus::kNoReturn)] / n;
      EXPECT_NEAR(no_return, 0.03, 4.0 * std::sqrt(0.03 * 0.97 / n));
      EXPECT_EQ(counts[0] + counts[static_cast<int>(lidar::ShotStatus::kNoReturn)],
                scan.shots.size());
      ola_shots += scan.shots.size();
      // The informational fields agree with each other (lon, lat, radius from x, y, z).
      const auto rec = lidar::read_ola_records(s.l2_paths[0], 0, 50);
      for (const auto& r : rec) {
        EXPECT_EQ(r.laser_selection, 1);
        EXPECT_EQ(r.met.size(), 18u);
        EXPECT_EQ(r.utc.size(), 24u);
        EXPECT_EQ(r.utc.substr(0, 9), "2019-187T");  // 6 July 2019, day 187
        if (r.flag_status != 0) continue;
        const Eigen::Vector3d p(r.x_m, r.y_m, r.z_m);
        EXPECT_NEAR(r.radius_km * 1000.0, p.norm(), 1e-6);
        EXPECT_NEAR(Eigen::Vector3d(r.scx_m, r.scy_m, r.scz_m).norm(), 950.0, 15.0);
      }
    }
  }
  EXPECT_EQ(ola_shots, summary_->ola_shots);
}

TEST_F(SimulateQuick, OdTrajectoryDiffersFromTheTruthSmoothlyByAtMostHalfAMetre) {
  const lidar::World world = lidar::load_world(*campaign_);
  const lidar::EphemerisTable& od = world.spacecraft.ephemeris_body;
  const lidar::EphemerisTable& tr = truth().truth_world.spacecraft.ephemeris_body;
  double max_err = 0.0;
  for (double t = od.t_begin_s() + 5.0; t < od.t_end_s() - 5.0; t += 7.3) {
    const Eigen::Vector3d e = od.state(t).position_m - tr.state(t).position_m;
    max_err = std::max(max_err, e.norm());
    // Velocity error is the derivative of the position error (central difference, 5 s).
    const Eigen::Vector3d e_plus = od.state(t, 2.5).position_m - tr.state(t, 2.5).position_m;
    const Eigen::Vector3d e_minus = od.state(t, -2.5).position_m - tr.state(t, -2.5).position_m;
    const Eigen::Vector3d rate = od.state(t).velocity_m_s - tr.state(t).velocity_m_s;
    EXPECT_NEAR(((e_plus - e_minus) / 5.0 - rate).norm(), 0.0, 1e-7);
  }
  EXPECT_LE(max_err, 0.5);
  EXPECT_GT(max_err, 0.02);
  // The range to the surface of the simulated GNC periods is within 645-740 m.
  for (const char* id : {"GNC-1-1", "GNC-2-1"}) {
    const json& s = (*truth_json_)["scans"][id];
    EXPECT_GE(s["min_range_m"].get<double>(), 645.0);
    EXPECT_LE(s["max_range_m"].get<double>(), 740.0);
  }
  // OLA's raster corners (7 deg off nadir) reach further; no shot hits the body's far side.
  for (const char* id : {"OLA-01", "OLA-02", "OLA-03"}) {
    const json& s = (*truth_json_)["scans"][id];
    EXPECT_GE(s["min_range_m"].get<double>(), 645.0);
    EXPECT_LE(s["max_range_m"].get<double>(), 780.0);
  }
}

TEST_F(SimulateQuick, NoiselessShotsProjectOntoTheTruthTerrainWithin1mm) {
  constexpr double kOnTerrain_m = 1e-3;
  const SimulationTruth& t = truth();
  int checked = 0;
  for (const ScanPlan& plan : t.schedule) {
    const lidar::InstrumentGeometry geom = truth_geometry(plan.instrument);
    for (int k = 0; k < 4; ++k) {
      const double time = plan.t_begin_tdb_s + plan.duration_s * (0.1 + 0.25 * k);
      const Eigen::Vector3d los = plan.flash
                                      ? lidar::flash_los_L(62.0 + k, 64.0 - k, 63.5, 63.5, 0.818e-3)
                                      : lidar::scanning_los_L(0.08 * (k - 1.5), -0.05 * (k - 1.5));
      const lidar::RangeResult r =
          lidar::compute_range(t.truth_world, geom, *t.truth_scene, time, los);
      ASSERT_EQ(r.status, lidar::ShotStatus::kValid) << plan.id;
      const lidar::ProjectionResult p =
          lidar::project_range(t.truth_world, geom, time, los, r.range_m);
      ASSERT_EQ(p.status, lidar::ShotStatus::kValid);
      EXPECT_LT((p.point_A - r.point_A).norm(), kOnTerrain_m) << plan.id;
      // On the truth meshes: a radial ray from outside meets the projected point.
      const Eigen::Vector3d dir = -p.point_A.normalized();
      lidar::SurfaceHit hit;
      ASSERT_TRUE(t.truth_scene->intersect(p.point_A - 50.0 * dir, dir, &hit));
      EXPECT_LT((hit.point_A - p.point_A).norm(), kOnTerrain_m) << plan.id;
      ++checked;
    }
  }
  EXPECT_EQ(checked, 20);
}

// Per flash scan: the telemetry residual against noiseless truth ranges (computed here with the
// truth world and instrument, bias removed) gives the bias and exactly the noise in truth.json.
TEST_F(SimulateQuick, FlashTelemetryResidualGivesTheTruthBiasNoiseAndJumps) {
  const SimulationTruth& t = truth();
  for (const char* id : {"GNC-1-1", "GNC-2-1"}) {
    const lidar::ScanConfig& s = scan(id);
    const json& st = (*truth_json_)["scans"][id];
    const json& it = (*truth_json_)["instruments"][s.instrument];
    const double noise_sd = st["noise_sd_m"];
    // The channel's expected offset: the bias plus the mean outlier displacement (a fraction of
    // the pixels moved toward the spacecraft by an exponential of the given mean), which the
    // channel's mean over pixels carries.
    const json& nm = (*truth_json_)["noise_model"]["flash"];
    const double bias = it["range_bias_m"].get<double>() -
                        nm["outlier_fraction"].get<double>() * nm["outlier_mean_m"].get<double>();
    const double jump_m = s.instrument == "GNC-2" ? it["jump_m"].get<double>() : 0.0;
    std::set<int> jumps;
    for (int f : st["jump_frames"]) jumps.insert(f);
    const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_path);
    const auto rows = lidar::read_telemetry_csv(*s.telemetry_path);
    ASSERT_EQ(rows.size(), f.num_frames());
    lidar::InstrumentGeometry clean = truth_geometry(s.instrument);
    clean.range_bias_m = 0.0;
    const lidar::InstrumentConfig& ins = campaign_->instrument(s.instrument);
    std::vector<double> residual, jump_residual;
    for (std::size_t k = 0; k < f.num_frames(); ++k) {
      double sum = 0.0;
      int n = 0;
      for (int r = 0; r < f.height; ++r)
        for (int c = 0; c < f.width; ++c) {
          const std::size_t at = (k * f.height + r) * f.width + c;
          if (!lidar::is_valid_return(f.range_m[at]) || f.intensity_dn[at] < 500) continue;
          const Eigen::Vector3d los = lidar::flash_los_L(
              f.window_origin_px[k][0] + c, f.window_origin_px[k][1] + r,
              ins.principal_point_px.x(), ins.principal_point_px.y(), ins.ifov_rad);
          const auto res =
              lidar::compute_range(t.truth_world, clean, *t.truth_scene, f.t_emit_tdb_s[k], los);
          ASSERT_EQ(res.status, lidar::ShotStatus::kValid);
          sum += res.range_m;
          ++n;
        }
      if (n == 0) continue;
      const double e = rows[k].range_unfiltered_m - sum / n;
      if (jumps.count(static_cast<int>(k)))
        jump_residual.push_back(e - jump_m);
      else
        residual.push_back(e);
    }
    ASSERT_GT(residual.size(), 600u);
    const registration::MeanSd stats = registration::mean_sd(residual);
    const double mean = stats.mean, sd = stats.sd;
    // Bias within 4 sigma of its sampling error (noise / sqrt(frames)).
    EXPECT_NEAR(mean, bias, 4.0 * noise_sd / std::sqrt(residual.size())) << id;
    // The residual is the channel noise itself (float32 ranges: < 0.1 mm each); jump frames
    // removed from the sample change the SD by its sampling error at most.
    const double n_total = static_cast<double>(residual.size() + jump_residual.size());
    EXPECT_NEAR(sd, noise_sd, 3.0 * noise_sd * std::sqrt(jump_residual.size() / n_total) + 1e-3)
        << id;
    if (s.instrument == "GNC-2") {
      // Jump frames: +2.893 m on top of the same bias and noise; 1-8 % of frames.
      ASSERT_FALSE(jump_residual.empty());
      const double jm = registration::mean_sd(jump_residual).mean;
      EXPECT_NEAR(jm, bias, 4.0 * noise_sd / std::sqrt(jump_residual.size())) << id;
      const double fraction = jump_residual.size() / n_total;
      EXPECT_GT(fraction, 0.01);
      EXPECT_LT(fraction, 0.08);
    } else {
      EXPECT_TRUE(jump_residual.empty());
    }
  }
}

// Pixel residuals against noiseless truth: the frame-common jitter (variance decomposition) and
// the intensity-noise relation (pixel residual minus the mean of the frame's bright pixels,
// normalised by the documented SD, has a robust SD of 1 in every intensity band).
TEST_F(SimulateQuick, FlashPixelsHaveTheJitterAndIntensityNoiseAskedFor) {
  const SimulationTruth& t = truth();
  const lidar::ScanConfig& s = scan("GNC-1-1");
  const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_path);
  lidar::InstrumentGeometry geom = truth_geometry(s.instrument);
  geom.range_bias_m = 0.0;  // so that the residuals keep the bias
  const lidar::InstrumentConfig& ins = campaign_->instrument(s.instrument);
  struct Pixel {
    double e, dn;
  };
  std::vector<double> frame_means, within_over_n;
  std::vector<std::vector<double>> bands(3);
  const double band_lo[3] = {150, 400, 1000}, band_hi[3] = {300, 600, 1400};
  for (std::size_t k = 0; k < f.num_frames(); k += 2) {
    std::vector<Pixel> px;
    for (int r = 0; r < f.height; ++r)
      for (int c = 0; c < f.width; ++c) {
        const std::size_t at = (k * f.height + r) * f.width + c;
        if (!lidar::is_valid_return(f.range_m[at])) continue;
        const Eigen::Vector3d los = lidar::flash_los_L(
            f.window_origin_px[k][0] + c, f.window_origin_px[k][1] + r, ins.principal_point_px.x(),
            ins.principal_point_px.y(), ins.ifov_rad);
        const auto res =
            lidar::compute_range(t.truth_world, geom, *t.truth_scene, f.t_emit_tdb_s[k], los);
        ASSERT_EQ(res.status, lidar::ShotStatus::kValid);
        px.push_back({f.range_m[at] - res.range_m, double(f.intensity_dn[at])});
      }
    // Bright pixels estimate the frame's jitter.
    double sum = 0.0, var_sum = 0.0;
    int n = 0;
    for (const Pixel& p : px)
      if (p.dn >= 900) sum += p.e, var_sum += std::pow(documented_pixel_sd_m(p.dn), 2), ++n;
    if (n < 4) continue;
    const double m = sum / n;
    double ss = 0.0;
    for (const Pixel& p : px)
      if (p.dn >= 900) ss += (p.e - m) * (p.e - m);
    frame_means.push_back(m);
    within_over_n.push_back(ss / (n - 1) / n);
    for (const Pixel& p : px) {
      const bool in_ref = p.dn >= 900;
      const double m_others = in_ref ? (sum - p.e) / (n - 1) : m;
      const double var_others =
          in_ref ? (var_sum - std::pow(documented_pixel_sd_m(p.dn), 2)) / ((n - 1.0) * (n - 1.0))
                 : var_sum / (double(n) * n);
      const double z =
          (p.e - m_others) / std::sqrt(std::pow(documented_pixel_sd_m(p.dn), 2) + var_others);
      for (int b = 0; b < 3; ++b)
        if (p.dn >= band_lo[b] && p.dn < band_hi[b]) bands[b].push_back(z);
    }
  }
  // Jitter: Var(frame means) - E[within variance / n] (unbiased whatever the pixel noise).
  double mean = 0.0;
  for (double m : frame_means) mean += m;
  mean /= frame_means.size();
  double var = 0.0, within = 0.0;
  for (std::size_t i = 0; i < frame_means.size(); ++i)
    var += std::pow(frame_means[i] - mean, 2), within += within_over_n[i];
  var /= frame_means.size() - 1;
  within /= frame_means.size();
  const double jitter = std::sqrt(var - within);
  constexpr double kJitterSd_m = 0.45;  // asked for (docs/simulate.md)
  const double tol = 4.0 * kJitterSd_m * std::sqrt(0.5 / frame_means.size()) + 0.02;
  EXPECT_NEAR(jitter, kJitterSd_m, tol);
  // The mean of the bright pixels' residuals is the bias plus the mean outlier displacement
  // (3 % of pixels, -1.5 m on average) within sampling error.
  const double expected = truth().instruments.gnc1_bias_m - 0.03 * 1.5;
  EXPECT_NEAR(mean, expected, 4.0 * 0.5 / std::sqrt(frame_means.size()));
  for (int b = 0; b < 3; ++b) {
    std::vector<double> z = bands[b];
    ASSERT_GT(z.size(), 300u) << "band " << b;
    std::sort(z.begin(), z.end());
    const double med = z[z.size() / 2];
    std::vector<double> dev;
    for (double v : z) dev.push_back(std::abs(v - med));
    std::sort(dev.begin(), dev.end());
    const double robust_sd = 1.4826 * dev[dev.size() / 2];
    // 3 % outliers widen the MAD by ~3 %; the MAD's own sampling error is ~1.7 / sqrt(n).
    EXPECT_NEAR(robust_sd, 1.0, 0.06 + 4.0 * 1.7 / std::sqrt(z.size()) / 1.4826)
        << "band " << band_lo[b] << "-" << band_hi[b] << " DN, " << z.size() << " pixels";
  }
}

TEST_F(SimulateQuick, OlaRangesHaveThreeCentimetreNoiseAndConsistentArchiveGeometry) {
  const SimulationTruth& t = truth();
  const lidar::ScanConfig& s = scan("OLA-02");
  const lidar::InstrumentConfig& ins = campaign_->instrument("OLA");
  const lidar::OlaScan scan = lidar::read_ola_scan(s.l2_paths, ins);
  std::vector<double> e;
  double worst_spot_m = 0.0;
  for (std::size_t i = 0; i < scan.shots.size(); i += 17) {
    if (scan.shots.status[i] != lidar::ShotStatus::kValid) continue;
    const auto res = lidar::compute_range(t.truth_world, t.instruments.ola_truth, *t.truth_scene,
                                          scan.shots.t_emit_tdb_s[i], scan.shots.los(i));
    ASSERT_EQ(res.status, lidar::ShotStatus::kValid);
    e.push_back(scan.shots.range_m[i] - res.range_m);
    // The archive's spot (B frame, from the OD trajectory, no light time) sits within the OD
    // error plus the body's motion over the light time of the true intercept.
    const Eigen::Vector3d truth_B =
        t.body.cf_offset_m + t.truth_world.body.T_A_from_B.transpose() * res.point_A;
    worst_spot_m = std::max(worst_spot_m, (scan.spot_B_m[i].cast<double>() - truth_B).norm());
  }
  ASSERT_GT(e.size(), 2000u);
  const registration::MeanSd stats = registration::mean_sd(e);
  const double mean = stats.mean, sd = stats.sd;
  constexpr double kOlaSd_m = 0.03;
  EXPECT_NEAR(mean, 0.0, 4.0 * kOlaSd_m / std::sqrt(e.size()));
  EXPECT_NEAR(sd, kOlaSd_m, 4.0 * kOlaSd_m / std::sqrt(2.0 * e.size()));
  EXPECT_LT(worst_spot_m, 1.0);
}

TEST(SimulateOptions, ValidateNamesEveryBrokenRule) {
  SimulateOptions o;
  o.preset = "nope";
  const auto problems = o.validate();
  ASSERT_EQ(problems.size(), 2u);
  EXPECT_NE(problems[0].find("preset = 'nope'"), std::string::npos);
  EXPECT_NE(problems[1].find("out_dir"), std::string::npos);
  EXPECT_THROW(simulate_campaign(o), std::invalid_argument);
}

}  // namespace
}  // namespace xcal::pipelines
