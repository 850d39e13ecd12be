// Tests of `xcal simulate` on the quick preset (simulated once per suite into a temp folder):
// truth.json has docs/simulate.md's keys; the campaign reads back through the project's readers;
// noiseless shots project onto the truth terrain; what was written has the statistics that were
// asked for (bias, noise SD, jitter, jumps, the intensity-noise relation, OLA noise, OD error);
// the hard preset (simulated once, seed 1) has its documented conditions: long jump runs,
// unequal GNC noise, track boulders, attitude knowledge error, momentum desaturations.
#include "pipelines/simulate.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "dtm/mesh_checks.hpp"
#include "dtm/mesh_io.hpp"
#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "lidar/measurement_model.hpp"
#include "lidar/ola_l2.hpp"
#include "lidar/telemetry.hpp"
#include "lidar/world.hpp"
#include "pipelines/sim_world.hpp"
#include "registration/statistics.hpp"
#include "tests/pipelines/simulated_campaign.hpp"

namespace xcal::pipelines {
namespace {

using nlohmann::json;

// The documented GNC pixel noise (docs/simulate.md), written out independently of the code.
double documented_pixel_sd_m(double dn) {
  if (dn >= 400.0) return std::max(0.2, 0.7 - 0.4 * (dn - 400.0) / 900.0);
  return 0.7 * std::exp((400.0 - dn) / 206.0);
}

class SimulateQuick : public testing::SimulatedCampaignTest<SimulateQuick> {
 protected:
  static void SetUpTestSuite() { simulate("quick", "xcal_simulate_test"); }
  static lidar::InstrumentGeometry truth_geometry(const std::string& instrument) {
    const SimInstruments& i = truth().instruments;
    if (instrument == "GNC-1") return i.gnc1_truth;
    if (instrument == "GNC-2") return i.gnc2_truth;
    return i.ola_truth;
  }
};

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
      const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_paths.front());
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
    const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_paths.front());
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
  const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_paths.front());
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

// ----------------------------------------------------------------------------------------------
// The hard preset.

class SimulateHard : public testing::SimulatedCampaignTest<SimulateHard> {
 protected:
  static void SetUpTestSuite() { simulate("hard", "xcal_simulate_hard_test"); }
};

TEST_F(SimulateHard, TruthHasTheHardDiagnostics) {
  ASSERT_TRUE(summary_->ok) << summary_->message;
  EXPECT_EQ(tj()["preset"], "hard");
  EXPECT_EQ(tj()["conditions"]["beam_subrays_per_pixel"].get<int>(), 9);
  EXPECT_EQ(tj()["conditions"]["outlier_shape"], "gamma");
  for (const char* unit : {"GNC-1", "GNC-2"}) {
    const json& n = tj()["instruments"][unit]["noise"];
    EXPECT_GE(n["jitter_sd_m"].get<double>(), 0.2) << unit;
    EXPECT_LE(n["jitter_sd_m"].get<double>(), 0.6) << unit;
    EXPECT_GE(n["pixel_sd_at_1300_dn_m"].get<double>(), 0.26) << unit;
    EXPECT_LE(n["pixel_sd_at_1300_dn_m"].get<double>(), 1.54) << unit;
    EXPECT_EQ(n["outlier_shape"], "gamma");
  }
  ASSERT_TRUE(tj()["trajectory_error"].contains("steps"));
  ASSERT_TRUE(tj().contains("track_boulders"));
  ASSERT_TRUE(tj().contains("attitude_error"));
  const json& s2 = tj()["scans"]["GNC-2-1"];
  for (const char* key : {"jump_runs", "longest_jump_run", "jump_fraction"})
    EXPECT_TRUE(s2.contains(key)) << key;
}

