// The calibration product of `xcal run --write-calibrated FILE`: the campaign again, with each
// calibrated flash LIDAR's a-priori range bias and boresight replaced by the run's estimates (the
// per-instrument combination of report.json `instruments`), their sigmas as comments, so that a
// team loads it next time (docs/formats.md, "The calibration product").
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "lidar/campaign.hpp"

namespace xcal::pipelines {

/// Writes the calibrated campaign to `path` (whole or not at all; paths relative to its folder).
/// An instrument without an estimate keeps its a-priori values (said in the header comment).
/// For a SPICE campaign whose calibrated flash LIDARs have a `spice_frame` (a TK frame), also
/// writes calibrated_fk_path(path): an FK fragment redefining each such frame with the boresight
/// estimate folded in, for the mission's SPICE users (docs/formats.md).
void write_calibrated_campaign(const lidar::Campaign& campaign, const nlohmann::json& instruments,
                               const std::string& path);

/// FILE with its extension replaced by ".tf": where the FK fragment goes.
std::string calibrated_fk_path(const std::string& campaign_path);

}  // namespace xcal::pipelines
