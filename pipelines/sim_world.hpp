// The simulated world of `xcal simulate`: presets (every number of a campaign), the schedule of
// scans, Bennu's heliocentric Kepler orbit, the spacecraft's terminator orbit and nadir
// attitude, the orbit-determination error, the truth instruments and the in-memory truth
// (terrain, truth meshes as a ray scene) that tests check the written campaign against.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "dtm/ray_scene.hpp"
#include "dtm/terrain.hpp"
#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/world.hpp"

namespace xcal::pipelines {

/// Every number of a simulated campaign. sim_preset() fills it for a named preset.
struct SimPreset {
  std::string name = "quick";
  std::string start_utc = "2019-07-06T12:00:00";  ///< first OLA lasing start
  // Schedule: cycles of OLA, GNC, OLA, ..., OLA per day (OLA starts every ola_period_s).
  int days = 2;                   ///< day 0 GNC-1, day 1 GNC-2
  double day_offset_s = 86400.0;  ///< second day starts this much after the first
  int gnc_periods_per_day = 5;
  double ola_period_s = 1074.0;   ///< start to start (17.9 min)
  double ola_duration_s = 324.0;  ///< lasing (5.4 min)
  double ola_rate_hz = 10000.0;
  double ola_line_s = 0.5;               ///< raster line (fast elevation sweep) duration
  double gnc_gap_s = 15.0;               ///< from OLA end to GNC start
  double gnc_duration_s = 720.0;         ///< ranging period (12 min)
  double ola_records_per_file = 500000;  ///< an OLA scan is split into L2 files of this size
  // Terrain sampling.
  int truth_global_cells = 256;     ///< cube-sphere cells per edge of the truth global mesh
  int campaign_global_cells = 128;  ///< the campaign's coarse global OBJ (km)
  double truth_gnc_spacing_m = 0.05;
  double truth_ola_spacing_m = 0.2;  ///< shifted half a cell from the campaign grid
  double campaign_tile_spacing_m = 0.2;
  double campaign_dtm_error_m = 0.0125;  ///< radial Gaussian SD on campaign tile vertices
  double max_tile_half_m = 100.0;        ///< OLA footprints merge into one tile up to this
  double gnc_strip_margin_m = 1.5;       ///< truth strip around the GNC spot track
  double campaign_margin_m = 5.0;        ///< campaign tiles around the footprints
};

/// The preset called `name` ("quick", "orbital-b"); throws std::invalid_argument otherwise.
SimPreset sim_preset(const std::string& name);

/// One scan of the schedule.
struct ScanPlan {
  std::string id;          ///< "OLA-01", "GNC-1-1", ...
  std::string instrument;  ///< "OLA", "GNC-1", "GNC-2"
  bool flash = false;
  int index = 0;  ///< position in the schedule (seeds its random numbers)
  double t_begin_tdb_s = 0.0;
  double duration_s = 0.0;
  double rate_hz = 0.0;  ///< OLA shots or GNC frames per second
  std::string stem;      ///< file stem, "ola_01", "gnc1_1"
};

/// Time-ordered schedule (OLA, GNC, OLA, ..., OLA per day).
std::vector<ScanPlan> make_schedule(const SimPreset& preset, double t0_tdb_s);

/// The orbit-determination error: a sum of sinusoids per N axis (m), smooth over hours;
/// error(t) and its derivative give the written (OD) positions and velocities.
struct OdErrorModel {
  struct Term {
    Eigen::Vector3d amplitude_m = Eigen::Vector3d::Zero();
    Eigen::Vector3d phase_rad = Eigen::Vector3d::Zero();
    double period_s = 3600.0;
  };
  std::vector<Term> terms;
  double t_ref_tdb_s = 0.0;
  Eigen::Vector3d error_m(double t_tdb_s) const;
  Eigen::Vector3d rate_m_s(double t_tdb_s) const;
};

/// GNC noise model (per pixel and per frame); docs/simulate.md gives the numbers' reasons.
struct FlashNoiseModel {
  double jitter_sd_m = 0.45;     ///< frame-common, Gaussian
  double sd_at_400_dn_m = 0.7;   ///< pixel SD knee
  double sd_at_1300_dn_m = 0.3;  ///< linear from 400 to 1300 DN (and beyond, floored)
  double sd_floor_m = 0.2;
  double sd_efold_dn = 206.0;      ///< below 400 DN: SD = 0.7 exp((400 - I) / 206)
  double outlier_fraction = 0.03;  ///< pixels displaced toward the spacecraft
  double outlier_mean_m = 1.5;     ///< exponential displacement (shorter range)
  double peak_dn = 1350.0;         ///< spot profile peak
  double profile_sigma_px = 2.0;   ///< Gaussian spot profile
  double spot_half_px = 3.0;       ///< returns where |u - uc| < 3 and |v - vc| < 3
  double pixel_variation = 0.2;    ///< lognormal SD of per-pixel intensity
  double frame_variation = 0.05;   ///< lognormal SD of per-frame intensity
  double min_detect_dn = 60.0;     ///< below it a pixel has no return
  double max_dn = 1400.0;
  double jump_run_start_probability = 0.012;    ///< GNC-2: a run of jump frames starts
  int jump_run_max_frames = 5;                  ///< runs of 1..5 frames
  double jump_m = 0.5 * 299792458.0 * 19.3e-9;  ///< +2.893 m (19.3 ns round trip)
  double window_shift_probability = 0.004;      ///< a frame run with the window moved 1 px
  /// Pixel SD (m) at intensity I (DN).
  double pixel_sd_m(double intensity_dn) const;
};

struct OlaNoiseModel {
  double range_sd_m = 0.03;
  double no_return_fraction = 0.03;
};

/// The truth instruments and campaign geometry drawn from the seed.
struct SimInstruments {
  lidar::InstrumentConfig ola, gnc1, gnc2;  ///< campaign configs (a-priori: GNC bias 0, [0,0])
  lidar::InstrumentGeometry ola_truth, gnc1_truth, gnc2_truth;  ///< with the truth corrections
  Eigen::Vector2d gnc1_boresight_mdeg = Eigen::Vector2d::Zero();
  Eigen::Vector2d gnc2_boresight_mdeg = Eigen::Vector2d::Zero();
  double gnc1_bias_m = 0.0, gnc2_bias_m = 0.0;
};

/// Per-scan truth statistics (truth.json "scans").
struct ScanTruth {
  std::string id;
  std::string instrument;
  bool flash = false;
  double noise_sd_m = 0.0;  ///< flash: SD over frames of the telemetry channel noise
  std::vector<int> jump_frames;
  std::size_t shots = 0;    ///< OLA records / GNC frames
  std::size_t returns = 0;  ///< OLA valid records / GNC valid pixel samples
  std::size_t off_dtm = 0;  ///< model misses (written as no return)
  double mean_range_m = 0.0;
  double min_range_m = 0.0, max_range_m = 0.0;
  double jitter_sd_m = 0.0;  ///< flash: sample SD of the drawn frame jitters
  double outlier_fraction = 0.0;
  double t_begin_tdb_s = 0.0, t_end_tdb_s = 0.0;
};

/// Everything the simulation knows that the campaign does not say (and what it does).
struct SimulationTruth {
  SimPreset preset;
  std::uint64_t seed = 1;
  std::vector<ScanPlan> schedule;
  std::unique_ptr<dtm::Terrain> terrain;
  std::unique_ptr<dtm::RayScene> truth_scene;  ///< truth tiles first, truth global last
  std::vector<dtm::TileSpec> truth_tiles, campaign_tiles;
  lidar::World truth_world;  ///< truth trajectory
  lidar::World od_world;     ///< what the campaign says (OD trajectory)
  lidar::BodyConfig body;    ///< rotation, shape-frame offset, cf offset
  SimInstruments instruments;
  OdErrorModel od_error;
  FlashNoiseModel flash_noise;
  OlaNoiseModel ola_noise;
  std::vector<ScanTruth> scans;
};

// Geometry helpers (exposed for tests).
/// Bennu's SSB state (N, Sun at the SSB) on its Kepler orbit at t_tdb_s.
lidar::StateSample bennu_heliocentric_state(double t_tdb_s);
/// Spacecraft state relative to the body CoM (N) on the terminator orbit.
struct TerminatorOrbit {
  double radius_m = 950.0;
  double gm_m3_s2 = 4.9;
  Eigen::Vector3d p_N = Eigen::Vector3d::UnitX(), q_N = Eigen::Vector3d::UnitY();
  double t_ref_tdb_s = 0.0;
  double theta0_rad = 0.0;
  lidar::StateSample state(double t_tdb_s) const;
};
/// Nadir attitude q_S_to_N: +Z toward the body centre, +X toward the Sun (projected).
Eigen::Vector4d nadir_attitude_q(const Eigen::Vector3d& r_sc_body_N,
                                 const Eigen::Vector3d& sun_dir_N);

}  // namespace xcal::pipelines