TEST_F(SimulateHard, JumpRunsAreSeparatedAndSomeOutlastTheSgWindow) {
  const json& s = tj()["scans"]["GNC-2-1"];
  const auto frames = s["jump_frames"].get<std::vector<int>>();
  const int n_frames = s["frames"].get<int>();
  // The runs tile the jump frames exactly, none touching another.
  std::vector<int> from_runs;
  int longest = 0, previous_end = -2;
  for (const json& r : s["jump_runs"]) {
    const int first = r[0].get<int>(), len = r[1].get<int>();
    ASSERT_GE(len, 1);
    ASSERT_LE(len, 300);
    EXPECT_GT(first, previous_end + 1) << "runs must be separated by a frame";
    for (int k = first; k < first + len; ++k) from_runs.push_back(k);
    previous_end = first + len - 1;
    longest = std::max(longest, len);
  }
  EXPECT_EQ(from_runs, frames);
  EXPECT_EQ(s["longest_jump_run"].get<int>(), longest);
  // Seed 1 has a run longer than the 51-frame Savitzky-Golay window.
  EXPECT_GT(longest, 51);
  const double fraction = static_cast<double>(frames.size()) / n_frames;
  EXPECT_NEAR(s["jump_fraction"].get<double>(), fraction, 1e-12);
  EXPECT_GE(fraction, 0.03 - 1.0 / n_frames);
  EXPECT_LE(fraction, 0.15 + 1.0 / n_frames);
}

// The units' pixel noise: residuals against noiseless ranges (each the mean of 3 x 3 sub-rays over
// the pixel, docs/simulate.md), the frame's jitter removed with its other bright pixels, follow
// the documented SD(I) law scaled by the unit's pixel_sd_scale; the two units differ.
TEST_F(SimulateHard, GncUnitsHaveTheirOwnPixelNoise) {
  const SimulationTruth& t = truth();
  double robust_sd_m[2] = {0.0, 0.0};
  for (int u = 0; u < 2; ++u) {
    const std::string id = u == 0 ? "GNC-1-1" : "GNC-2-1";
    const lidar::ScanConfig& s = scan(id);
    const lidar::FlashFrames f = lidar::read_flash_frames(s.frames_paths.front());
    lidar::InstrumentGeometry geom = u == 0 ? t.instruments.gnc1_truth : t.instruments.gnc2_truth;
    geom.range_bias_m = 0.0;
    const lidar::InstrumentConfig& ins = campaign_->instrument(s.instrument);
    const double scale = tj()["instruments"][s.instrument]["noise"]["pixel_sd_scale"].get<double>();
    std::vector<double> z, e_bright;
    for (std::size_t k = 0; k < f.num_frames(); k += 4) {
      std::vector<std::pair<double, double>> px;  // (residual, DN) of bright pixels
      for (int r = 0; r < f.height; ++r)
        for (int c = 0; c < f.width; ++c) {
          const std::size_t at = (k * f.height + r) * f.width + c;
          if (!lidar::is_valid_return(f.range_m[at]) || f.intensity_dn[at] < 1000) continue;
          double sum = 0.0;
          int hits = 0;
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) {
              const Eigen::Vector3d los = lidar::flash_los_L(
                  f.window_origin_px[k][0] + c + (i - 1) / 3.0,
                  f.window_origin_px[k][1] + r + (j - 1) / 3.0, ins.principal_point_px.x(),
                  ins.principal_point_px.y(), ins.ifov_rad);
              const auto res =
                  lidar::compute_range(t.truth_world, geom, *t.truth_scene, f.t_emit_tdb_s[k], los);
              if (res.status == lidar::ShotStatus::kValid) sum += res.range_m, ++hits;
            }
          ASSERT_EQ(hits, 9);
          px.push_back({f.range_m[at] - sum / hits, double(f.intensity_dn[at])});
        }
      if (px.size() < 5) continue;
      double total = 0.0;
      for (const auto& p : px) total += p.first;
      for (const auto& p : px) {
        const double m_others = (total - p.first) / (px.size() - 1.0);
        const double sd = scale * documented_pixel_sd_m(p.second);
        // Var(e - mean of others) = sd^2 (1 + 1 / (n - 1)) for pixels of about equal SD.
        z.push_back((p.first - m_others) / (sd * std::sqrt(1.0 + 1.0 / (px.size() - 1.0))));
        e_bright.push_back((p.first - m_others) / std::sqrt(1.0 + 1.0 / (px.size() - 1.0)));
      }
    }
    ASSERT_GT(z.size(), 1000u) << id;
    // Outliers (2-6 %) widen the MAD by up to ~6 %; sampling error ~1.7 / sqrt(n) of the MAD.
    EXPECT_NEAR(registration::mad_sd(z), 1.0, 0.08 + 4.0 * 1.17 / std::sqrt(z.size())) << id;
    robust_sd_m[u] = registration::mad_sd(e_bright);
  }
  const double scale1 = tj()["instruments"]["GNC-1"]["noise"]["pixel_sd_scale"].get<double>();
  const double scale2 = tj()["instruments"]["GNC-2"]["noise"]["pixel_sd_scale"].get<double>();
  // One unit is drawn below 0.6 m at 1300 DN, the other above: their noise differs.
  const double sd1300_1 = scale1 * documented_pixel_sd_m(1300.0),
               sd1300_2 = scale2 * documented_pixel_sd_m(1300.0);
  EXPECT_TRUE((sd1300_1 < 0.6) != (sd1300_2 < 0.6)) << sd1300_1 << " " << sd1300_2;
  EXPECT_NEAR(robust_sd_m[1] / robust_sd_m[0], scale2 / scale1, 0.15 * scale2 / scale1);
}

