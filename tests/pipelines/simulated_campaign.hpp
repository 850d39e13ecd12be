// A test suite on one campaign simulated by simulate_campaign (once per suite, into a temporary
// folder removed afterwards): its summary, its truth in memory and as truth.json, and the
// campaign as the project's reader loads it. Shared by the tests of `xcal simulate`.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "lidar/campaign.hpp"
#include "pipelines/simulate.hpp"

namespace xcal::pipelines::testing {

/// Base of a fixture: Suite (the fixture itself, so that every suite has a campaign of its own)
/// calls simulate() from its SetUpTestSuite; TearDownTestSuite removes the folder.
template <typename Suite>
class SimulatedCampaignTest : public ::testing::Test {
 protected:
  /// Simulates `preset` with `seed` into TempDir()/<folder>_<pid>.
  static void simulate(const std::string& preset, const std::string& folder, int seed = 1) {
    dir_ = new std::string(::testing::TempDir() + "/" + folder + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(*dir_);
    SimulateOptions options;
    options.preset = preset;
    options.seed = seed;
    options.out_dir = *dir_;
    options.progress = false;
    truth_ = new std::shared_ptr<SimulationTruth>();
    summary_ = new SimulateSummary(simulate_campaign(options, truth_));
    std::ifstream in(summary_->truth_path);
    truth_json_ = new nlohmann::json(nlohmann::json::parse(in));
    campaign_ = new lidar::Campaign(lidar::load_campaign(summary_->campaign_path));
  }
  static void TearDownTestSuite() {
    std::filesystem::remove_all(*dir_);
    delete campaign_;
    delete truth_json_;
    delete summary_;
    delete truth_;
    delete dir_;
  }
  static const SimulationTruth& truth() { return **truth_; }
  static const nlohmann::json& tj() { return *truth_json_; }
  static const lidar::ScanConfig& scan(const std::string& id) {
    for (const auto& s : campaign_->scans)
      if (s.id == id) return s;
    throw std::out_of_range(id);
  }

  static inline std::string* dir_ = nullptr;
  static inline std::shared_ptr<SimulationTruth>* truth_ = nullptr;
  static inline SimulateSummary* summary_ = nullptr;
  static inline nlohmann::json* truth_json_ = nullptr;
  static inline lidar::Campaign* campaign_ = nullptr;
};

}  // namespace xcal::pipelines::testing
