// Tests of `xcal simulate --preset limb-quick` (simulated once per suite into a temp folder): the
// campaign loads and validates; a scan's two frames files have the stated window sizes and do
// not overlap in time; the truth limb crossings are where a straight ray of the window's centre
// line of sight (traced here with the truth ray scene, no light time) changes between hit and
// miss; the false-return rate measured on the written frames against the same straight rays; the
// returns fade with incidence; the gains follow the AGC law as truth.json states it, recomputed
// from the written frames; the same seed gives the same bytes, on any number of threads.
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <sstream>

#include "dtm/ray_scene.hpp"
#include "lidar/campaign.hpp"
#include "lidar/flash_frames.hpp"
#include "lidar/frames.hpp"
#include "pipelines/sim_world.hpp"
#include "pipelines/simulate.hpp"
#include "tests/pipelines/shell_command.hpp"
#include "tests/pipelines/simulated_campaign.hpp"

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// One pixel's line of sight as a straight ray in the A frame at t (no light time, no
// aberration): independent of lidar::compute_range, which the simulator uses.
struct StraightRay {
  Eigen::Vector3d origin_A, direction_A;
};

StraightRay straight_ray(const lidar::World& w, const lidar::InstrumentGeometry& g,
                         const lidar::InstrumentConfig& c, double t, double u, double v) {
  const Eigen::Matrix3d R_NS = w.spacecraft.attitude.R_N_from_S(t);
  const Eigen::Matrix3d A_from_N = w.body.T_A_from_B * lidar::T_B_from_N(w.body.rotation, t);
  const Eigen::Vector3d p_N =
      w.spacecraft.ephemeris_body.state(t).position_m + R_NS * g.lever_arm_S_m;
  const Eigen::Vector3d los = lidar::apply_boresight(
      lidar::flash_los_L(u, v, c.principal_point_px.x(), c.principal_point_px.y(), c.ifov_rad),
      g.boresight_rad.x(), g.boresight_rad.y());
  StraightRay r;
  r.origin_A = (A_from_N * p_N - w.body.T_A_from_B * w.body.cf_offset_B_m) / w.body.shape_scale;
  r.direction_A = (A_from_N * R_NS * g.R_S_from_L * los).normalized();
  return r;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

class SimulateLimbQuick : public testing::SimulatedCampaignTest<SimulateLimbQuick> {
 protected:
  static void SetUpTestSuite() { simulate("limb-quick", "xcal_sim_limb_test"); }
  static const lidar::InstrumentGeometry& geometry(const std::string& name) {
    return name == "GNC-1" ? truth().instruments.gnc1_truth : truth().instruments.gnc2_truth;
  }
  // The scan's frames files, read and sorted by first epoch.
  static std::vector<lidar::FlashFrames> parts(const lidar::ScanConfig& s) {
    std::vector<lidar::FlashFrames> out;
    for (const auto& p : s.frames_paths) out.push_back(lidar::read_flash_frames(p));
    std::sort(out.begin(), out.end(), [](const auto& a, const auto& b) {
      return a.t_emit_tdb_s.front() < b.t_emit_tdb_s.front();
    });
    return out;
  }
};

TEST(SimulateLimbPresets, AreListedAndAccepted) {
  const auto& names = simulate_presets();
  for (const char* n : {"limb-quick", "limb-crossing"})
    EXPECT_NE(std::find(names.begin(), names.end(), n), names.end()) << n;
  SimulateOptions o;
  o.out_dir = "x";
  o.preset = "limb-quick";
  EXPECT_TRUE(o.validate().empty());
  o.preset = "limb";
  ASSERT_EQ(o.validate().size(), 1u);
  EXPECT_NE(o.validate()[0].find("limb-crossing"), std::string::npos);
}

TEST_F(SimulateLimbQuick, CampaignLoadsWithOneLimbScanPerUnitAndValidatePasses) {
  ASSERT_EQ(campaign_->scans.size(), 2u);
  EXPECT_EQ(campaign_->scans[0].instrument, "GNC-1");
  EXPECT_EQ(campaign_->scans[1].instrument, "GNC-2");
  for (const auto& s : campaign_->scans) {
    EXPECT_EQ(s.activity, lidar::ScanActivity::kLimbCrossing) << s.id;
    EXPECT_EQ(s.frames_paths.size(), 2u) << s.id;
    EXPECT_EQ((*truth_json_)["scans"][s.id]["activity"], "limb-crossing");
  }
  const char* exe = std::getenv("XCAL_EXE");
  if (!exe) GTEST_SKIP() << "XCAL_EXE not set (ctest sets it)";
  const auto c =
      testing::shell(std::string("'") + exe + "' validate '" + summary_->campaign_path + "'");
  EXPECT_EQ(c.status, 0) << c.output;
}

TEST_F(SimulateLimbQuick, FramesFilesOfAScanHaveTheStatedSizesAndDoNotOverlap) {
  const LimbSettings& l = truth().preset.limb;
  for (const auto& s : campaign_->scans) {
    const auto p = parts(s);
    ASSERT_EQ(p.size(), 2u);
    EXPECT_EQ(p[0].width, l.full_px);
    EXPECT_EQ(p[0].height, l.full_px);
    EXPECT_EQ(p[1].width, l.window_px);
    EXPECT_EQ(p[1].height, l.window_px);
    EXPECT_GT(p[1].t_emit_tdb_s.front(), p[0].t_emit_tdb_s.back()) << s.id;
    // Window centres on the principal point: (u0 + (W - 1) / 2) = 63.5.
    for (const auto& f : p)
      for (const auto& o : f.window_origin_px) {
        EXPECT_DOUBLE_EQ(o[0] + 0.5 * (f.width - 1), 63.5);
        EXPECT_DOUBLE_EQ(o[1] + 0.5 * (f.height - 1), 63.5);
      }
    // The stated frame counts and rates (0.1 Hz full frames, 2 Hz windows).
    const json& files = (*truth_json_)["scans"][s.id]["files"];
    ASSERT_EQ(files.size(), 2u);
    EXPECT_EQ(files[0]["frames"].get<std::size_t>(), p[0].num_frames());
    EXPECT_EQ(files[1]["frames"].get<std::size_t>(), p[1].num_frames());
    EXPECT_NEAR(p[0].t_emit_tdb_s[1] - p[0].t_emit_tdb_s[0], 10.0, 1e-6);
    EXPECT_NEAR(p[1].t_emit_tdb_s[1] - p[1].t_emit_tdb_s[0], 0.5, 1e-6);
    EXPECT_EQ(p[0].num_frames(), static_cast<std::size_t>(l.nadir_full_s * l.full_rate_hz));
  }
}

TEST_F(SimulateLimbQuick, TruthCrossingsAreWhereTheCentreLineOfSightChangesHitOrMiss) {
  const dtm::RayScene& scene = *truth().truth_scene;
  for (const auto& s : campaign_->scans) {
    const auto& c = campaign_->instrument(s.instrument);
    const json& crossings = (*truth_json_)["scans"][s.id]["crossings"];
    // Off one limb, back on, off the other: at least three, alternating, first "off".
    ASSERT_GE(crossings.size(), 3u) << s.id;
    EXPECT_EQ(crossings[0]["kind"], "off");
    for (std::size_t k = 0; k < crossings.size(); ++k) {
      const std::string kind = crossings[k]["kind"];
      if (k > 0) {
        EXPECT_NE(kind, crossings[k - 1]["kind"].get<std::string>());
      }
      const double t = crossings[k]["t_tdb_s"];
      lidar::SurfaceHit hit;
      const double centre = 63.5;
      const StraightRay before =
          straight_ray(truth().truth_world, geometry(s.instrument), c, t - 2e-3, centre, centre);
      const StraightRay after =
          straight_ray(truth().truth_world, geometry(s.instrument), c, t + 2e-3, centre, centre);
      const bool hit_before = scene.intersect(before.origin_A, before.direction_A, &hit);
      const bool hit_after = scene.intersect(after.origin_A, after.direction_A, &hit);
      EXPECT_EQ(hit_before, kind == "off") << s.id << " crossing " << k;
      EXPECT_EQ(hit_after, kind == "on") << s.id << " crossing " << k;
    }
  }
}

TEST_F(SimulateLimbQuick, FalseReturnRateOnTheWrittenFramesIsWithin20PercentOfTheStatedOne) {
  const dtm::RayScene& scene = *truth().truth_scene;
  const double stated = (*truth_json_)["instruments"]["GNC-1"]["false_return_rate"];
  EXPECT_GT(stated, 0.0);
  for (const auto& s : campaign_->scans) {
    EXPECT_EQ((*truth_json_)["scans"][s.id]["false_return_rate"].get<double>(), stated);
    const auto& c = campaign_->instrument(s.instrument);
    std::size_t misses = 0, returns_on_misses = 0;
    for (const auto& f : parts(s)) {
      std::vector<Eigen::Vector3d> o, d;
      for (std::size_t k = 0; k < f.num_frames(); ++k)
        for (int r = 0; r < f.height; ++r)
          for (int col = 0; col < f.width; ++col) {
            const StraightRay ray =
                straight_ray(truth().truth_world, geometry(s.instrument), c, f.t_emit_tdb_s[k],
                             f.window_origin_px[k][0] + col, f.window_origin_px[k][1] + r);
            o.push_back(ray.origin_A);
            d.push_back(ray.direction_A);
          }
      std::vector<lidar::SurfaceHit> hits;
      std::vector<char> flags;
      scene.intersect_many(o, d, &hits, &flags);
      for (std::size_t i = 0; i < flags.size(); ++i) {
        if (flags[i]) continue;
        ++misses;
        if (lidar::is_valid_return(f.range_m[i])) ++returns_on_misses;
      }
    }
    ASSERT_GT(misses, 50000u) << s.id << ": too few samples off the limb";
    const double rate = static_cast<double>(returns_on_misses) / misses;
    EXPECT_NEAR(rate, stated, 0.2 * stated)
        << s.id << ": " << returns_on_misses << " of " << misses;
  }
}

// At the fixed gain, the returns of pixels on the body fade with incidence (on the truth global
// shape, about 2.4 m facets, of a straight ray of the pixel's centre, traced here): nearly all
// return and bright near nadir, dimmer at 60-75 deg, dimmer still and fewer toward grazing.
TEST_F(SimulateLimbQuick, ReturnsFadeAndThinOutTowardGrazingIncidence) {
  const dtm::RayScene& fine = *truth().truth_scene;
  std::vector<dtm::TriangleMesh> global{fine.mesh(static_cast<int>(fine.num_meshes()) - 1)};
  const dtm::RayScene scene(std::move(global));
  const int fixed_gain = (*truth_json_)["instruments"]["GNC-1"]["agc"]["fixed_gain"];
  for (const auto& s : campaign_->scans) {
    const auto& c = campaign_->instrument(s.instrument);
    const lidar::FlashFrames f = parts(s)[1];  // the windows
    std::vector<Eigen::Vector3d> o, d;
    std::vector<std::size_t> sample;
    for (std::size_t k = 0; k < f.num_frames(); ++k) {
      if (f.gain[k] != fixed_gain) continue;
      for (int r = 0; r < f.height; ++r)
        for (int col = 0; col < f.width; ++col) {
          const StraightRay ray =
              straight_ray(truth().truth_world, geometry(s.instrument), c, f.t_emit_tdb_s[k],
                           f.window_origin_px[k][0] + col, f.window_origin_px[k][1] + r);
          o.push_back(ray.origin_A);
          d.push_back(ray.direction_A);
          sample.push_back((k * f.height + r) * f.width + col);
        }
    }
    std::vector<lidar::SurfaceHit> hits;
    std::vector<char> flags;
    scene.intersect_many(o, d, &hits, &flags);
    // Bins: below 30 deg, 60-75 deg, 75-85 deg, above 85 deg.
    double n[4] = {0, 0, 0, 0}, returned[4] = {0, 0, 0, 0};
    std::vector<double> dn[4];
    for (std::size_t i = 0; i < flags.size(); ++i) {
      if (!flags[i]) continue;
      const double inc =
          std::acos(std::clamp(-d[i].dot(hits[i].normal_A), -1.0, 1.0)) * 180.0 / M_PI;
      const int b = inc < 30.0 ? 0 : inc < 60.0 ? -1 : inc < 75.0 ? 1 : inc < 85.0 ? 2 : 3;
      if (b < 0) continue;
      n[b] += 1;
      if (lidar::is_valid_return(f.range_m[sample[i]])) {
        returned[b] += 1;
        dn[b].push_back(f.intensity_dn[sample[i]]);
      }
    }
    for (int b = 0; b < 4; ++b) {
      ASSERT_GT(n[b], 200) << s.id << " bin " << b;
      std::sort(dn[b].begin(), dn[b].end());
    }
    const double f0 = returned[0] / n[0], f1 = returned[1] / n[1], f2 = returned[2] / n[2],
                 f3 = returned[3] / n[3];
    const double m0 = dn[0][dn[0].size() / 2], m1 = dn[1][dn[1].size() / 2],
                 m2 = dn[2].empty() ? 0.0 : dn[2][dn[2].size() / 2];
    std::printf(
        "%s: return fraction %.3f %.3f %.3f %.3f, median DN %.0f %.0f %.0f (n %.0f %.0f %.0f "
        "%.0f)\n",
        s.id.c_str(), f0, f1, f2, f3, m0, m1, m2, n[0], n[1], n[2], n[3]);
    // Lambert per facet with a 150 DN threshold: at zero phase the facets a grazing ray meets
    // face it more than the mean shape does, so returns thin out rather than vanish.
    EXPECT_GT(f0, 0.97) << s.id;
    EXPECT_LT(f2, 0.95 * f0) << s.id;
    EXPECT_LT(f3, 0.95 * f0) << s.id;
    EXPECT_LT(m1, 0.6 * m0) << s.id;
    EXPECT_LT(m2, m1) << s.id;
  }
}

TEST_F(SimulateLimbQuick, GainsFollowTheStatedAgcLawOnTheWrittenFrames) {
  for (const auto& s : campaign_->scans) {
    const json& agc = (*truth_json_)["instruments"][s.instrument]["agc"];
    const json& prof = (*truth_json_)["limb_profile"];
    const double agc_end =
        prof["nadir_full_s"].get<double>() + prof["nadir_window_s"].get<double>();
    const double t0 = (*truth_json_)["scans"][s.id]["t_begin_tdb_s"];
    const double max_dn = agc["max_dn"];
    // The frames in time order, with their counts of returns and saturated pixels.
    struct Frame {
      double t;
      int gain, n_pixels, n_returns, n_saturated;
      double median_dn;
    };
    std::vector<Frame> frames;
    for (const auto& f : parts(s))
      for (std::size_t k = 0; k < f.num_frames(); ++k) {
        Frame fr{f.t_emit_tdb_s[k], f.gain[k], f.width * f.height, 0, 0, 0.0};
        std::vector<double> dn;
        for (std::size_t p = 0; p < f.pixels_per_frame(); ++p) {
          const std::size_t at = k * f.pixels_per_frame() + p;
          if (!lidar::is_valid_return(f.range_m[at])) continue;
          ++fr.n_returns;
          dn.push_back(f.intensity_dn[at]);
          if (f.intensity_dn[at] >= max_dn) ++fr.n_saturated;
        }
        std::sort(dn.begin(), dn.end());
        fr.median_dn = dn.empty() ? 0.0 : dn[(dn.size() - 1) / 2];
        frames.push_back(fr);
      }
    ASSERT_GT(frames.size(), 10u);
    EXPECT_EQ(frames[0].gain, agc["start_gain"].get<int>());
    double t_change = -1e300;
    int raised = 0, lowered = 0;
    for (std::size_t k = 0; k + 1 < frames.size(); ++k) {
      if (k > 0 && frames[k].gain != frames[k - 1].gain) t_change = frames[k].t;
      const Frame& f = frames[k];
      int expected = f.gain;
      if (frames[k + 1].t - t0 >= agc_end) {
        expected = agc["fixed_gain"];
      } else if (f.t - t_change >= agc["settle_s"].get<double>()) {
        if (f.n_returns < agc["min_return_fraction"].get<double>() * f.n_pixels ||
            f.median_dn < agc["low_median_dn"].get<double>()) {
          expected = std::min(agc["max_gain"].get<int>(), f.gain + agc["up_step"].get<int>());
        } else if (f.n_saturated > agc["max_saturated_fraction"].get<double>() * f.n_pixels ||
                   f.median_dn > agc["high_median_dn"].get<double>()) {
          expected = std::max(0, f.gain - agc["down_step"].get<int>());
        }
      }
      EXPECT_EQ(frames[k + 1].gain, expected) << s.id << " frame " << k + 1;
      if (frames[k + 1].t - t0 < agc_end) {
        raised += frames[k + 1].gain > f.gain;
        lowered += frames[k + 1].gain < f.gain;
      }
    }
    // This seed exercises both rules of the law (gain 0 to a saturating gain and back).
    EXPECT_GE(raised, 2) << s.id;
    EXPECT_GE(lowered, 1) << s.id;
    EXPECT_EQ(frames.back().gain, agc["fixed_gain"].get<int>());
  }
}

TEST_F(SimulateLimbQuick, RangeWalkLawInTruthGrowsWithIncidence) {
  for (const char* name : {"GNC-1", "GNC-2"}) {
    const json& w = (*truth_json_)["instruments"][name]["range_walk"];
    ASSERT_TRUE(w.contains("law"));
    // On a plane the 2x2 sub-rays' spread is between 0.5 and 0.71 range ifov tan(incidence)
    // (slope along a pixel axis or a diagonal); rough terrain moves it a little.
    EXPECT_GT(w["k"].get<double>(), 0.4) << name;
    EXPECT_LT(w["k"].get<double>(), 0.8) << name;
    double previous = -1.0;
    for (int b = 0; b < 7; ++b) {
      const double walk = w["bins"][b]["mean_walk_m"];
      EXPECT_GT(walk, previous) << name << " bin " << b;
      previous = walk;
    }
  }
}

// Again on one thread: the same frames and truth as the suite's run on all threads.
TEST_F(SimulateLimbQuick, SameSeedGivesTheSameFramesAndTruthOnOneThread) {
  const std::string again = *dir_ + "_again";
  fs::remove_all(again);
  SimulateOptions options;
  options.preset = "limb-quick";
  options.seed = 1;
  options.out_dir = again;
  options.progress = false;
  {
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    simulate_campaign(options);
  }
  EXPECT_EQ(read_text(again + "/truth.json"), read_text(summary_->truth_path));
  EXPECT_EQ(read_text(again + "/dtm/tiles.ply"), read_text(*dir_ + "/dtm/tiles.ply"));
  for (const auto& s : campaign_->scans)
    for (const auto& p : s.frames_paths) {
      const auto a = lidar::read_flash_frames(p);
      const auto b = lidar::read_flash_frames(again + "/lidar/" + fs::path(p).filename().string());
      EXPECT_EQ(a.t_emit_tdb_s, b.t_emit_tdb_s) << p;
      EXPECT_EQ(a.gain, b.gain) << p;
      EXPECT_EQ(a.intensity_dn, b.intensity_dn) << p;
      ASSERT_EQ(a.range_m.size(), b.range_m.size());
      EXPECT_EQ(0, std::memcmp(a.range_m.data(), b.range_m.data(), a.range_m.size() * 4)) << p;
    }
  fs::remove_all(again);
}

}  // namespace
}  // namespace xcal::pipelines
