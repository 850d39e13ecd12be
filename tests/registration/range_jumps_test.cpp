// Range-jump detection against a simulated truth: 12-minute flash scans (7200 frames at 10 Hz)
// with frame-common jitter, averaged pixel noise, a slow terrain-mismatch trend, missing frames
// and +2.9 m jumps in runs of 1-5 frames; frame-level F1 and the jump size.
#include "registration/range_jumps.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <random>
#include <set>
#include <string>
#include <vector>

namespace xcal::registration {
namespace {

constexpr double kSizeTol_m = 0.1;  // brief: the jump size within 0.1 m
constexpr double kMinF1 = 0.95;     // brief: frame-level F1 at 0.5 m jitter

struct Series {
  std::vector<double> t_s;
  std::vector<double> residual_m;
  std::set<std::size_t> jump_frames;
};

// jitter_m: frame-common jitter SD; pixel_m: SD of the mean of the channel's pixel noise.
Series simulate(std::uint64_t seed, double jitter_m, double jump_m, double jump_fraction,
                int n_frames = 7200, double pixel_m = 0.15) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> jitter(0.0, jitter_m);
  std::normal_distribution<double> pixel(0.0, pixel_m);
  std::uniform_int_distribution<int> run_length(1, 5);
  std::uniform_int_distribution<int> start(0, n_frames - 1);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  Series s;
  s.t_s.resize(n_frames);
  s.residual_m.resize(n_frames);
  const double phase = 6.283 * unit(rng);
  for (int i = 0; i < n_frames; ++i) {
    s.t_s[i] = 6.2e8 + 0.1 * i + 0.002 * (unit(rng) - 0.5);  // 10 Hz, ms-level timing noise
    const double tau = 0.1 * i;
    // Terrain mismatch: slow, metre-sized over the scan, plus a faster 20 cm wobble.
    const double trend = 0.8 * std::sin(tau / 90.0 + phase) + 0.2 * std::sin(tau / 11.0);
    s.residual_m[i] = 0.35 + trend + jitter(rng) + pixel(rng);
  }
  const auto target = static_cast<std::size_t>(jump_fraction * n_frames);
  while (s.jump_frames.size() < target) {
    const int first = start(rng);
    const int len = run_length(rng);
    for (int i = first; i < std::min(n_frames, first + len); ++i) {
      if (s.jump_frames.insert(i).second) s.residual_m[i] += jump_m;
    }
  }
  // Missing frames (no valid return): 1 % isolated, plus a 3 s dropout.
  for (int i = 0; i < n_frames; ++i) {
    if (unit(rng) < 0.01 || (i >= 3000 && i < 3030)) {
      s.residual_m[i] = std::numeric_limits<double>::quiet_NaN();
      s.jump_frames.erase(i);
    }
  }
  return s;
}

struct Score {
  double precision, recall, f1;
};

Score score(const RangeJumpResult& r, const std::set<std::size_t>& truth) {
  std::size_t tp = 0;
  for (std::size_t f : r.frames) tp += truth.count(f);
  const double precision = r.frames.empty() ? 1.0 : double(tp) / r.frames.size();
  const double recall = truth.empty() ? 1.0 : double(tp) / truth.size();
  const double f1 = precision + recall > 0 ? 2 * precision * recall / (precision + recall) : 0.0;
  return {precision, recall, f1};
}

TEST(DetectRangeJumps, FindsInjectedJumpsWithF1AndSizeOnHalfMetreJitter) {
  for (std::uint64_t seed : {1u, 2u, 3u, 4u, 5u}) {
    const Series s = simulate(seed, 0.5, 2.9, 0.03);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    ASSERT_EQ(r.status, "ok") << r.message;
    const Score sc = score(r, s.jump_frames);
    std::cout << "seed " << seed << ": F1 " << sc.f1 << " (precision " << sc.precision
              << ", recall " << sc.recall << "), size " << r.size_m << " +- " << r.size_sigma_m
              << " m; " << r.message << "\n";
    EXPECT_GE(sc.f1, kMinF1) << "seed " << seed << ": " << r.message;
    EXPECT_NEAR(r.size_m, 2.9, kSizeTol_m) << "seed " << seed;
    // The size's standard error is honest: the error is within 4 sigma.
    EXPECT_LT(std::abs(r.size_m - 2.9), 4.0 * r.size_sigma_m + 0.02) << "seed " << seed;
    EXPECT_EQ(r.count, r.frames.size());
    std::size_t with_data = 0;
    for (double v : s.residual_m) with_data += std::isfinite(v);
    EXPECT_DOUBLE_EQ(r.fraction, double(r.count) / with_data);
    for (std::size_t f : r.frames) {
      ASSERT_TRUE(std::isfinite(s.residual_m[f])) << f;
      EXPECT_EQ(r.is_jump[f], 1);
    }
  }
}

TEST(DetectRangeJumps, FlagsAtMostOnePercentWithoutJumps) {
  for (std::uint64_t seed : {11u, 12u, 13u, 14u, 15u}) {
    const Series s = simulate(seed, 0.5, 0.0, 0.0);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    ASSERT_EQ(r.status, "ok") << r.message;
    EXPECT_LE(r.fraction, 0.01) << "seed " << seed << ": " << r.message;
    // A pure Gaussian series: the mixture collapses altogether.
    EXPECT_EQ(r.count, 0u) << "seed " << seed << ": " << r.message;
    EXPECT_TRUE(std::isnan(r.size_m));
    EXPECT_NE(r.message.find("no jumps"), std::string::npos) << r.message;
  }
}

TEST(DetectRangeJumps, TellsHeavyTailedNoiseFromJumps) {
  // Student t with 4 dof (SD 0.5 m): its tails pass for a jump component in a Gaussian
  // mixture; the mirror test (jumps are one-sided) rejects them, and still accepts real jumps.
  for (std::uint64_t seed : {61u, 62u, 63u}) {
    std::mt19937_64 rng(seed);
    std::student_t_distribution<double> student(4.0);
    Series s;
    const int n = 7200;
    for (int i = 0; i < n; ++i) {
      s.t_s.push_back(0.1 * i);
      s.residual_m.push_back(0.5 * std::sin(0.1 * i / 60.0) + 0.5 / std::sqrt(2.0) * student(rng));
    }
    const RangeJumpResult none = detect_range_jumps(s.t_s, s.residual_m, {});
    EXPECT_EQ(none.count, 0u) << "seed " << seed << ": " << none.message;
    for (int i = 100; i < n; i += 37) {  // 2.7 % of frames
      s.residual_m[i] += 2.9;
      s.jump_frames.insert(i);
    }
    // The tails beyond the decision boundary still become false alarms (F1 about 0.89), and
    // the Gaussian mixture's size is low by 0.1 m: heavy tails cost, but do not break it.
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    EXPECT_GE(score(r, s.jump_frames).f1, 0.85) << "seed " << seed << ": " << r.message;
    EXPECT_NEAR(r.size_m, 2.9, 2 * kSizeTol_m) << r.message;
  }
}

TEST(DetectRangeJumps, StillWorksAtPointEightMetreJitter) {
  // Separation 2.9 / 0.81 = 3.6 SDs: recall drops (jump frames with negative noise look like
  // baseline frames); the mixture's size stays unbiased.
  double f1_sum = 0.0;
  for (std::uint64_t seed : {21u, 22u, 23u}) {
    const Series s = simulate(seed, 0.8, 2.9, 0.03);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    ASSERT_EQ(r.status, "ok") << r.message;
    const Score sc = score(r, s.jump_frames);
    std::cout << "0.8 m jitter, seed " << seed << ": F1 " << sc.f1 << " (precision " << sc.precision
              << ", recall " << sc.recall << "), size " << r.size_m << " +- " << r.size_sigma_m
              << " m\n";
    f1_sum += sc.f1;
    EXPECT_GE(sc.f1, 0.75) << "seed " << seed << ": " << r.message;
    EXPECT_NEAR(r.size_m, 2.9, 0.3) << "seed " << seed;
    EXPECT_LT(std::abs(r.size_m - 2.9), 4.0 * r.size_sigma_m) << "seed " << seed;
  }
  RecordProperty("mean_f1_0p8m", std::to_string(f1_sum / 3.0));
}

TEST(DetectRangeJumps, FindsJumpsOfOtherSizesThanThePrior) {
  for (double jump_m : {1.8, 4.5}) {
    const Series s = simulate(31, 0.4, jump_m, 0.03);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    const Score sc = score(r, s.jump_frames);
    EXPECT_GE(sc.f1, 0.9) << "jump " << jump_m << ": " << r.message;
    EXPECT_NEAR(r.size_m, jump_m, kSizeTol_m) << r.message;
  }
}

TEST(DetectRangeJumps, NegativeJumpsNeedTwoSided) {
  const Series s = simulate(41, 0.5, -2.9, 0.03);
  const RangeJumpResult one_sided = detect_range_jumps(s.t_s, s.residual_m, {});
  EXPECT_EQ(one_sided.count, 0u) << one_sided.message;
  RangeJumpOptions o;
  o.two_sided = true;
  const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, o);
  EXPECT_GE(score(r, s.jump_frames).f1, kMinF1) << r.message;
  EXPECT_NEAR(r.size_m, -2.9, kSizeTol_m) << r.message;
}

