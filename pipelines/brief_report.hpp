// The terminal summary of `xcal run` (Ceres' BriefReport beside its Summary): one line per scan
// and per instrument, read off report.json so that the text and the file cannot disagree. Fixed
// decimals per unit (m: 3, mdeg: 2), a sigma beside every estimate, reference instruments said
// to be a priori.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace xcal::pipelines {

/// The summary table: a header, a line per scan, a blank line, a line per instrument, and the
/// run's scan count and wall time.
std::string brief_report(const nlohmann::json& report, double wall_s);

}  // namespace xcal::pipelines
