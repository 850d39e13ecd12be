// The one place that writes a scan's tables, clouds and hillshade (docs/formats.md, "Outputs"):
// prefit.csv, pixels.csv, registered.csv/.ply, the bins, hillshade.png and map.json under
// OUT/scans/<id>/, each written whole (temporary file, then rename). The only user of OpenCV in
// pipelines/.
#pragma once

#include <nlohmann/json.hpp>

#include "pipelines/run_context.hpp"
#include "pipelines/scan_results.hpp"

namespace xcal::pipelines {

/// Writes the scan's files and returns report.json's `tables` entry (file names by role).
nlohmann::json write_scan_outputs(const RunContext& ctx, const OlaScanResult& r);
nlohmann::json write_scan_outputs(const RunContext& ctx, const FlashScanResult& r);

}  // namespace xcal::pipelines