TEST(DetectRangeJumps, AFewJumpFramesInAShortScanAreFound) {
  // 600 frames (1 minute), 6 jump frames: the SPEC truth's example has 3 in a scan.
  Series s = simulate(51, 0.5, 0.0, 0.0, 600);
  for (std::size_t f : {100u, 101u, 102u, 350u, 351u, 598u}) {
    if (!std::isfinite(s.residual_m[f])) continue;
    s.residual_m[f] += 2.9;
    s.jump_frames.insert(f);
  }
  const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
  EXPECT_GE(score(r, s.jump_frames).f1, 0.9) << r.message;
}

TEST(DetectRangeJumps, TooFewFramesIsAFailureWithAReason) {
  const std::vector<double> t = {0.0, 0.1, 0.2, 0.3};
  const std::vector<double> y = {0.0, 2.9, 0.1, std::nan("")};
  const RangeJumpResult r = detect_range_jumps(t, y, {});
  EXPECT_EQ(r.status, "failed");
  EXPECT_NE(r.message.find("3 frames with data"), std::string::npos) << r.message;
  EXPECT_EQ(r.count, 0u);
}

TEST(DetectRangeJumps, ConstantSeriesHasNoJumps) {
  std::vector<double> t(100), y(100, 1.0);
  for (int i = 0; i < 100; ++i) t[i] = 0.1 * i;
  const RangeJumpResult r = detect_range_jumps(t, y, {});
  EXPECT_EQ(r.status, "ok");
  EXPECT_EQ(r.count, 0u);
}

TEST(RangeJumpOptions, ValidateNamesEveryBrokenRule) {
  RangeJumpOptions o;
  EXPECT_TRUE(o.validate().empty());
  o.expected_jump_m = 0.0;
  o.posterior_threshold = 1.2;
  o.baseline.window = 50;
  o.min_jump_frames = 0;
  const std::vector<std::string> p = o.validate();
  ASSERT_EQ(p.size(), 4u);
  EXPECT_EQ(p[0], "expected_jump_m = 0: must be finite and != 0");
  EXPECT_EQ(p[1], "baseline.window = 50: must be odd");
  EXPECT_EQ(p[2], "posterior_threshold = 1.2: must be in (0, 1)");
  EXPECT_EQ(p[3], "min_jump_frames = 0: must be >= 1");
  EXPECT_THROW(detect_range_jumps({0.0}, {0.0}, o), std::invalid_argument);
  EXPECT_THROW(detect_range_jumps({0.0, 1.0}, {0.0}, {}), std::invalid_argument);
}

}  // namespace
}  // namespace xcal::registration
