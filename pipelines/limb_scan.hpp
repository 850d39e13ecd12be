// One limb-crossing scan of `xcal run` (`activity = "limb-crossing"`; docs/pipeline.md,
// "Limb-crossing scans"): every pixel sample of every frame file ray-traced with the campaign's
// geometry, predicted hit or miss against the return seen, the window centre's limb crossings
// (predicted by bisection, observed from the frames' edge, sub-frame) and the pointing they
// imply, residuals by incidence, range and gain, the range-walk law, and the AGC's settling.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "pipelines/run_context.hpp"
#include "pipelines/scan_results.hpp"

namespace xcal::pipelines {

/// The instrument's cross-calibration in this campaign (the combination of its calibrated
/// cross-calibration scans), NaN where it has none.
struct InstrumentCalibration {
  double range_bias_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d boresight_sigma_mdeg =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
};

/// Analyses one limb-crossing scan. Never throws for a scan that cannot be analysed
/// (header.ok false with the reason); throws lidar::InputError for a bad file (frame files of
/// the scan that overlap in time or name another instrument included). Warnings are appended
/// to *warnings, prefixed with the scan id.
FlashScanResult process_limb_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                                  const lidar::InstrumentConfig& instrument,
                                  const InstrumentCalibration& calibration,
                                  std::vector<std::string>* warnings);

}  // namespace xcal::pipelines