TEST_F(SimulateHard, TrackBouldersStandUnderTheGncTracks) {
  const SimulationTruth& t = truth();
  std::map<std::string, int> per_scan;
  for (const auto& [id, b] : t.track_boulders) {
    ++per_scan[id];
    EXPECT_GE(b.height_m, 1.0);
    EXPECT_LE(b.height_m, 4.0);
    // The terrain carries it: at its centre the surface stands at least its height above the
    // smooth base, less the roughness (a few tens of cm at most).
    const double above = t.terrain->radius_m(b.dir_A) - t.terrain->base_radius_m(b.dir_A);
    EXPECT_GT(above, b.height_m - 0.4) << id;
    // Inside the scan's truth strip (the spot track plus 1.5 m).
    const std::string stem = id == "GNC-1-1" ? "truth_gnc1_1" : "truth_gnc2_1";
    bool inside = false;
    for (const auto& tile : t.truth_tiles) {
      if (tile.name != stem) continue;
      const Eigen::Vector2d xy =
          dtm::tile_coordinates(tile, b.dir_A * t.terrain->radius_m(b.dir_A));
      inside = std::abs(xy.x()) <= tile.half_u_m && std::abs(xy.y()) <= tile.half_v_m;
    }
    EXPECT_TRUE(inside) << id;
  }
  EXPECT_GE(per_scan["GNC-1-1"], 3);
  EXPECT_GE(per_scan["GNC-2-1"], 3);
  EXPECT_EQ(tj()["track_boulders"].size(), t.track_boulders.size());
}

