// Access to the shared SPICE oracle (XCAL_SHARED_DATA_DIR "/spice": kernels written by the NAIF
// toolkit and reference.json, its own answers) for the spice_* tests.
#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

namespace xcal::lidar::spice::testing {

inline std::string spice_dir() { return std::string(XCAL_SHARED_DATA_DIR) + "/spice"; }
inline std::string kernel(const std::string& name) { return spice_dir() + "/" + name; }
inline bool have_spice_data() {
  return std::filesystem::exists(kernel("reference.json")) &&
         std::filesystem::exists(kernel("xcal_test.tm"));
}
inline const nlohmann::json& reference() {
  static const nlohmann::json j = [] {
    std::ifstream in(kernel("reference.json"));
    return nlohmann::json::parse(in);
  }();
  return j;
}

}  // namespace xcal::lidar::spice::testing

#define XCAL_REQUIRE_SPICE_DATA()                                                                 \
  do {                                                                                            \
    if (!::xcal::lidar::spice::testing::have_spice_data())                                        \
      GTEST_SKIP() << "shared SPICE data absent: " << ::xcal::lidar::spice::testing::spice_dir(); \
  } while (0)

#include "lidar/spice/kernel_set.hpp"

namespace xcal::lidar::spice::testing {

/// Every shared test kernel, loaded once through the meta-kernel.
inline const KernelSet& test_kernels() {
  static const KernelSet set = [] {
    KernelSet k;
    k.load(kernel("xcal_test.tm"));
    return k;
  }();
  return set;
}

}  // namespace xcal::lidar::spice::testing
