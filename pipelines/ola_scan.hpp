// One OLA (scanning LIDAR) scan of `xcal run`: OLA is the reference. Its ray-traced residuals
// measure the trajectory error at its epoch (the anchor), its projected cloud joins the
// registration targets of the flash scans it brackets, and its precision after the trajectory
// correction is its Table-3 number. docs/pipeline.md, "OLA scans".
#pragma once

#include <string>
#include <vector>

#include "lidar/campaign.hpp"
#include "pipelines/run_context.hpp"
#include "pipelines/scan_results.hpp"

namespace xcal::pipelines {

/// Decodes, pre-fits, fits the trajectory correction, measures the precision, projects the cloud
/// and checks its registration. Never throws for a scan that cannot be calibrated (header.ok
/// false, header.reason says why); throws lidar::InputError for a bad file. Warnings (a partial
/// record, a trajectory not estimated) are appended to *warnings, prefixed with the scan id.
OlaScanResult process_ola_scan(const RunContext& ctx, const lidar::ScanConfig& scan,
                               const lidar::InstrumentConfig& instrument,
                               std::vector<std::string>* warnings);

}  // namespace xcal::pipelines
