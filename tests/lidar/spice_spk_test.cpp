// SPK reading (lidar/spice/daf.hpp, kernel_set.hpp) against the NAIF toolkit's spkgeo and
// spkezr answers in the shared reference.json: every segment type of the test kernels, chains
// through centres, the priority of the later file, and every aberration correction.
#include <gtest/gtest.h>

#include <random>
#include <thread>

#include "lidar/spice/kernel_set.hpp"
#include "tests/lidar/spice_reference.hpp"

namespace xcal::lidar::spice {
namespace {

using testing::reference;
using testing::test_kernels;

constexpr double kPositionTolerance_m = 1e-3;
constexpr double kVelocityTolerance_m_s = 1e-6;

void expect_state(const StateResult& r, const nlohmann::json& e, double pos_tol_m,
                  double vel_tol_m_s) {
  ASSERT_TRUE(r.ok()) << r.message;
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(r.position_m[k], e["state_km"][k].get<double>() * 1000.0, pos_tol_m) << e.dump();
    EXPECT_NEAR(r.velocity_m_s[k], e["state_km"][k + 3].get<double>() * 1000.0, vel_tol_m_s)
        << e.dump();
  }
}

TEST(SpiceSpk, SpkgeoStatesMatchToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  int n = 0;
  for (const auto& e : reference()["spkgeo"]) {
    const StateResult r = k.state(e["target"], e["observer"], e["et"], e["frame"]);
    expect_state(r, e, kPositionTolerance_m, kVelocityTolerance_m_s);
    EXPECT_NEAR(r.light_time_s, e["lt_s"].get<double>(), 1e-12);
    ++n;
  }
  EXPECT_EQ(n, 67);
}

TEST(SpiceSpk, SpkezrCorrectionsMatchToolkit) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  for (const auto& e : reference()["spkezr"]) {
    const int target = *k.body_id(e["target"]), observer = *k.body_id(e["observer"]);
    const StateResult r =
        k.state_corrected(target, observer, e["frame"], parse_aberration(e["abcorr"]), e["et"]);
    expect_state(r, e, kPositionTolerance_m, kVelocityTolerance_m_s);
    EXPECT_NEAR(r.light_time_s, e["lt_s"].get<double>(), 1e-12) << e["abcorr"];
  }
}

TEST(SpiceSpk, LaterFileWinsWhereSegmentsOverlap) {
  XCAL_REQUIRE_SPICE_DATA();
  // File B's type 9 segment of -64 covers ET0+1 d .. ET0+1.5 d over file A's type 13: there the
  // full set gives B's state exactly, elsewhere A's.
  KernelSet a_only, b_only, b_then_a;
  a_only.load(testing::kernel("xcal_test_a.bsp"));
  b_only.load(testing::kernel("xcal_test_b.bsp"));
  b_then_a.load(testing::kernel("xcal_test_b.bsp"));
  b_then_a.load(testing::kernel("xcal_test_a.bsp"));
  const KernelSet& both = test_kernels();
  const double inside = 615643200.0 + 86400.0 + 3600.0, outside = inside + 86400.0;
  const StateResult a = a_only.state(-64, 2101955, inside), b = b_only.state(-64, 2101955, inside);
  const StateResult ab = both.state(-64, 2101955, inside);
  ASSERT_TRUE(a.ok() && b.ok() && ab.ok());
  EXPECT_GT((a.position_m - b.position_m).norm(), 0.1);
  EXPECT_EQ(ab.position_m, b.position_m);
  EXPECT_EQ(ab.velocity_m_s, b.velocity_m_s);
  // Loaded the other way round, A wins.
  EXPECT_EQ(b_then_a.state(-64, 2101955, inside).position_m, a.position_m);
  EXPECT_EQ(both.state(-64, 2101955, outside).position_m,
            a_only.state(-64, 2101955, outside).position_m);
}

TEST(SpiceSpk, SweepAcrossThePriorityWindowPicksTheWinnerEveryTime) {
  XCAL_REQUIRE_SPICE_DATA();
  // Time-ordered lookups (the per-thread segment cache's case) across both edges of file B's
  // window: each state equals the single-file answer of the file that wins there.
  KernelSet a_only, b_only;
  a_only.load(testing::kernel("xcal_test_a.bsp"));
  b_only.load(testing::kernel("xcal_test_b.bsp"));
  const KernelSet& both = test_kernels();
  const double b_start = 615643200.0 + 86400.0, b_end = b_start + 43200.0;
  for (const double edge : {b_start, b_end}) {
    for (double dt = -5.0; dt <= 5.0; dt += 0.25) {
      const double et = edge + dt;
      const bool in_b = et >= b_start && et <= b_end;
      const StateResult got = both.state(-64, 2101955, et);
      const StateResult want = (in_b ? b_only : a_only).state(-64, 2101955, et);
      ASSERT_TRUE(got.ok() && want.ok());
      EXPECT_EQ(got.position_m, want.position_m) << et;
    }
  }
}

TEST(SpiceSpk, ConcurrentLookupsEqualSerialOnes) {
  XCAL_REQUIRE_SPICE_DATA();
  const KernelSet& k = test_kernels();
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(615643200.0 + 700.0, 615643200.0 + 2.9 * 86400.0);
  std::vector<double> epochs(4000);
  for (double& e : epochs) e = u(rng);
  std::vector<Eigen::Vector3d> serial(epochs.size());
  for (std::size_t i = 0; i < epochs.size(); ++i) serial[i] = k.state(-64, 0, epochs[i]).position_m;
  std::vector<Eigen::Vector3d> parallel(epochs.size());
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (std::size_t i = t; i < epochs.size(); i += 4)
        parallel[i] = k.state(-64, 0, epochs[i]).position_m;
    });
  }
  for (auto& th : threads) th.join();
  for (std::size_t i = 0; i < epochs.size(); ++i) ASSERT_EQ(parallel[i], serial[i]) << i;
}

TEST(SpiceSpk, TransmissionFormsWithoutReferenceEntriesAgreeWithTheirPeers) {
  XCAL_REQUIRE_SPICE_DATA();
  // At 1 km the light time converges in one step: XLT = XCN and XLT+S = XCN+S (the latter in
  // reference.json); transmission and reception light times differ by the range rate's share.
  const KernelSet& k = test_kernels();
  for (const auto& e : reference()["spkezr"]) {
    if (e["abcorr"] != "XCN+S") continue;
    const double et = e["et"];
    const StateResult xlt = k.state_corrected(2101955, -64, "J2000", Aberration::kXlt, et);
    const StateResult xcn = k.state_corrected(2101955, -64, "J2000", Aberration::kXcn, et);
    const StateResult xlts = k.state_corrected(2101955, -64, "J2000", Aberration::kXltS, et);
    ASSERT_TRUE(xlt.ok() && xcn.ok() && xlts.ok());
    EXPECT_LT((xlt.position_m - xcn.position_m).norm(), 1e-9);
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(xlts.position_m[c], e["state_km"][c].get<double>() * 1000.0,
                  kPositionTolerance_m);
    EXPECT_NEAR(xlt.light_time_s, e["lt_s"].get<double>(), 1e-12);
  }
}

TEST(SpiceSpk, OutsideCoverageIsAStatusNotAnException) {
  XCAL_REQUIRE_SPICE_DATA();
  const StateResult r = test_kernels().state(-64, 2101955, 615643200.0 - 10.0);
  EXPECT_EQ(r.status, SpiceStatus::kOutsideEphemeris);
  EXPECT_NE(r.message.find("-64"), std::string::npos);
}

}  // namespace
}  // namespace xcal::lidar::spice
