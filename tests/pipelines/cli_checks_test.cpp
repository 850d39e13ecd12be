// `xcal run`'s paths are checked before any work, each message naming its flag.
#include "pipelines/cli_checks.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

namespace xcal::pipelines {
namespace {

namespace fs = std::filesystem;

struct TempDir {
  fs::path path;
  TempDir() {
    path = fs::temp_directory_path() /
           ("xcal_cli_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() { fs::remove_all(path); }
};

void touch(const fs::path& p) { std::ofstream(p) << "x\n"; }

bool any_contains(const std::vector<std::string>& v, const std::string& s) {
  for (const auto& m : v)
    if (m.find(s) != std::string::npos) return true;
  return false;
}

TEST(CliChecks, NamesTheFlagOfEveryBadPath) {
  TempDir d;
  touch(d.path / "campaign.toml");
  touch(d.path / "a_file");
  const auto e = check_run_paths({(d.path / "missing.toml").string(), (d.path / "a_file").string(),
                                  (d.path / "no_truth.json").string(), "", false});
  ASSERT_EQ(e.size(), 3u);
  EXPECT_TRUE(any_contains(e, "CAMPAIGN: ")) << e[0];
  EXPECT_TRUE(any_contains(e, "--truth: ")) << e[1];
  EXPECT_TRUE(any_contains(e, "--out: ")) << e[2];
  EXPECT_TRUE(any_contains(e, "is not a folder"));
}

TEST(CliChecks, AFolderGivenAsCampaignSuggestsItsToml) {
  TempDir d;
  touch(d.path / "campaign.toml");
  const auto e = check_run_paths({d.path.string(), (d.path / "out").string(), "", "", false});
  ASSERT_EQ(e.size(), 1u);
  EXPECT_NE(e[0].find("did you mean " + (d.path / "campaign.toml").string()), std::string::npos)
      << e[0];
}

TEST(CliChecks, APreviousRunIsRefusedWithoutForceAndClearedWithIt) {
  TempDir d;
  touch(d.path / "campaign.toml");
  const fs::path out = d.path / "out";
  fs::create_directories(out / "scans" / "OLA-01");
  touch(out / "report.json");
  touch(out / "scans" / "OLA-01" / "prefit.csv");
  const RunPaths paths{(d.path / "campaign.toml").string(), out.string(), "", "", false};
  const auto e = check_run_paths(paths);
  ASSERT_EQ(e.size(), 1u);
  EXPECT_NE(e[0].find("--force"), std::string::npos) << e[0];
  RunPaths forced = paths;
  forced.force = true;
  EXPECT_TRUE(check_run_paths(forced).empty());
  clear_previous_run(out.string());
  EXPECT_TRUE(fs::is_empty(out));
  // A folder that holds no previous run is left alone.
  touch(out / "notes.txt");
  clear_previous_run(out.string());
  EXPECT_TRUE(fs::exists(out / "notes.txt"));
}

}  // namespace
}  // namespace xcal::pipelines
