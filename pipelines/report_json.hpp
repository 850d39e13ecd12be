// The one place where results become report.json (docs/formats.md, "report.json"): a scan's
// entry from its typed result (a failed scan is the same code with the sections it did not reach
// written as null), the per-instrument combination, and the comparison with a simulated truth.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "pipelines/scan_results.hpp"

namespace xcal::pipelines {

/// What the per-instrument combination needs of a scan.
struct ScanEstimate {
  std::string instrument;
  bool ok = false;
  bool reference = false;  ///< a scanning LIDAR: its values are the campaign's a-priori ones
  double bias_m = std::numeric_limits<double>::quiet_NaN();
  double bias_sigma_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d boresight_sigma_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  double sg_sd_m = std::numeric_limits<double>::quiet_NaN();
  std::size_t jump_count = 0;
  double jump_size_m = std::numeric_limits<double>::quiet_NaN();
  double jump_size_sigma_m = std::numeric_limits<double>::quiet_NaN();
};

ScanEstimate scan_estimate(const OlaScanResult& r);
ScanEstimate scan_estimate(const FlashScanResult& r);

/// A scan's report.json entry; `tables` names the files written for it (omitted when null).
nlohmann::json scan_json(const OlaScanResult& r, const nlohmann::json& tables);
nlohmann::json scan_json(const FlashScanResult& r, const nlohmann::json& tables);

/// The `instruments` list: per instrument of the campaign the inverse-variance combination of its
/// calibrated scans (flash), or its reference values (scanning).
nlohmann::json instruments_json(const lidar::Campaign& campaign,
                                const std::vector<ScanEstimate>& scans);

/// report.json's `truth_comparison`: estimate, truth and error per instrument, SG SD against the
/// truth's noise per scan.
nlohmann::json truth_comparison_json(const nlohmann::json& truth, const nlohmann::json& instruments,
                                     const nlohmann::json& scans);

/// report.json's text: indented, and valid UTF-8 whatever a message quotes (a damaged file's
/// bytes in an error message are replaced by U+FFFD instead of making the report unwritable).
std::string report_text(const nlohmann::json& report);

/// A JSON number, or null when it does not exist (report.json is strict JSON).
nlohmann::json json_number(double v);

}  // namespace xcal::pipelines
