// What each scan stage of `xcal run` computes, as data: counts, pre-fit, precision, trajectory
// correction, registration, calibration, range jumps, requirement, and the rows of the per-scan
// tables. Estimation apart from presentation: report_json.cpp turns these into report.json,
// scan_outputs.cpp into tables, clouds and hillshades, brief_report.cpp into the terminal text.
// A section that was not reached is an empty std::optional (null in report.json).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "lidar/shots.hpp"
#include "registration/calibration_icp.hpp"
#include "registration/flash_calibration.hpp"
#include "registration/icp.hpp"
#include "registration/limb_crossings.hpp"
#include "registration/range_jumps.hpp"
#include "registration/savitzky_golay.hpp"
#include "registration/statistics.hpp"
#include "registration/trajectory_correction.hpp"

namespace xcal::pipelines {

/// Shots read, used and rejected by reason: n_used + sum(rejected) == n_shots once a scan is
/// done (pixels kept but without partials are counted as `no_partial`).
struct ShotCounts {
  std::size_t n_shots = 0;
  std::size_t n_used = 0;
  std::map<std::string, std::size_t> rejected;
  void reject(lidar::ShotStatus s, std::size_t k = 1) { rejected[lidar::shot_status_name(s)] += k; }
  std::size_t rejected_total() const;
};

/// The range from the instrument to the surface over the scan (model ranges).
struct RangeSpan {
  double min_m = std::numeric_limits<double>::quiet_NaN();
  double max_m = std::numeric_limits<double>::quiet_NaN();
  double mean_m = std::numeric_limits<double>::quiet_NaN();
};

/// The rigid ICP of a scan's cloud against the DTM (a check; reported, not used), and the cloud
/// of the figures: for an OLA scan the cloud after the rigid ICP with its distances to the
/// nearest target point's plane; for a flash scan the cloud after the calibration ICP (the
/// pixels re-projected at its bias and boresight) with its distances to the voxel map's planes.
struct RegistrationCheck {
  registration::IcpResult icp;
  std::vector<Eigen::Vector3d> points_A;  ///< the registered cloud
  std::vector<double> point_to_plane_m;   ///< per point, NaN without a plane
};

/// Residual-vs-intensity and -range bins.
struct ResidualBins {
  std::vector<registration::BinStat> intensity;  ///< flash only
  std::vector<registration::BinStat> range;
};

/// A scan's identity and fate, common to both kinds.
struct ScanHeader {
  std::string id;
  std::string instrument;
  bool flash = false;
  bool ok = false;
  std::string reason;  ///< why the scan failed, in words; empty when ok
  ShotCounts counts;
  double t_begin_s = std::numeric_limits<double>::quiet_NaN();
  double t_end_s = std::numeric_limits<double>::quiet_NaN();
  RangeSpan range;
  std::optional<registration::MeanSd> prefit;
  std::optional<registration::RequirementCheck> requirement;
  std::optional<RegistrationCheck> registration;
  ResidualBins bins;
};

/// A scan's header before any stage ran: its identity only (not ok, no reason yet).
inline ScanHeader scan_header(const std::string& scan_id, const std::string& instrument,
                              bool flash) {
  ScanHeader h;
  h.id = scan_id;
  h.instrument = instrument;
  h.flash = flash;
  return h;
}

/// An OLA cloud kept for the registration targets of the flash scans it brackets.
struct OlaCloud {
  double t_begin_s = 0.0, t_end_s = 0.0;
  std::vector<Eigen::Vector3d> points_A, normals_A;
};

/// prefit.csv of an OLA scan (decimated rows).
struct OlaPrefitRows {
  std::vector<double> t_tdb_s, range_m, residual_m, intensity_dn, residual_corrected_m;
  std::vector<std::uint32_t> record;
};

struct OlaPrecision {
  registration::DetrendedPrecision sg;       ///< after the trajectory correction when it exists
  registration::DetrendedPrecision apriori;  ///< with the campaign's trajectory
  bool trajectory_corrected = false;
};

struct OlaScanResult {
  ScanHeader header;
  double reference_bias_m = 0.0;  ///< the campaign's a-priori values: OLA is the reference
  Eigen::Vector2d reference_boresight_mdeg = Eigen::Vector2d::Zero();
  std::optional<OlaPrecision> precision;
  std::optional<registration::TrajectoryFitResult> trajectory;
  OlaCloud cloud;  ///< trajectory corrected; empty when the scan failed
  OlaPrefitRows prefit_rows;
};

/// The flash scan's frame series (prefit.csv): the un-filtered telemetry channel and its
/// pre-fit residual per frame.
struct FlashFrameRows {
  std::vector<double> t_tdb_s, channel_m, residual_m, intensity_dn;
  std::vector<char> jump;
};

/// pixels.csv: every valid pixel return.
struct FlashPixelRows {
  std::vector<double> t_tdb_s, range_m, intensity_dn, prefit_residual_m, postfit_residual_m;
  std::vector<std::uint32_t> frame, row, col;
  std::vector<char> jump;
  std::vector<lidar::ShotStatus> status;
};

struct FlashJumps {
  registration::RangeJumpResult detected;                    ///< from the telemetry series
  double size_m = std::numeric_limits<double>::quiet_NaN();  ///< refined by the pixel fit
  double size_sigma_m = std::numeric_limits<double>::quiet_NaN();
};

struct FlashCalibration {
  registration::FlashCalibrationResult fit;
  registration::ClockTerms clock_asked = registration::ClockTerms::kNone;
  lidar::ClockModel apriori_clock;
  std::string trajectory_from;  ///< the bracketing OLA scans
};

/// The calibration ICP of a flash scan and its agreement with the GLS (docs/registration.md,
/// "Agreement"): per parameter (bias m, dx rad, dy rad) the ICP's estimate minus the GLS's,
/// the combined sigma sqrt(sigma_icp^2 + sigma_gls_statistical^2) and their ratio. NaN where
/// either estimate is missing.
struct CalibrationIcpCheck {
  registration::CalibrationIcpResult icp;
  double map_cell_across_m = 0.0;  ///< the voxel map's cells (across, along the view)
  double map_cell_along_m = 0.0;
  std::size_t map_cells = 0;    ///< occupied cells
  std::size_t map_samples = 0;  ///< target samples (planes) in them
  Eigen::Vector3d difference = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d combined_sigma =
      Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d difference_sigmas =
      Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double threshold_sigmas = 3.0;
  bool agrees = false;  ///< every |difference_sigmas| <= threshold_sigmas (false when NaN)
};

/// One limb crossing of the window centre's line of sight (report.json `limb.crossings`).
struct LimbCrossing {
  std::string kind;  ///< "off" (the returns leave the body) or "on"
  double t_predicted_tdb_s = std::numeric_limits<double>::quiet_NaN();
  double t_observed_tdb_s = std::numeric_limits<double>::quiet_NaN();
  double sigma_s = std::numeric_limits<double>::quiet_NaN();
  /// The pointing offset the delay implies: delay / |d t / d boresight| (mdeg, along the
  /// direction in which the boresight moves the crossing).
  double pointing_offset_mdeg = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector3d dt_d_param = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  int frames_used = 0;
  std::string note;  ///< why the observed epoch is missing, when it is
};

/// A residual bin of a limb scan: median, robust SD (1.4826 MAD) and the median's sigma
/// (1.2533 robust SD / sqrt(n)); for range bins the requirement at the bin's mean range.
struct LimbBin {
  double lo = 0.0, hi = 0.0;
  std::size_t n = 0;
  double median_m = std::numeric_limits<double>::quiet_NaN();
  double robust_sd_m = std::numeric_limits<double>::quiet_NaN();
  double median_sigma_m = std::numeric_limits<double>::quiet_NaN();
  double mean_x =
      std::numeric_limits<double>::quiet_NaN();  ///< mean footprint tan(inc) (m) or range
  std::optional<registration::RequirementCheck> requirement;
};

/// Predicted hit or miss against observed return or none, by incidence bin (hits) and off body.
struct LimbConfusionRow {
  std::string where;  ///< "0-10 deg", ... or "off body"
  std::size_t return_seen = 0, no_return = 0;
};

struct LimbGainState {
  int gain = 0;
  std::size_t n_frames = 0, n_residuals = 0;
  double median_m = std::numeric_limits<double>::quiet_NaN();
  double robust_sd_m = std::numeric_limits<double>::quiet_NaN();
  double mean_intensity_dn = std::numeric_limits<double>::quiet_NaN();
  double mean_valid_pixels = std::numeric_limits<double>::quiet_NaN();
};

/// A run of AGC gain changes: from its first change until the gain stays put for agc_quiet_s.
struct AgcSettling {
  double t_start_tdb_s = 0.0, t_settled_tdb_s = 0.0;
  int gain_from = 0, gain_to = 0, changes = 0;
};

/// limb_frames.csv: one row per frame of every file of the scan, in time order.
struct LimbFrameRows {
  std::vector<double> t_tdb_s, mean_intensity_dn;
  std::vector<int> part, width, gain, n_valid, n_predicted, centre_hit;
  /// The window centre's ground track (NaN where it is off the body).
  std::vector<double> centre_lon_deg, centre_lat_deg, centre_incidence_deg;
};

/// limb_pixels.csv (decimated): the samples the figures draw.
struct LimbPixelRows {
  std::vector<double> t_tdb_s, incidence_deg, model_range_m, residual_m, intensity_dn;
  std::vector<int> gain, predicted_hit, observed_return;
};

struct LimbAnalysis {
  std::vector<LimbCrossing> crossings;
  registration::LimbPointingFit pointing;
  Eigen::Vector2d apriori_boresight_mdeg = Eigen::Vector2d::Zero();
  double false_return_rate = std::numeric_limits<double>::quiet_NaN();
  double missed_return_rate = std::numeric_limits<double>::quiet_NaN();
  std::vector<LimbConfusionRow> confusion;
  std::vector<LimbBin> incidence_bins, range_bins;
  std::vector<LimbGainState> gain_states;
  std::vector<AgcSettling> agc;
  registration::RangeWalkFit range_walk;
  /// The cross-calibration estimate of the instrument removed from the residuals (NaN: none in
  /// this campaign; the a-priori values then).
  double bias_removed_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d xcal_boresight_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d xcal_boresight_sigma_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  std::size_t n_parts = 0;
  LimbFrameRows frame_rows;
  LimbPixelRows pixel_rows;
};

struct FlashScanResult {
  ScanHeader header;
  std::size_t n_frames = 0;
  std::string channel_note;  ///< where the un-filtered channel came from
  std::optional<registration::DetrendedPrecision> precision;
  std::optional<FlashJumps> jumps;
  std::optional<FlashCalibration> calibration;
  std::optional<CalibrationIcpCheck> calibration_icp;
  std::optional<LimbAnalysis> limb;  ///< a limb-crossing scan (activity), instead of calibration
  FlashFrameRows frame_rows;
  FlashPixelRows pixel_rows;
};

/// A scan result marked failed with its reason (its sections as far as they were reached).
template <typename ScanResult>
ScanResult failed(ScanResult r, std::string reason) {
  r.header.ok = false;
  r.header.reason = std::move(reason);
  return r;
}

}  // namespace xcal::pipelines
