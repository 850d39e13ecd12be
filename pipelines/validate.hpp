// `xcal validate CAMPAIGN`: everything a run would read, checked without tracing a ray: the
// campaign file, the ephemerides and attitude, every shape model, every scan's files decoded (the
// flash files through the isolated decoder), the telemetry against its frames, and the epochs of
// the valid shots against the ephemeris and attitude spans. Seconds on the quick preset.
#pragma once

#include <string>
#include <vector>

#include "pipelines/isolated_decode.hpp"

namespace xcal::pipelines {

struct ValidateOptions {
  std::string campaign_path;
  IsolationOptions decoder;  ///< how the flash files are decoded (as `xcal run` would)
};

/// One line per checked thing.
struct ValidateItem {
  std::string what;  ///< "campaign", "dtm <path>", "scan <id>"
  bool ok = false;
  std::string message;  ///< counts and spans when ok; the error (file and place) otherwise
};

struct ValidateSummary {
  std::vector<ValidateItem> items;
  int exit_status = 0;       ///< 0 all ok, 2 bad input somewhere
  std::string text() const;  ///< the items as aligned lines
};

/// Never throws for bad input: each problem is an item (a campaign that cannot be read is the
/// only item then).
ValidateSummary validate_campaign(const ValidateOptions& options);

}  // namespace xcal::pipelines
