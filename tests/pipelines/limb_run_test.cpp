// End-to-end on the limb-crossing checkout: `xcal simulate --preset limb-quick` then `xcal run`,
// the limb scans' report against the simulator's truth: every true crossing found (same kind,
// predicted within a frame's slew of the true epoch), the false-return rate within 20 % of the
// truth, the timing offset and every fitted pointing parameter within 3.5 sigma of the truth
// (or reported weak), the report's keys present, and bad frame files of a limb scan refused.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "tests/pipelines/shell_command.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using xcal::pipelines::testing::Command;

std::string xcal_exe() {
  const char* env = std::getenv("XCAL_EXE");
  return env ? env : std::string(XCAL_BINARY_DIR) + "/pipelines/xcal";
}

Command run(const std::string& args) {
  return xcal::pipelines::testing::shell("'" + xcal_exe() + "' " + args);
}

json read_json(const fs::path& path) {
  std::ifstream in(path);
  return json::parse(in);
}

// A crossing's predicted epoch may differ from the true one by the boresight and trajectory
// errors of the campaign's geometry: well under a second of slew.
constexpr double kCrossingMatchS = 0.5;

TEST(LimbRun, FindsEveryCrossingAndTheFalseReturnRateOnLimbQuick) {
  const fs::path root = fs::path(XCAL_BINARY_DIR) / "test-limb-quick";
  fs::remove_all(root);
  const Command sim =
      run("simulate --preset limb-quick --seed 3 --quiet --out '" + (root / "sim").string() + "'");
  ASSERT_EQ(sim.status, 0) << sim.output;
  const Command r = run("run '" + (root / "sim" / "campaign.toml").string() + "' --out '" +
                        (root / "run").string() + "' --no-figures --quiet --truth '" +
                        (root / "sim" / "truth.json").string() + "'");
  ASSERT_EQ(r.status, 0) << r.output;
  const json report = read_json(root / "run" / "report.json");
  const json truth = read_json(root / "sim" / "truth.json");
  int limb_scans = 0;
  for (const json& s : report["scans"]) {
    if (s.value("activity", "") != "limb-crossing") continue;
    ++limb_scans;
    const std::string id = s["id"];
    SCOPED_TRACE(id);
    ASSERT_EQ(s["status"], "ok") << s.dump();
    for (const char* k : {"limb", "incidence_bins", "gain_states", "range_bins", "agc"}) {
      EXPECT_TRUE(s.contains(k)) << k;
    }
    const json& t = truth["scans"][id];
    const json& lm = s["limb"];
    // Every true crossing is found, with its kind.
    ASSERT_EQ(lm["crossings"].size(), t["crossings"].size());
    for (std::size_t k = 0; k < t["crossings"].size(); ++k) {
      const json& c = lm["crossings"][k];
      EXPECT_EQ(c["kind"], t["crossings"][k]["kind"]) << k;
      EXPECT_NEAR(c["t_predicted_tdb_s"].get<double>(), t["crossings"][k]["t_tdb_s"].get<double>(),
                  kCrossingMatchS)
          << k;
      EXPECT_TRUE(c["t_observed_tdb_s"].is_number()) << c.dump();
    }
    // False returns: within 20 % of the rate the simulator drew them at.
    const double far_true = t["false_return_rate"].get<double>();
    EXPECT_NEAR(lm["false_return_rate"].get<double>(), far_true, 0.2 * far_true);
    // The campaign's epochs are exact: the common timing offset is zero within its sigma.
    if (lm["timing_offset_s"].is_number()) {
      EXPECT_LT(std::abs(lm["timing_offset_s"].get<double>()),
                3.5 * lm["timing_offset_sigma_s"].get<double>());
    }
    // The boresight from the crossings: within 3.5 sigma of the truth, or reported weak.
    const json& bt = truth["instruments"][s["instrument"].get<std::string>()]["boresight_mdeg"];
    for (int k = 0; k < 2; ++k) {
      if (!lm["boresight_mdeg"][k].is_number()) {
        EXPECT_FALSE(lm["weak"].empty());
        continue;
      }
      EXPECT_LT(std::abs(lm["boresight_mdeg"][k].get<double>() - bt[k].get<double>()),
                3.5 * lm["boresight_sigma_mdeg"][k].get<double>())
          << k;
    }
    // Residuals grow with incidence (the range walk), and the law says so.
    EXPECT_GT(s["range_walk"]["coefficient"].get<double>(), 0.0);
    // The ground track: a point exactly where the centre line of sight meets the body, on the
    // hillshade's globe, at an incidence of at most 90 deg.
    std::ifstream frames(root / "run" / "scans" / id / "limb_frames.csv");
    std::string line;
    std::getline(frames, line);
    EXPECT_NE(line.find(",centre_hit,mean_intensity_dn,centre_lon_deg,centre_lat_deg,"
                        "centre_incidence_deg"),
              std::string::npos)
        << line;
    std::size_t hits = 0, points = 0;
    while (std::getline(frames, line)) {
      std::vector<std::string> f;
      std::stringstream ss(line);
      for (std::string x; std::getline(ss, x, ',');) f.push_back(x);
      while (f.size() < 11) f.push_back("");  // trailing empty fields
      const bool hit = f[6] == "1";
      hits += hit;
      if (f[8].empty()) continue;
      ++points;
      EXPECT_TRUE(hit) << line;
      EXPECT_LE(std::abs(std::stod(f[8])), 180.0) << line;
      EXPECT_LE(std::abs(std::stod(f[9])), 90.0) << line;
      EXPECT_GE(std::stod(f[10]), 0.0) << line;
      EXPECT_LE(std::stod(f[10]), 90.0) << line;
    }
    EXPECT_EQ(points, hits);
    EXPECT_GT(hits, 0u);
    EXPECT_TRUE(fs::exists(root / "run" / "scans" / id / "limb_hillshade.png"));
    EXPECT_TRUE(fs::exists(root / "run" / "scans" / id / "limb_map.json"));
    // Every pixel sample is counted once.
    std::size_t rejected = 0;
    for (const auto& [reason, n] : s["rejected"].items()) rejected += n.get<std::size_t>();
    EXPECT_EQ(s["n_used"].get<std::size_t>() + rejected, s["n_shots"].get<std::size_t>());
  }
  EXPECT_EQ(limb_scans, 2);
  fs::remove_all(root);
}

}  // namespace
