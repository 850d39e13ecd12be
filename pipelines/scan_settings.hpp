// Every threshold of the scan stages of `xcal run`, named, with its default and why (docs/
// pipeline.md lists them). The estimators' own options (trajectory fit, flash calibration, range
// jumps, ICP) are held here too, so that one struct configures a run.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include "registration/calibration_icp.hpp"
#include "registration/flash_calibration.hpp"
#include "registration/icp.hpp"
#include "registration/limb_crossings.hpp"
#include "registration/outliers.hpp"
#include "registration/range_jumps.hpp"
#include "registration/trajectory_correction.hpp"
#include "registration/voxel_plane_map.hpp"

namespace xcal::pipelines {

/// OLA (scanning) scans. Metres, seconds.
struct OlaScanSettings {
  std::size_t min_valid_shots = 100;  ///< fewer valid returns, or shots on the DTM: scan failed
  /// Pre-fit residuals beyond this are outliers (`outlier_5m`): wrong facet, multipath, a shot
  /// off the DTM's coverage; OLA's own noise is centimetres.
  double residual_gate_m = 5.0;
  std::size_t max_prefit_rows = 200000;  ///< rows in prefit.csv (uniform decimation)
  std::size_t max_fit_shots = 120000;    ///< shots in the trajectory fit (uniform decimation)
  /// Precision: whole blocks of consecutive shots (the SG window needs neighbours; 2000 shots are
  /// 0.2 s at 10 kHz, some 40 windows), evenly spread, at most max_precision_shots in all (a
  /// full-rate scan has 3.24 M; all of them cost 39 M local fits for no better a number).
  std::size_t precision_block_shots = 2000;
  std::size_t max_precision_shots = 400000;
  /// The corrected precision needs at least this many re-traced shots, else the a-priori one.
  std::size_t min_corrected_precision_shots = 100;
  std::size_t max_cloud_points = 200000;  ///< OLA cloud kept for the flash targets (decimation)
  /// The registration check: this many cloud points against the DTM voxelised at check_voxel_m
  /// (it needs no 10 cm grid: 25 cm costs a sixteenth of the facet samples and 20000 points
  /// measure an offset to well under a centimetre), in their box plus check_margin_m.
  std::size_t max_check_points = 20000;
  double check_voxel_m = 0.25;
  double check_samples_per_voxel = 1.0;  ///< facet samples per voxel edge (see FlashScanSettings)
  double check_margin_m = 5.0;
  std::size_t min_target_voxels = 100;  ///< a smaller target: no registration check
  double range_bin_m = 5.0;             ///< residual-vs-range bins
  registration::TrajectoryFitOptions trajectory;
  registration::IcpOptions icp;
  std::vector<std::string> validate() const;
};

/// Flash scans. Metres, seconds, DN.
struct FlashScanSettings {
  std::size_t min_telemetry_frames = 60;  ///< frames with a pre-fit residual; fewer: failed
  std::size_t min_valid_pixels = 100;     ///< pixel returns; fewer: failed
  /// Telemetry against the frames: the channel may differ by this much from the recomputed one
  /// (float32 ranges) and the epochs by this much (CSV decimals).
  double telemetry_range_tolerance_m = 1e-3;
  double telemetry_epoch_tolerance_s = 1e-6;
  /// Registration target: the DTM voxelised at target_voxel_m (docs/pipeline.md: 10 cm) with one
  /// facet sample per voxel edge along a facet's longest side (reaches every voxel a 20 cm DTM
  /// crosses by more than a sliver; 1.5 cost 2.8x the samples), in the cloud's box plus
  /// target_margin_m, plus the OLA clouds within target_cloud_window_s of the scan.
  double target_voxel_m = 0.10;
  double target_samples_per_voxel = 1.0;
  double target_margin_m = 3.0;
  double target_cloud_window_s = 3600.0;
  std::size_t min_target_voxels = 100;  ///< smaller target, or fewer projected points: failed
  /// The rigid ICP of the strip (reported, not used): a narrow strip of metre-noise points is
  /// weakly constrained about its axis and may creep along it; 30 searches bound the cost. Its
  /// prior (docs/registration.md) holds what the strip cannot see: 1 m of translation (the range
  /// bias, a priori unknown to a metre, moves the cloud along the lines of sight) and 10 mdeg of
  /// rotation (a flash boresight is known a priori to a few mdeg; a roll of the strip about its
  /// axis, seen through a lever of a metre or two against metre noise, ended at 6-14 deg).
  /// 10 000 points: the prior holds all but the height and a tilt or two, which 10 000
  /// metre-noise points measure to a centimetre; the calibration ICP took the time saved.
  std::size_t max_icp_points = 10000;
  registration::IcpOptions icp = [] {
    registration::IcpOptions o;
    o.max_iterations = 30;
    o.prior_sigma_translation_m = 1.0;
    o.prior_sigma_rotation_rad = 10.0e-3 * 3.14159265358979323846 / 180.0;
    return o;
  }();
  /// The calibration ICP (docs/registration.md): range bias and boresight from the kept pixels
  /// (detected jump frames left out: the ICP does not estimate the jump size) against the
  /// target as a voxel plane map; a second estimate beside the GLS. It disagrees when a
  /// parameter differs from the GLS's by more than icp_agreement_sigmas combined sigmas: a
  /// warning naming the scan.
  /// At most this many pixels (uniform decimation): each exact projection costs ~11 us a pixel,
  /// and the frames' shared jitter, not the pixel count, bounds the bias's precision.
  std::size_t max_calibration_icp_pixels = 30000;
  registration::VoxelPlaneMapOptions calibration_icp_map;
  registration::CalibrationIcpOptions calibration_icp;
  double icp_agreement_sigmas = 3.0;
  double intensity_bin_dn = 100.0;  ///< residual-vs-intensity bins from 0 to intensity_max_dn
  double intensity_max_dn = 1500.0;
  double range_bin_m = 5.0;  ///< residual-vs-range bins
  /// The outlier gate (`outlier_5m`): 5 m from the terrain, or 5 SDs of the pixel's intensity
  /// class when wider (a noisy unit's core would otherwise be cut; docs/registration.md).
  registration::NoiseScaledGateOptions gate;
  registration::RangeJumpOptions jumps;
  registration::FlashCalibrationOptions calibration;
  std::vector<std::string> validate() const;
};

/// A limb-crossing scan (docs/pipeline.md, "Limb-crossing scans"). Residual bins: incidence
/// from 0 to incidence_max_deg in steps of incidence_bin_deg; range in steps of range_bin_m over
/// the scan's span (whole multiples). A missed return counts below missed_return_max_incidence_deg
/// (report.json `missed_return_rate`). Crossings: where the window centre's line of sight changes
/// from hitting the body to missing it (or back) between two frames of one file with the same
/// window at most crossing_max_gap_s apart, bisected on the model to crossing_tolerance_s. The
/// observed edge is fitted on the frames within edge_half_window_s of a crossing: the model's
/// pixel count is differentiated over +-edge_rate_step_s, at most edge_max_iterations
/// Gauss-Newton steps (stop under edge_tolerance_s). The crossing's partials are taken over
/// boresight_step_rad and size_step. AGC: a change of gain ends its settling once the gain has
/// not changed for agc_quiet_s. pixels.csv: at most max_pixel_rows rows (every k-th sample).
struct LimbScanSettings {
  double incidence_bin_deg = 10.0;
  double incidence_max_deg = 80.0;
  double range_bin_m = 20.0;
  double missed_return_max_incidence_deg = 60.0;
  double crossing_max_gap_s = 5.0;
  double crossing_tolerance_s = 1e-6;
  double edge_half_window_s = 20.0;
  double edge_rate_step_s = 0.05;
  int edge_max_iterations = 5;
  double edge_tolerance_s = 1e-4;
  double boresight_step_rad = 1e-4;
  /// The limb's position in the model is uncertain beyond the counts' noise: the DTM's facets
  /// cut the limb short by their sag (a 20 m facet on a 250 m body: 0.2 m, 0.2 mrad at 900 m)
  /// and the terrain at the limb is not the model's. An error of this angle per limb point,
  /// shared by the crossings whose limb points (the centre line of sight's last or first hit)
  /// lie within limb_point_group_m of each other (off and back across one limb): an inward
  /// shift makes the off crossing early and the on crossing late by the angle over the rate at
  /// which the boresight moves the crossing (|d t / d boresight|).
  double limb_position_sigma_rad = 0.2e-3;
  double limb_point_group_m = 20.0;
  double size_step = 1e-4;
  double agc_quiet_s = 5.0;
  std::size_t min_pixel_returns = 100;  ///< returns on the body; fewer: failed
  std::size_t max_pixel_rows = 200000;
  /// The ground-track figure's background: the DTM's hillshade on a global longitude-latitude
  /// grid of this cell (0.5 deg: 720 x 360 radial rays, a tenth of a second).
  double track_map_cell_deg = 0.5;
  registration::LimbPointingOptions pointing;
  std::vector<std::string> validate() const;
};

/// The per-scan figures' hillshade: rays straight down the map frame's up axis from
/// origin_height_m, over the cloud's extent plus margin_fraction of it (at least min_extent_m),
/// at most max_cells cells along the longer side and cells no finer than min_cell_m.
struct HillshadeSettings {
  double margin_fraction = 0.1;
  double min_extent_m = 5.0;
  double max_cells = 500.0;
  double min_cell_m = 0.05;
  int min_cells = 8;
  double origin_height_m = 200.0;
  std::vector<std::string> validate() const;
};

/// Which per-scan tables `xcal run` writes (`--tables`, docs/formats.md "Outputs of xcal run").
enum class TableSet {
  kAll,      ///< every table in full and the clouds as PLY too
  kSummary,  ///< every CSV cut to the rows the report's figures read; no PLY
};

/// The per-scan tables under OUT/scans/<id>/.
struct OutputSettings {
  TableSet tables = TableSet::kAll;
  /// With TableSet::kSummary a CSV of more data rows keeps every k-th row from the first,
  /// k = ceil(rows / summary_max_rows), and says so in a `#` line above its header: the rows
  /// scripts/report.py reads of the full table (its MAX_READ_ROWS), so the figures and their
  /// captions are the same as with every table in full.
  std::size_t summary_max_rows = 50000;
  std::vector<std::string> validate() const;
};

struct ScanSettings {
  OlaScanSettings ola;
  FlashScanSettings flash;
  LimbScanSettings limb;
  HillshadeSettings hillshade;
  OutputSettings outputs;
  /// prefixed "ola.", "flash.", "limb.", "hillshade.", "outputs."
  std::vector<std::string> validate() const;
};

/// Appends each message of `part` to *all, prefixed (`prefix` + message): the validate-and-join
/// loop of nested options.
void append_prefixed(std::vector<std::string>* all, const std::string& prefix,
                     const std::vector<std::string>& part);

}  // namespace xcal::pipelines
