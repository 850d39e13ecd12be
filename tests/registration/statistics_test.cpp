// Robust statistics, binned statistics, the requirement check and the weighted combination,
// against hand-computed values (numpy's conventions where numpy defines one).
#include "registration/statistics.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <vector>

namespace xcal::registration {
namespace {

constexpr double kExact = 1e-12;
const double kNaN = std::numeric_limits<double>::quiet_NaN();

TEST(Median, TakesTheMiddleOrTheMeanOfTheTwoMiddlesSkippingNan) {
  EXPECT_DOUBLE_EQ(median({5.0, 1.0, 3.0}), 3.0);
  EXPECT_DOUBLE_EQ(median({4.0, 1.0, 3.0, 2.0}), 2.5);
  EXPECT_DOUBLE_EQ(median({kNaN, 4.0, 1.0, kNaN, 3.0, 2.0}), 2.5);
  EXPECT_TRUE(std::isnan(median({})));
  EXPECT_TRUE(std::isnan(median({kNaN})));
}

TEST(MadSd, IsScaledMadByHandAndTheSdOnGaussianNoise) {
  // median 3, |x - 3| = {2, 1, 0, 1, 97}, their median 1: 1.4826. The outlier does not count.
  EXPECT_NEAR(mad_sd({1.0, 2.0, 3.0, 4.0, 100.0}), 1.4826, kExact);
  std::mt19937_64 rng(3);
  std::normal_distribution<double> g(10.0, 0.7);
  std::vector<double> v(100000);
  for (double& x : v) x = g(rng);
  // Sampling SD of the MAD estimate: about 1.17 x 0.7 / sqrt(n) = 0.0026; 4 of it.
  EXPECT_NEAR(mad_sd(v), 0.7, 0.011);
  EXPECT_TRUE(std::isnan(mad_sd({})));
}

TEST(MeanSd, IsDdofZeroAndTwoPass) {
  // The textbook population example: mean 5, SD 2.
  const MeanSd a = mean_sd({2, 4, 4, 4, 5, 5, 7, 9});
  EXPECT_DOUBLE_EQ(a.mean, 5.0);
  EXPECT_DOUBLE_EQ(a.sd, 2.0);
  EXPECT_EQ(a.n, 8u);
  // Offsets near 1e9 (epochs, absolute ranges) cancel catastrophically in a one-pass formula.
  const MeanSd b =
      mean_sd({1e9 + 2, 1e9 + 4, 1e9 + 4, 1e9 + 4, 1e9 + 5, 1e9 + 5, 1e9 + 7, 1e9 + 9, kNaN});
  EXPECT_NEAR(b.sd, 2.0, 1e-6);
  EXPECT_EQ(b.n, 8u);
  EXPECT_TRUE(std::isnan(mean_sd({kNaN}).mean));
  EXPECT_EQ(mean_sd({}).n, 0u);
}

TEST(Percentile, InterpolatesLinearlyLikeNumpy) {
  // numpy.percentile([1, 2, 3, 4], q): rank q/100 x 3.
  const std::vector<double> v = {4.0, 1.0, 3.0, 2.0};
  EXPECT_NEAR(percentile(v, 0.0), 1.0, kExact);
  EXPECT_NEAR(percentile(v, 25.0), 1.75, kExact);
  EXPECT_NEAR(percentile(v, 50.0), 2.5, kExact);
  EXPECT_NEAR(percentile(v, 100.0), 4.0, kExact);
  // numpy.percentile([10, 20, 30, 40, 50], 90) = 46 (rank 3.6); 5 -> 12 (rank 0.2).
  EXPECT_NEAR(percentile({50, 10, kNaN, 40, 20, 30}, 90.0), 46.0, kExact);
  EXPECT_NEAR(percentile({50, 10, 40, 20, 30}, 5.0), 12.0, kExact);
  EXPECT_NEAR(percentile({7.0}, 95.0), 7.0, kExact);
  EXPECT_TRUE(std::isnan(percentile({}, 50.0)));
  EXPECT_THROW(percentile(v, 100.5), std::invalid_argument);
  EXPECT_THROW(percentile(v, kNaN), std::invalid_argument);
}

TEST(BinnedStats, FollowsNumpyHistogramEdgesAndSkipsNan) {
  const std::vector<double> edges = {0.0, 1.0, 2.0, 3.0};
  // Bin 0 [0, 1): y = 1, 2, 3, 4 (x = 0 and 0.99 included); bin 1 [1, 2): empty but for x = 1;
  // bin 2 [2, 3]: x = 3 (the closed last edge). x = -0.1, 3.1 and the NaN pairs are skipped.
  const std::vector<double> x = {0.0, 0.2, 0.5, 0.99, 1.0, 3.0, -0.1, 3.1, kNaN, 0.5};
  const std::vector<double> y = {4.0, 1.0, 3.0, 2.0, 10.0, 20.0, 99.0, 99.0, 99.0, kNaN};
  const std::vector<BinStat> b = binned_stats(x, y, edges);
  ASSERT_EQ(b.size(), 3u);
  EXPECT_DOUBLE_EQ(b[0].lo, 0.0);
  EXPECT_DOUBLE_EQ(b[0].hi, 1.0);
  EXPECT_EQ(b[0].n, 4u);
  EXPECT_NEAR(b[0].mean, 2.5, kExact);
  EXPECT_NEAR(b[0].median, 2.5, kExact);
  EXPECT_NEAR(b[0].sd, std::sqrt(1.25), kExact);  // ddof 0 of 1..4
  EXPECT_NEAR(b[0].p05, 1.15, kExact);            // rank 0.15
  EXPECT_NEAR(b[0].p95, 3.85, kExact);            // rank 2.85
  EXPECT_EQ(b[1].n, 1u);
  EXPECT_DOUBLE_EQ(b[1].median, 10.0);
  EXPECT_DOUBLE_EQ(b[1].sd, 0.0);
  EXPECT_EQ(b[2].n, 1u);
  EXPECT_DOUBLE_EQ(b[2].mean, 20.0);
  const std::vector<BinStat> empty = binned_stats({}, {}, {0.0, 5.0});
  ASSERT_EQ(empty.size(), 1u);
  EXPECT_EQ(empty[0].n, 0u);
  EXPECT_TRUE(std::isnan(empty[0].median));
  EXPECT_TRUE(std::isnan(empty[0].p95));
}

TEST(BinnedStats, RejectsBadEdgesAndSizes) {
  EXPECT_THROW(binned_stats({1.0}, {1.0, 2.0}, {0.0, 1.0}), std::invalid_argument);
  EXPECT_THROW(binned_stats({1.0}, {1.0}, {0.0}), std::invalid_argument);
  try {
    binned_stats({1.0}, {1.0}, {0.0, 2.0, 2.0});
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("edges[2]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(binned_stats({1.0}, {1.0}, {0.0, kNaN}), std::invalid_argument);
}

TEST(CheckRequirement, IsSixPointSixMetresAt650MetresWithTheDefaults) {
  const lidar::Requirement req;  // 0.1 m + 1 % of range, 3 sigma
  const RequirementCheck ok = check_requirement(-6.5, 2.19, 650.0, req);
  EXPECT_NEAR(ok.limit_3sigma_m, 6.6, 1e-12);
  EXPECT_TRUE(ok.mean_error_ok);
  EXPECT_TRUE(ok.variation_ok);  // 3 x 2.19 = 6.57
  const RequirementCheck bad = check_requirement(6.7, 2.21, 650.0, req);
  EXPECT_FALSE(bad.mean_error_ok);
  EXPECT_FALSE(bad.variation_ok);  // 6.63
  // The requirement's own sigma multiplies the SD.
  lidar::Requirement two_sigma = req;
  two_sigma.sigma = 2.0;
  EXPECT_TRUE(check_requirement(0.0, 3.2, 650.0, two_sigma).variation_ok);
  // Nothing unmeasured passes.
  const RequirementCheck nan = check_requirement(kNaN, kNaN, 650.0, req);
  EXPECT_FALSE(nan.mean_error_ok);
  EXPECT_FALSE(nan.variation_ok);
  EXPECT_TRUE(std::isnan(check_requirement(0.0, 0.1, kNaN, req).limit_3sigma_m));
  EXPECT_FALSE(check_requirement(0.0, 0.1, kNaN, req).mean_error_ok);
}

TEST(CombineEstimates, IsTheInverseVarianceMeanByHand) {
  // w = 1, 1/4: (1 + 3/4) / (5/4) = 1.4; sigma 1/sqrt(5/4); chi2 = 0.4^2 + 0.8^2 = 0.8 < 1.
  const WeightedMean a = combine_estimates({1.0, 3.0}, {1.0, 2.0});
  EXPECT_NEAR(a.value, 1.4, kExact);
  EXPECT_NEAR(a.sigma, 1.0 / std::sqrt(1.25), kExact);
  EXPECT_NEAR(a.chi2_per_dof, 0.8, kExact);
  EXPECT_EQ(a.n, 2u);
  // Scatter beyond the sigmas: chi2/dof = 8, sigma = sqrt(1/2) x sqrt(8) = 2.
  const WeightedMean b = combine_estimates({0.0, 4.0}, {1.0, 1.0});
  EXPECT_NEAR(b.value, 2.0, kExact);
  EXPECT_NEAR(b.chi2_per_dof, 8.0, kExact);
  EXPECT_NEAR(b.sigma, 2.0, kExact);
  // One estimate: itself, no dof for a chi2.
  const WeightedMean c = combine_estimates({0.42}, {0.05});
  EXPECT_DOUBLE_EQ(c.value, 0.42);
  EXPECT_DOUBLE_EQ(c.sigma, 0.05);
  EXPECT_TRUE(std::isnan(c.chi2_per_dof));
}

TEST(CombineEstimates, PullRmsOfConsistentScansMatchesTheBirgeClosedForm) {
  // Five consistent scans drawn around a truth with their own sigmas.
  std::mt19937_64 rng(17);
  std::normal_distribution<double> g(0.0, 1.0);
  const std::vector<double> sigmas = {0.05, 0.08, 0.03, 0.1, 0.06};
  double sum_pull2 = 0.0;
  const int trials = 4000;
  for (int k = 0; k < trials; ++k) {
    std::vector<double> v(sigmas.size());
    for (std::size_t i = 0; i < v.size(); ++i) v[i] = 0.42 + sigmas[i] * g(rng);
    const WeightedMean m = combine_estimates(v, sigmas);
    const double pull = (m.value - 0.42) / m.sigma;
    sum_pull2 += pull * pull;
  }
  // The pull is N(0, 1) and independent of X = chi2 (4 dof); the Birge factor divides its
  // square by max(1, X / 4): E = P(X <= 4) + int_4^inf (4 / x) x e^(-x/2) / 4 dx
  //   = (1 - 3 e^-2) + 2 e^-2 = 1 - e^-2 = 0.8647, an RMS of 0.9299.
  const double rms = std::sqrt(sum_pull2 / trials);
  EXPECT_NEAR(rms, std::sqrt(1.0 - std::exp(-2.0)), 0.03);  // 3 x its sampling SD (0.01)
}

TEST(CombineEstimates, RejectsWhatCannotBeWeighted) {
  EXPECT_THROW(combine_estimates({}, {}), std::invalid_argument);
  EXPECT_THROW(combine_estimates({1.0}, {1.0, 2.0}), std::invalid_argument);
  EXPECT_THROW(combine_estimates({1.0, 2.0}, {1.0, 0.0}), std::invalid_argument);
  try {
    combine_estimates({1.0, kNaN}, {1.0, 1.0});
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("estimate 1"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace xcal::registration
