// The Snakemake workflow (pipelines/workflows/Snakefile): two quick seeds simulated and run on
// local cores, then one summary table and figure across them whose estimates agree with each
// campaign's truth. Skipped when snakemake is not installed (scripts/setup.sh installs it).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "tests/pipelines/shell_command.hpp"

namespace {

namespace fs = std::filesystem;

using xcal::pipelines::testing::Command;
using xcal::pipelines::testing::shell;

std::vector<std::map<std::string, std::string>> read_csv(const fs::path& path) {
  std::ifstream in(path);
  std::string line;
  std::vector<std::string> header;
  std::vector<std::map<std::string, std::string>> rows;
  auto split = [](const std::string& s) {
    std::vector<std::string> out;
    std::stringstream ss(s);
    std::string f;
    while (std::getline(ss, f, ',')) out.push_back(f);
    if (!s.empty() && s.back() == ',') out.emplace_back();
    return out;
  };
  while (std::getline(in, line)) {
    if (header.empty()) {
      header = split(line);
      continue;
    }
    const auto f = split(line);
    std::map<std::string, std::string> row;
    for (std::size_t i = 0; i < header.size() && i < f.size(); ++i) row[header[i]] = f[i];
    rows.push_back(row);
  }
  return rows;
}

TEST(Workflow, SimulatesRunsAndSummarisesSeveralSeeds) {
  if (shell("command -v snakemake").status != 0) GTEST_SKIP() << "snakemake is not installed";
  const fs::path out = fs::path(XCAL_BINARY_DIR) / ("test-workflow-" + std::to_string(getpid()));
  fs::remove_all(out);
  const std::string cmd = "snakemake -s '" + std::string(XCAL_SOURCE_DIR) +
                          "/pipelines/workflows/Snakefile' --cores 2 --directory '" +
                          out.string() + "' --config out='" + out.string() +
                          "' seeds=3-4 preset=quick xcal='" + std::string(XCAL_BINARY_DIR) +
                          "/pipelines/xcal'";
  const Command c = shell(cmd);
  ASSERT_EQ(c.status, 0) << c.output;
  ASSERT_TRUE(fs::exists(out / "summary.png"));
  EXPECT_GT(fs::file_size(out / "summary.png"), 10000u);
  const auto rows = read_csv(out / "summary.csv");
  ASSERT_EQ(rows.size(), 10u);  // 2 campaigns x (3 OLA + 2 GNC scans)
  int flash = 0;
  for (const auto& r : rows) {
    EXPECT_EQ(r.at("status"), "ok") << r.at("campaign") << " " << r.at("scan");
    if (r.at("kind") != "flash") continue;
    ++flash;
    for (const char* k : {"bias_error_sigmas", "dx_error_sigmas", "dy_error_sigmas"}) {
      ASSERT_FALSE(r.at(k).empty()) << k;
      EXPECT_LT(std::abs(std::stod(r.at(k))), 4.0) << r.at("campaign") << " " << r.at("scan");
    }
  }
  EXPECT_EQ(flash, 4);
  // Run again: nothing to do (every output is newer than its inputs).
  const Command again = shell(cmd + " --dry-run --quiet");
  EXPECT_EQ(again.status, 0) << again.output;
  EXPECT_EQ(again.output.find("rule run"), std::string::npos) << again.output;
  fs::remove_all(out);
}

}  // namespace
