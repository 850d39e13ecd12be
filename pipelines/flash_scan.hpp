// One flash (GNC LIDAR) scan of `xcal run`: pre-fit of the un-filtered telemetry channel,
// range jumps and precision from that series, the trajectory corrected by the bracketing OLA
// scans, the pixels ray-traced and projected, outliers, the rigid ICP check against the
// voxelised DTM + OLA clouds, and the calibration fit (range bias, boresight, jump size, clock)
// on the line-of-sight residuals. docs/pipeline.md, "Flash scans".
#pragma once

#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "pipelines/run_context.hpp"
#include "pipelines/scan_results.hpp"
#include "registration/trajectory_correction.hpp"

namespace xcal::pipelines {

/// Calibrates one flash scan against the OLA anchors and clouds. Never throws for a scan that
/// cannot be calibrated (header.ok false, header.reason says why); throws lidar::InputError for
/// a bad file. Warnings are appended to *warnings, prefixed with the scan id.
FlashScanResult process_flash_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                                   const lidar::InstrumentConfig& instrument,
                                   const std::vector<registration::TrajectoryAnchor>& anchors,
                                   const std::vector<OlaCloud>& ola_clouds,
                                   std::vector<std::string>* warnings);

}  // namespace xcal::pipelines
