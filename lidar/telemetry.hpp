// Flash LIDAR range telemetry (docs/formats.md): the CSV of the un-filtered and filtered range
// channels per frame, the filtered channel's running mean, the telemetry line of sight and the
// check that a telemetry file agrees with the frames it summarises.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "lidar/flash_frames.hpp"

namespace xcal::lidar {

/// One telemetry line: a frame's emission epoch and its two range channels (NaN = no valid
/// return in the frame).
struct TelemetryRow {
  double t_emit_tdb_s = 0.0;
  double range_unfiltered_m = 0.0;
  double range_filtered_m = 0.0;
};

/// The CSV header line, exactly.
inline constexpr const char* kTelemetryHeader = "t_emit_tdb_s,range_unfiltered_m,range_filtered_m";

/// Reads a telemetry CSV: lines starting with '#' (after blanks) and blank lines are skipped;
/// the first other line must be kTelemetryHeader; then three comma-separated fields per line.
/// Ranges may be empty or "nan" (any case) -> NaN; the epoch must be a finite number, strictly
/// increasing. Throws InputError(path, "line L", ...) with L the physical 1-based line for a
/// non-number, a wrong column count, a wrong header, a non-increasing or non-finite time.
std::vector<TelemetryRow> read_telemetry_csv(const std::string& path);

/// Writes the header and one line per row, 17 significant digits ("%.17g", so that doubles
/// round-trip exactly), NaN as "nan"; whole or not at all.
void write_telemetry_csv(const std::string& path, const std::vector<TelemetryRow>& rows);

/// Trailing running mean of the last n frames (this one included), NaNs skipped: out[k] is the
/// mean of the finite values among unfiltered[max(0, k - n + 1) .. k]. The first n - 1 frames
/// average the frames available so far (frame 0 gets its own value); a window without a finite
/// value gives NaN. Throws std::invalid_argument for n < 1.
std::vector<double> filtered_channel(const std::vector<double>& unfiltered, int n = 10);

/// The telemetry's line of sight for a frame: the window's geometric centre, full-array
/// position (u0 + (W - 1) / 2, v0 + (H - 1) / 2), through flash_los_L.
Eigen::Vector3d telemetry_los_L(const FlashFrames& frames, std::size_t frame,
                                const InstrumentConfig& instrument);

/// Builds the telemetry rows a flash instrument would send for these frames
/// (unfiltered_channel, then filtered_channel with n = 10).
std::vector<TelemetryRow> telemetry_from_frames(const FlashFrames& frames, double threshold_dn);

/// How a telemetry file agrees with its frames.
struct TelemetryCheck {
  bool ok = false;                   ///< same count, all epochs and un-filtered ranges agree
  std::string message;               ///< the first disagreement in words, or "ok"
  std::size_t compared = 0;          ///< rows compared (min of rows and frames)
  std::size_t mismatched = 0;        ///< un-filtered ranges differing by > tolerance, or one NaN
  std::size_t epoch_mismatches = 0;  ///< |t_row - t_frame| > epoch_tolerance_s
  double max_abs_diff_m = 0.0;       ///< over the rows where both ranges are finite
};

/// Compares each row's un-filtered range with unfiltered_channel(frames, threshold_dn) (both
/// NaN agree) and its epoch with the frame's. The filtered channel is not compared (the
/// instrument's filter is shown, not used).
TelemetryCheck check_telemetry(const FlashFrames& frames, const std::vector<TelemetryRow>& rows,
                               double threshold_dn, double tolerance_m = 1e-3,
                               double epoch_tolerance_s = 1e-6);

}  // namespace xcal::lidar
