#include "pipelines/cli_checks.hpp"

#include <filesystem>
#include <fstream>
#include <system_error>

namespace xcal::pipelines {

namespace fs = std::filesystem;

namespace {

bool readable_file(const std::string& path) {
  std::ifstream in(path);
  return static_cast<bool>(in);
}

bool holds_previous_run(const fs::path& out) {
  std::error_code ec;
  return fs::exists(out / "report.json", ec) || fs::exists(out / "scans", ec);
}

void check_campaign(const std::string& path, std::vector<std::string>* e) {
  std::error_code ec;
  if (path.empty()) {
    e->push_back("CAMPAIGN: name a campaign.toml");
  } else if (!fs::exists(path, ec)) {
    e->push_back("CAMPAIGN: " + path + " does not exist");
  } else if (fs::is_directory(path, ec)) {
    const fs::path toml = fs::path(path) / "campaign.toml";
    e->push_back("CAMPAIGN: " + path + " is a folder" +
                 (fs::exists(toml, ec) ? "; did you mean " + toml.string() + "?"
                                       : ": name the campaign.toml inside it"));
  } else if (!readable_file(path)) {
    e->push_back("CAMPAIGN: cannot read " + path);
  }
}

void check_out(const std::string& out_dir, bool force, std::vector<std::string>* e) {
  std::error_code ec;
  if (out_dir.empty()) {
    e->push_back("--out: name an output folder");
    return;
  }
  const fs::path out(out_dir);
  if (fs::exists(out, ec)) {
    if (!fs::is_directory(out, ec)) {
      e->push_back("--out: " + out_dir + " exists and is not a folder");
    } else if (holds_previous_run(out) && !force) {
      e->push_back("--out: " + out_dir +
                   " holds a previous run (report.json or scans/); pass --force to replace it");
    }
    return;
  }
  // The nearest existing ancestor must be a folder we can create in.
  fs::path parent = fs::absolute(out, ec).parent_path();
  while (!parent.empty() && !fs::exists(parent, ec) && parent != parent.parent_path())
    parent = parent.parent_path();
  if (!fs::is_directory(parent, ec)) {
    e->push_back("--out: cannot create " + out_dir + " (" + parent.string() + " is not a folder)");
  }
}

}  // namespace

std::vector<std::string> check_run_paths(const RunPaths& paths) {
  std::vector<std::string> e;
  check_campaign(paths.campaign_path, &e);
  if (!paths.truth_path.empty()) {
    std::error_code ec;
    if (!fs::exists(paths.truth_path, ec)) {
      e.push_back("--truth: " + paths.truth_path + " does not exist");
    } else if (fs::is_directory(paths.truth_path, ec) || !readable_file(paths.truth_path)) {
      e.push_back("--truth: cannot read " + paths.truth_path + " (name a truth.json)");
    }
  }
  check_out(paths.out_dir, paths.force, &e);
  if (!paths.calibrated_path.empty()) {
    std::error_code ec;
    const fs::path parent = fs::absolute(paths.calibrated_path, ec).parent_path();
    if (fs::is_directory(paths.calibrated_path, ec)) {
      e.push_back("--write-calibrated: " + paths.calibrated_path + " is a folder: name a file");
    } else if (!fs::is_directory(parent, ec)) {
      e.push_back("--write-calibrated: the folder " + parent.string() + " does not exist");
    }
  }
  return e;
}

std::vector<std::string> check_campaign_path(const std::string& campaign_path) {
  std::vector<std::string> e;
  check_campaign(campaign_path, &e);
  return e;
}

void clear_previous_run(const std::string& out_dir) {
  const fs::path out(out_dir);
  if (!fs::is_directory(out) || !holds_previous_run(out)) return;
  for (const auto& entry : fs::directory_iterator(out)) fs::remove_all(entry.path());
}

}  // namespace xcal::pipelines
