// `xcal run`: the whole calibration of a campaign (docs/pipeline.md): decode, pre-fit,
// trajectory correction from OLA, outliers, registration, estimation, range jumps, precision,
// requirement, and the report (report.json, report.html, per-scan tables and clouds).
#pragma once

#include <string>
#include <vector>

#include "pipelines/scan_settings.hpp"
#include "pipelines/isolated_decode.hpp"

namespace xcal::pipelines {

struct RunOptions {
  std::string campaign_path;  ///< campaign.toml
  std::string out_dir;        ///< everything is written below it, nothing elsewhere
  int threads = 0;            ///< 0: all cores; results do not depend on it
  bool progress = true;       ///< progress lines on stderr when it is a terminal
  bool figures = true;        ///< run scripts/report.py for the figures of report.html
  std::string truth_path;     ///< optional truth.json of a simulated campaign, for comparison
  /// Optional: the calibration product, a campaign.toml whose flash a-priori values are this
  /// run's estimates (`--write-calibrated`, pipelines/calibration_product.hpp).
  std::string write_calibrated_path;
  /// Every threshold of the scan stages (gates, decimations, voxel sizes, bins, iteration
  /// limits) and the estimators' options, e.g. settings.flash.calibration.clock for the flash
  /// clock-drift terms (`--estimate-clock`).
  ScanSettings settings;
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
/// ephemerides, the DTMs, the truth file) cannot be read: nothing can be calibrated then. A scan
/// whose own files are bad is reported "failed" with the error and the run goes on (exit status
/// 2). Throws std::invalid_argument when options.validate() is not empty.
RunSummary run_campaign(const RunOptions& options);

/// `xcal report OUT`: renders OUT/report.html again from OUT/report.json and the tables under
/// OUT/scans (scripts/report.py), e.g. after a change of the figures. Throws lidar::InputError
/// when OUT/report.json is missing or not JSON.
RunSummary render_report(const std::string& out_dir, bool progress);

}  // namespace xcal::pipelines