// The written attitude table differs from the truth by the documented knowledge error; the
// campaign states its sigma.
TEST_F(SimulateHard, WrittenAttitudeDiffersFromTheTruthByTheStatedSigma) {
  const double sigma = tj()["attitude_error"]["sigma_urad"].get<double>();
  EXPECT_GE(sigma, 10.0);
  EXPECT_LE(sigma, 50.0);
  EXPECT_EQ(campaign_->spacecraft.attitude_sigma_urad, sigma);
  const auto written = lidar::read_attitude_csv(campaign_->spacecraft.attitude_path).samples();
  const lidar::AttitudeTable& truth_att = truth().truth_world.spacecraft.attitude;
  Eigen::Vector3d sum_sq = Eigen::Vector3d::Zero();
  for (const auto& s : written) {
    const Eigen::Matrix3d dR =
        truth_att.R_N_from_S(s.t_tdb_s).transpose() * lidar::rotation_from_wxyz(s.q_wxyz);
    const Eigen::AngleAxisd aa(dR);
    sum_sq += (aa.angle() * aa.axis() * 1e6).cwiseAbs2();
  }
  const Eigen::Vector3d rms = (sum_sq / static_cast<double>(written.size())).cwiseSqrt();
  const auto recorded = tj()["attitude_error"]["realised_rms_urad"].get<std::vector<double>>();
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(rms[a], recorded[a], 0.01 * recorded[a] + 0.1) << "axis " << a;
    // A realisation over ~15 min of 10-40 min drift periods: within a factor of 3 of sigma.
    EXPECT_GT(rms[a], sigma / 3.0) << "axis " << a;
    EXPECT_LT(rms[a], 3.0 * sigma) << "axis " << a;
  }
  // Constant over a scan, as the format says: the written error's mean over each scan's span is
  // the scan's recorded offset, up to the white jitter's share (4 SDs of a mean of n samples)
  // and the drift's (zero over the span, up to its sampling at 1 s).
  const json& att = tj()["attitude_error"];
  const double jitter = att["jitter_sd_urad"].get<double>();
  const double drift = att["drift_sd_urad"].get<double>();
  std::set<std::string> offsets_seen;
  for (const auto& [id, st] : tj()["scans"].items()) {
    const double t0 = st["t_begin_tdb_s"].get<double>(), t1 = st["t_end_tdb_s"].get<double>();
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    int n = 0;
    for (const auto& s : written) {
      if (s.t_tdb_s < t0 || s.t_tdb_s > t1) continue;
      const Eigen::AngleAxisd aa(truth_att.R_N_from_S(s.t_tdb_s).transpose() *
                                 lidar::rotation_from_wxyz(s.q_wxyz));
      sum += aa.angle() * aa.axis() * 1e6;
      ++n;
    }
    ASSERT_GT(n, 10) << id;
    const auto offset = att["scan_offset_urad"][id].get<std::vector<double>>();
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(sum[a] / n, offset[a], 4.0 * jitter / std::sqrt(n) + 0.05 * drift)
          << id << " axis " << a;
    }
    offsets_seen.insert(id);
  }
  EXPECT_EQ(offsets_seen.size(), att["scan_offset_urad"].size());
  // The campaign file states it.
  std::ifstream in(summary_->campaign_path);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("attitude_sigma_urad"), std::string::npos);
}

// A momentum desaturation: the written trajectory's velocity error steps by dv at t_k.
TEST_F(SimulateHard, DesaturationStepsTheVelocityError) {
  const json& steps = tj()["trajectory_error"]["steps"];
  ASSERT_GE(steps.size(), 1u) << "seed 1 has a desaturation";
  const auto od = lidar::read_ephemeris_csv(campaign_->spacecraft.ephemeris_path).samples();
  const lidar::EphemerisTable& tr = truth().truth_world.spacecraft.ephemeris_body;
  for (const json& step : steps) {
    const double tk = step["t_tdb_s"].get<double>();
    const auto dv = step["dv_m_s"].get<std::vector<double>>();
    std::size_t i = 0;
    while (i + 1 < od.size() && od[i + 1].t_tdb_s <= tk) ++i;
    ASSERT_LT(i + 1, od.size());
    const Eigen::Vector3d before = od[i].velocity_m_s - tr.state(od[i].t_tdb_s).velocity_m_s;
    const Eigen::Vector3d after = od[i + 1].velocity_m_s - tr.state(od[i + 1].t_tdb_s).velocity_m_s;
    // The sinusoids' rate changes by ~A w^2 dt < 1e-6 m/s over a 10 s sample.
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(after[a] - before[a], dv[a], 2e-6) << "axis " << a;
  }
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
