// The simulated world of `xcal simulate`: presets (every number of a campaign), the schedule of
// scans, Bennu's heliocentric Kepler orbit, the spacecraft's terminator orbit and nadir
// attitude, the orbit-determination error, the truth instruments and the in-memory truth
// (terrain, truth meshes as a ray scene) that tests check the written campaign against.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "dtm/ray_scene.hpp"
#include "dtm/terrain.hpp"
#include "lidar/campaign.hpp"
#include "lidar/ephemeris.hpp"
#include "lidar/world.hpp"

namespace xcal::pipelines {

/// The orbit-determination error: a sum of sinusoids per N axis (m), smooth over hours, plus
/// (hard preset) velocity steps (momentum desaturations): after t_k the error grows by
/// dv_k (t - t_k). error(t) and its derivative give the written (OD) positions and velocities.
struct OdErrorModel {
  struct Term {
    Eigen::Vector3d amplitude_m = Eigen::Vector3d::Zero();
    Eigen::Vector3d phase_rad = Eigen::Vector3d::Zero();
    double period_s = 3600.0;
  };
  struct Step {
    double t_tdb_s = 0.0;
    Eigen::Vector3d dv_m_s = Eigen::Vector3d::Zero();
  };
  std::vector<Term> terms;
  std::vector<Step> steps;
  double t_ref_tdb_s = 0.0;
  Eigen::Vector3d error_m(double t_tdb_s) const;
  Eigen::Vector3d rate_m_s(double t_tdb_s) const;
};

/// GNC noise model (per pixel and per frame); docs/simulate.md gives the numbers' reasons.
struct FlashNoiseModel {
  /// How a near-side outlier's displacement is drawn.
  enum class OutlierShape { kExponential, kGamma };
  double jitter_sd_m = 0.45;     ///< frame-common, Gaussian
  double sd_at_400_dn_m = 0.7;   ///< pixel SD knee
  double sd_at_1300_dn_m = 0.3;  ///< linear from 400 to 1300 DN (and beyond, floored)
  double sd_floor_m = 0.2;
  double sd_efold_dn = 206.0;  ///< below 400 DN: SD = 0.7 exp((400 - I) / 206)
  double sd_knee_dn = 400.0;   ///< where the linear and the exponential laws meet
  double sd_linear_end_dn = 1300.0;
  double pixel_sd_scale = 1.0;     ///< multiplies the whole SD(I) law (hard: per instrument)
  double outlier_fraction = 0.03;  ///< pixels displaced toward the spacecraft
  double outlier_mean_m = 1.5;     ///< mean displacement (shorter range)
  OutlierShape outlier_shape = OutlierShape::kExponential;
  int outlier_gamma_shape = 2;    ///< kGamma: integer shape k (a sum of k exponentials)
  double peak_dn = 1350.0;        ///< spot profile peak
  double profile_sigma_px = 2.0;  ///< Gaussian spot profile
  double spot_half_px = 3.0;      ///< returns where |u - uc| < 3 and |v - vc| < 3
  double pixel_variation = 0.2;   ///< lognormal SD of per-pixel intensity
  double frame_variation = 0.05;  ///< lognormal SD of per-frame intensity
  double min_detect_dn = 60.0;    ///< below it a pixel has no return
  double max_dn = 1400.0;
  double jump_run_start_probability = 0.012;    ///< GNC-2: a run of jump frames starts
  int jump_run_max_frames = 5;                  ///< runs of 1..5 frames
  double jump_m = 0.5 * 299792458.0 * 19.3e-9;  ///< +2.893 m (19.3 ns round trip)
  double window_shift_probability = 0.004;      ///< a frame run with the window moved 1 px
  int window_shift_max_frames = 20;             ///< such runs last 1..20 frames
  /// Pixel SD (m) at intensity I (DN).
  double pixel_sd_m(double intensity_dn) const;
};

/// The GNC frames' fixed geometry and electronics (both units).
struct FlashFrameSettings {
  double frame_rate_hz = 10.0;
  int window_px = 32;                 ///< square window
  int window_origin_px = 48;          ///< its centre is then the principal point
  double spot_centre_px = 63.5;       ///< spot centre in the array (both axes)
  double spot_wobble_px = 0.15;       ///< circular wobble radius
  double wobble_period_min_s = 20.0;  ///< wobble period uniform in [min, max]
  double wobble_period_max_s = 60.0;
  double spot_jitter_px = 0.03;  ///< per frame, Gaussian, per axis
  double nominal_gain = 10.0;    ///< AGC gain = nominal - slope ln(frame factor)
  double gain_per_log_factor = 8.0;
  int max_gain = 20;                 ///< clamped to [0, max]
  std::int16_t doe_mode = 2;         ///< one spot
  int deflate_level = 4;             ///< HDF5 compression of the frames
  double footprint_step_s = 2.0;     ///< tile planning: a footprint sample every step
  double footprint_offset_px = 4.5;  ///< ... at the centre and +-offset around it
  int beam_subrays_per_axis = 1;     ///< hard: n x n sub-rays per pixel, range averaged
};

struct OlaNoiseModel {
  double range_sd_m = 0.03;
  double no_return_fraction = 0.03;
  double intensity_t0_dn = 1000.0;  ///< intensity_t0 = mean + sd N(0, 1)
  double intensity_t0_sd_dn = 20.0;
  double intensity_trr_dn = 500.0;  ///< intensity_trr = dn (ref / range)^2 exp(sd N(0, 1))
  double intensity_trr_ref_range_m = 700.0;
  double intensity_trr_log_sd = 0.2;
};

/// The OLA raster and its tile planning.
struct OlaRasterSettings {
  double half_angle_deg = 5.0;    ///< both axes sweep +-this
  double footprint_step_s = 3.0;  ///< tile planning: corners, edge midpoints, centre every step
};

/// The world's fixed numbers and the ranges its random numbers are drawn from.
struct WorldSettings {
  double table_margin_s = 600.0;  ///< tables extend this far beyond the first and last shot
  double table_round_s = 60.0;    ///< table ends rounded out to whole multiples of this
  double body_step_s = 60.0;
  double spacecraft_step_s = 10.0;
  double attitude_step_s = 1.0;
  double shape_frame_max_mdeg = 30.0;  ///< each angle uniform in +-this
  double cf_offset_max_m = 0.5;        ///< each axis uniform in +-this
  double orbit_radius_m = 950.0;       ///< plus uniform +-orbit_radius_spread_m
  double orbit_radius_spread_m = 10.0;
  double orbit_gm_m3_s2 = 4.9;
  double orbit_tilt_deg = 2.0;  ///< orbit normal tilted from the Sun direction toward the pole
  double orbit_start_latitude_deg = -15.0;  ///< plus uniform +-spread
  double orbit_start_latitude_spread_deg = 3.0;
  int od_terms = 3;  ///< OD error: sinusoids per axis
  double od_period_min_h = 2.5, od_period_max_h = 8.0;
  double od_amplitude_min_m = 0.03, od_amplitude_max_m = 0.09;
};

/// The instruments' mounts and the ranges their truth corrections are drawn from.
struct InstrumentSettings {
  Eigen::Vector3d ola_lever_arm_m = Eigen::Vector3d(-0.60, 0.30, 1.50);
  Eigen::Vector3d gnc1_lever_arm_m = Eigen::Vector3d(0.50, 0.80, 1.20);
  Eigen::Vector3d gnc2_lever_arm_m = Eigen::Vector3d(0.50, -0.80, 1.20);
  int array_px = 128;
  double principal_point_px = 63.5;
  double ifov_rad = 0.818 / 1000.0;  ///< as the reader forms it from ifov_mrad = 0.818
  double intensity_threshold_dn = 500.0;
  double clock_b_min = 0.5e-7, clock_b_max = 2.0e-7;  ///< |b|, random sign
  double clock_c_max_s = 1e-3;                        ///< c uniform in +-this
  double gnc1_bias_min_m = 0.25, gnc1_bias_max_m = 0.45;
  double gnc2_bias_min_m = 0.20, gnc2_bias_max_m = 0.40;      ///< GNC-2's bias is minus this
  double boresight_min_mdeg = 1.5, boresight_max_mdeg = 5.0;  ///< |angle|, random sign
};

/// The `hard` preset's conditions (docs/simulate.md): what independent campaigns have and the
/// estimator must not assume. Off (enabled = false) in every other preset.
struct HardConditions {
  bool enabled = false;
  // Jump runs (GNC-2): per scan a jump fraction, runs of heavy-tailed (Pareto) length.
  double jump_fraction_min = 0.03, jump_fraction_max = 0.15;
  double jump_run_tail_exponent = 0.8;  ///< P(L > x) ~ x^-alpha on [1, max]
  int jump_run_max_frames = 300;
  int jump_run_placement_tries = 2000;  ///< random starts tried per run
  // GNC noise, drawn per instrument: one unit low, the other high (coin flip).
  double pixel_sd_1300_low_min_m = 0.26, pixel_sd_1300_split_m = 0.6;
  double pixel_sd_1300_high_max_m = 1.54;  ///< log-uniform within each half
  double jitter_min_m = 0.2, jitter_max_m = 0.6;
  double outlier_fraction_min = 0.02, outlier_fraction_max = 0.06;
  double outlier_mean_min_m = 1.0, outlier_mean_max_m = 2.5;
  // Boulders under each GNC track.
  int track_boulders_min = 3, track_boulders_max = 6;
  double track_boulder_height_min_m = 1.0, track_boulder_height_max_m = 4.0;
  double track_boulder_ratio_min = 0.3, track_boulder_ratio_max = 0.55;  ///< height / diameter
  double track_boulder_offset_m = 1.0;  ///< centre within +-this of a track point
  // Attitude knowledge, as the format states it (docs/formats.md, `attitude_sigma_urad`):
  // per campaign a sigma; per scan an offset N(0, sigma^2) per axis, constant over the scan and
  // independent between scans, plus within the scan a linear drift through the offset (zero
  // mean over the scan; its end value N(0, (drift_fraction sigma)^2)) and white jitter per
  // sample (SD jitter_fraction sigma). Both average out over a scan's frames, so the offset is
  // what a boresight estimate inherits. The drift is 0 by default: the format says constant
  // over a scan, and a drift within an OLA scan enters the fitted correction's rate, which the
  // anchor's covariance (built on the format's model) does not carry.
  double attitude_sigma_min_urad = 10.0, attitude_sigma_max_urad = 50.0;
  double attitude_drift_fraction = 0.0;
  double attitude_jitter_fraction = 0.2;
  // Momentum desaturations: a velocity step of the OD error within some GNC periods.
  double desat_probability = 0.5;
  double desat_dv_min_m_s = 0.2e-3, desat_dv_max_m_s = 1.0e-3;
};

/// One slew of the limb-crossing checkout: a rotation of the spacecraft about the S axis
/// (cos axis_deg, sin axis_deg, 0) (0: +X, 90: +Y) from from_deg to to_deg (0 = nadir) over
/// duration_s, angle(tau) = from + (to - from) (1 - cos(pi tau / duration)) / 2 (rest to rest).
/// Slews about two axes make both boresight angles visible in the limb timing.
struct LimbSlew {
  double from_deg = 0.0, to_deg = 24.0;
  double duration_s = 160.0;
  double axis_deg = 0.0;
};

/// The limb-crossing checkout (presets limb-quick and limb-crossing, pipelines/sim_limb.hpp,
/// docs/simulate.md "The limb-crossing presets"). Off (enabled = false) in every other preset.
/// One sequence (one scan): nadir full frames (AGC from gain 0), nadir windows (AGC on), the
/// reconfiguration to a fixed gain, the slews; frames in two files, one per window size.
struct LimbSettings {
  bool enabled = false;
  int sequences_per_day = 5;
  double sequence_spacing_s = 3600.0;  ///< start to start
  double nadir_full_s = 300.0;         ///< full frames at full_rate_hz, first part of nadir
  double full_rate_hz = 0.1;
  int full_px = 128;              ///< full array, origin (0, 0)
  double nadir_window_s = 300.0;  ///< then windows at window_rate_hz, still AGC
  double window_rate_hz = 2.0;
  int window_px = 40;    ///< centred: origin (44, 44)
  double hold_s = 10.0;  ///< after the reconfiguration, at nadir
  int fixed_gain = 15;   ///< the reconfiguration's gain (AGC off from then on)
  double dwell_s = 5.0;  ///< between slews
  /// Both limbs along S Y (about +X), then one along S X (about +Y).
  std::vector<LimbSlew> slews = {{0, 24, 160, 0},  {24, 0, 160, 0},  {0, -24, 160, 0},
                                 {-24, 0, 160, 0}, {0, 24, 160, 90}, {24, 0, 160, 90}};
  double end_hold_s = 5.0;  ///< at nadir after the last slew
  // Pixel physics.
  int subrays_per_axis = 2;          ///< n x n sub-rays over the pixel (plus the centre ray)
  double walk_per_spread = 1.0;      ///< range walk = this x (max - min) of the sub-ray ranges
  double walk_cap_m = 1.5;           ///< ... capped (grazing)
  double intensity_ref_dn = 1000.0;  ///< at gain_ref, range_ref_m, normal incidence, beam centre
  int gain_ref = 15;
  double gain_db_per_step = 1.0;  ///< intensity x 10^((gain - gain_ref) db / 10)
  double range_ref_m = 700.0;
  double beam_sigma_px = 48.0;       ///< flood beam over the array, Gaussian about (63.5, 63.5)
  double false_return_rate = 0.005;  ///< per sample whose centre line of sight misses the body
  double false_range_min_m = 50.0, false_range_max_m = 1500.0;  ///< uniform
  double false_dn_max = 300.0;  ///< false-return intensity uniform in [min_detect_dn, this]
  // AGC: after each frame, from that frame's returns.
  int agc_up_step = 4, agc_down_step = 1;
  double agc_settle_s = 3.0;  ///< no change within this time of the last one
  double agc_min_return_fraction = 0.5;
  /// The median aimed above the telemetry channel's 500 DN threshold and below saturation.
  double agc_low_median_dn = 500.0, agc_high_median_dn = 1100.0;
  double agc_max_saturated_fraction = 0.02;
  int max_gain = 20;
  // Tiles along the footprints (gnomonic tiles cannot span limb to limb).
  double tile_max_half_m = 50.0;
  double footprint_step_s = 1.0;
};

/// Every number of a simulated campaign. sim_preset() fills it for a named preset.
struct SimPreset {
  std::string name = "quick";                     ///< "quick", "orbital-b" or "hard"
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
  double tile_inside_min_cos = 0.2;      ///< merging: a point is in a tile only on its side
  WorldSettings world;
  InstrumentSettings instruments;
  FlashNoiseModel flash_noise;
  FlashFrameSettings flash_frames;
  OlaNoiseModel ola_noise;
  OlaRasterSettings ola_raster;
  HardConditions hard;
  LimbSettings limb;
};

/// The preset called `name` ("quick", "orbital-b", "hard", "limb-quick", "limb-crossing");
/// throws std::invalid_argument otherwise.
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

/// The truth instruments and campaign geometry drawn from the seed.
struct SimInstruments {
  lidar::InstrumentConfig ola, gnc1, gnc2;  ///< campaign configs (a-priori: GNC bias 0, [0,0])
  lidar::InstrumentGeometry ola_truth, gnc1_truth, gnc2_truth;  ///< with the truth corrections
  Eigen::Vector2d gnc1_boresight_mdeg = Eigen::Vector2d::Zero();
  Eigen::Vector2d gnc2_boresight_mdeg = Eigen::Vector2d::Zero();
  double gnc1_bias_m = 0.0, gnc2_bias_m = 0.0;
  FlashNoiseModel gnc1_noise, gnc2_noise;  ///< the preset's model (hard: drawn per unit)
};

/// Attitude knowledge error (hard preset): the written attitude is the truth rotated by
/// e(t) (S axes, rad). Time is cut into one segment per scan (edges half-way between scans);
/// in the segment of scan s, e(t) = offset_s + drift_s (t - t_mid_s) / half_duration_s + white
/// jitter: the offset constant over the scan and independent between scans, as the format says.
struct AttitudeErrorModel {
  double sigma_urad = 0.0;     ///< 1-sigma per axis of the per-scan offset, written to the campaign
  double drift_sd_urad = 0.0;  ///< SD per axis of the drift's value at a scan's ends
  double jitter_sd_urad = 0.0;  ///< white, per attitude sample
  struct Segment {
    std::string scan_id;
    double t_from_tdb_s = 0.0, t_to_tdb_s = 0.0;  ///< the segment (the first and last unbounded)
    double t_mid_tdb_s = 0.0, half_duration_s = 1.0;  ///< the scan's middle and half length
    Eigen::Vector3d offset_urad = Eigen::Vector3d::Zero();
    Eigen::Vector3d drift_urad = Eigen::Vector3d::Zero();
  };
  std::vector<Segment> segments;  ///< in time order
  /// offset + drift of the segment holding t (no jitter); zero without segments.
  Eigen::Vector3d error_urad(double t_tdb_s) const;
  Eigen::Vector3d realised_rms_urad = Eigen::Vector3d::Zero();  ///< over the written table
};

/// Per-scan truth statistics (truth.json "scans").
struct ScanTruth {
  std::string id;
  std::string instrument;
  bool flash = false;
  double noise_sd_m = 0.0;  ///< flash: SD over frames of the telemetry channel noise
  std::vector<int> jump_frames;
  std::vector<std::array<int, 2>> jump_runs;  ///< hard: (first frame, length) per run
  std::size_t shots = 0;                      ///< OLA records / GNC frames
  std::size_t returns = 0;                    ///< OLA valid records / GNC valid pixel samples
  std::size_t off_dtm = 0;                    ///< model misses (written as no return)
  double mean_range_m = 0.0;
  double min_range_m = 0.0, max_range_m = 0.0;
  double jitter_sd_m = 0.0;  ///< flash: sample SD of the drawn frame jitters
  double outlier_fraction = 0.0;
  double t_begin_tdb_s = 0.0, t_end_tdb_s = 0.0;
};

struct LimbTruth;  // pipelines/sim_limb.hpp: the limb-crossing scans' truth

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
  AttitudeErrorModel attitude_error;
  std::vector<std::pair<std::string, dtm::Boulder>> track_boulders;  ///< hard: (scan id, boulder)
  FlashNoiseModel flash_noise;
  OlaNoiseModel ola_noise;
  std::vector<ScanTruth> scans;
  std::shared_ptr<LimbTruth> limb;  ///< limb presets only
};

/// An instrument's truth geometry, configuration (as the campaign states it) and flash noise
/// model, by name: "OLA" (not for the noise), "GNC-1", anything else GNC-2.
const lidar::InstrumentGeometry& truth_geometry(const SimulationTruth& t, const std::string& n);
const lidar::InstrumentConfig& config_of(const SimulationTruth& t, const std::string& n);
const FlashNoiseModel& noise_of(const SimulationTruth& t, const std::string& n);

/// SD (ddof 0) of the finite values; NaN without any.
double sd_ddof0(const std::vector<double>& v);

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
