// Checks of `xcal run`'s paths before any work (a mistyped path fails in milliseconds, not after
// the run): each message names the flag or argument, e.g. "--out: /tmp/x holds a previous run
// (report.json); pass --force to replace it".
#pragma once

#include <string>
#include <vector>

namespace xcal::pipelines {

struct RunPaths {
  std::string campaign_path;    ///< the positional CAMPAIGN argument
  std::string out_dir;          ///< --out
  std::string truth_path;       ///< --truth (may be empty)
  std::string calibrated_path;  ///< --write-calibrated (may be empty)
  bool force = false;           ///< --force: an --out holding a previous run is cleared
};

/// One message per problem: CAMPAIGN missing, a folder (naming its campaign.toml when it has
/// one) or unreadable; --truth missing or unreadable; --out a file, not creatable, or holding a
/// previous run (report.json or scans/) without --force.
std::vector<std::string> check_run_paths(const RunPaths& paths);

/// The CAMPAIGN argument alone (for `xcal validate`): missing, a folder or unreadable.
std::vector<std::string> check_campaign_path(const std::string& campaign_path);

/// With --force: removes everything inside an --out that holds a previous run (only then), so
/// that no stale table survives. Throws std::filesystem::filesystem_error on failure.
void clear_previous_run(const std::string& out_dir);

}  // namespace xcal::pipelines
