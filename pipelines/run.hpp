// `xcal run`: the whole calibration of a campaign (SPEC section 9): decode, pre-fit, trajectory
// correction from OLA, outliers, registration, estimation, range jumps, precision, requirement,
// and the report (report.json, report.html, per-scan tables and clouds). See docs/pipeline.md.
#pragma once

#include <string>
#include <vector>

#include "pipelines/isolated_decode.hpp"

namespace xcal::pipelines {

struct RunOptions {
  std::string campaign_path;  ///< campaign.toml
  std::string out_dir;        ///< everything is written below it, nothing elsewhere
  int threads = 0;            ///< 0: all cores; results do not depend on it
  bool progress = true;       ///< progress lines on stderr when it is a terminal
  bool figures = true;        ///< run scripts/report.py for the figures of report.html
  std::string truth_path;     ///< optional truth.json of a simulated campaign, for comparison
  std::size_t max_ola_prefit_rows = 200000;  ///< OLA rows in prefit.csv (uniform decimation)
  std::size_t max_ola_fit_shots = 120000;    ///< OLA shots in the trajectory fit (decimation)
  /// OLA shots re-traced for the precision after the trajectory correction: whole blocks of
  /// consecutive shots (the SG window needs neighbours), evenly spread over the scan. >= 1000.
  std::size_t max_ola_precision_shots = 400000;
  /// Flash clock-drift terms estimated in the GLS with bias and boresight: "none" (the
  /// campaign's clock is kept), "linear" (b) or "quadratic" (a and b). The offset c is not
  /// separable from the range bias: drift only enters the range through RTLT (b + 2 a u).
  std::string estimate_clock = "none";
  /// Flash points in the ICP (uniform decimation; the ICP is reported, not used). >= 1000.
  std::size_t max_flash_icp_points = 20000;
  /// The flash decoder's child process and its limits (`--decoder-memory-mb`,
  /// `--decoder-timeout-s`, `--no-isolation`); results do not depend on it.
  IsolationOptions decoder;
  std::vector<std::string> validate() const;
};

struct RunSummary {
  int exit_status = 0;  ///< 0 done, 2 bad input (some scan's file), 1 internal failure
  std::string report_json;
  std::string report_html;
  std::vector<std::string> errors;  ///< one line each: file and record/line/dataset
  std::vector<std::string> warnings;
  std::string summary_table;  ///< the table printed on stdout at the end
};

/// Runs the pipeline. Throws lidar::InputError when the campaign itself (campaign.toml, the
/// ephemerides, the DTMs) cannot be read: nothing can be calibrated then. A scan whose own
/// files are bad is reported "failed" with the error and the run goes on (exit status 2).
RunSummary run_campaign(const RunOptions& options);

}  // namespace xcal::pipelines
