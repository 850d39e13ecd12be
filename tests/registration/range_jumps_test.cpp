// Range-jump detection against a simulated truth: flash scans (1500-7200 frames at 10 Hz) with
// frame-common jitter, averaged pixel noise, a drifting terrain-mismatch baseline, missing
// frames scattered and in blocks, heavy-tailed noise, and +1.5-5 m jumps in runs of 1-300
// frames; frame-level F1, false-alarm fractions and the jump size.
#include "registration/range_jumps.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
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

// A scan as the brief describes them: jitter SD jitter_m plus averaged pixel noise pixel_m
// (Student t of `dof` degrees of freedom scaled to the same SD when dof > 0, else Gaussian), a
// smooth trend of up to 1 m over the scan and terrain structure of 0.1-0.3 m over tens of
// frames (a random walk smoothed over 30 frames), 1 % of frames missing at random and a 4 s
// block, and `runs` jump runs of the given lengths at random places (not overlapping, at least
// 10 frames apart).
struct ScanSpec {
  int n_frames = 7200;
  double jitter_m = 0.5;
  double pixel_m = 0.15;
  double dof = 0.0;
  double jump_m = 2.9;
  std::vector<int> runs;
};

Series simulate_scan(std::uint64_t seed, const ScanSpec& spec) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const int n = spec.n_frames;
  Series s;
  s.t_s.resize(n);
  s.residual_m.resize(n);
  // Terrain structure: a random walk, smoothed by a 30-frame moving average, scaled to an SD
  // drawn in [0.1, 0.3] m.
  std::vector<double> walk(n), terrain(n, 0.0);
  double v = 0.0;
  for (int i = 0; i < n; ++i) walk[i] = v += gauss(rng);
  for (int i = 0; i < n; ++i) {
    double sum = 0.0;
    int count = 0;
    for (int j = std::max(0, i - 15); j < std::min(n, i + 15); ++j, ++count) sum += walk[j];
    terrain[i] = sum / count;
  }
  // Remove the walk's slow part (a 300-frame average), keep the tens-of-frames structure.
  std::vector<double> slow(n);
  for (int i = 0; i < n; ++i) {
    double sum = 0.0;
    int count = 0;
    for (int j = std::max(0, i - 150); j < std::min(n, i + 150); j += 5, ++count) {
      sum += terrain[j];
    }
    slow[i] = sum / count;
  }
  double ss = 0.0;
  for (int i = 0; i < n; ++i) ss += (terrain[i] - slow[i]) * (terrain[i] - slow[i]);
  const double terrain_sd = 0.1 + 0.2 * unit(rng);
  const double k_terrain = terrain_sd / std::sqrt(ss / n);
  const double trend_m = unit(rng);  // up to 1 m over the scan
  const double phase = 6.283 * unit(rng);
  std::student_t_distribution<double> student(spec.dof > 0.0 ? spec.dof : 30.0);
  const double student_scale = spec.dof > 2.0 ? std::sqrt((spec.dof - 2.0) / spec.dof) : 1.0;
  for (int i = 0; i < n; ++i) {
    s.t_s[i] = 6.2e8 + 0.1 * i + 0.002 * (unit(rng) - 0.5);
    const double x = static_cast<double>(i) / n;
    const double trend = trend_m * (std::sin(3.0 * x + phase) - std::sin(phase)) / 2.0;
    const double jitter =
        spec.dof > 0.0 ? spec.jitter_m * student_scale * student(rng) : spec.jitter_m * gauss(rng);
    s.residual_m[i] =
        0.35 + trend + k_terrain * (terrain[i] - slow[i]) + jitter + spec.pixel_m * gauss(rng);
  }
  // The 4 s dropout: runs may begin, end or lie inside it.
  const int block = static_cast<int>(unit(rng) * (n - 40));
  std::vector<char> taken(n, 0);
  std::uniform_int_distribution<int> start(0, n - 1);
  for (int len : spec.runs) {
    for (int attempt = 0; attempt < 1000; ++attempt) {
      const int first = start(rng);
      if (first + len > n) continue;
      bool free = true;
      for (int i = std::max(0, first - 10); i < std::min(n, first + len + 10); ++i) {
        free = free && !taken[i];
      }
      if (!free) continue;
      for (int i = first; i < first + len; ++i) {
        taken[i] = 1;
        s.residual_m[i] += spec.jump_m;
        s.jump_frames.insert(i);
      }
      break;
    }
  }
  for (int i = 0; i < n; ++i) {
    if (unit(rng) < 0.01 || (i >= block && i < block + 40)) {
      s.residual_m[i] = std::numeric_limits<double>::quiet_NaN();
      s.jump_frames.erase(i);
    }
  }
  return s;
}

// Frames flagged that are not jump frames, over frames with data.
double false_fraction(const RangeJumpResult& r, const Series& s) {
  std::size_t wrong = 0, with_data = 0;
  for (std::size_t f : r.frames) wrong += !s.jump_frames.count(f);
  for (double v : s.residual_m) with_data += std::isfinite(v);
  return static_cast<double>(wrong) / static_cast<double>(with_data);
}

TEST(DetectRangeJumps, FindsRunsOfAnyLengthOnADriftingBaseline) {
  // Runs of 1, 5, 51 (the SG window), 80 and 300 frames: each length alone, 3-8 % of the scan.
  const std::vector<std::pair<int, int>> cases = {{1, 200}, {5, 60}, {51, 8}, {80, 6}, {300, 2}};
  for (const auto& [len, count] : cases) {
    double f1_min = 1.0, size_err_max = 0.0, size_z_max = 0.0;
    for (std::uint64_t seed = 1; seed <= 4; ++seed) {
      ScanSpec spec;
      spec.runs.assign(static_cast<std::size_t>(count), len);
      // 0.2-0.5 m (0.25-0.52 m per frame with the pixel noise): beyond it a single jump
      // frame is told from the noise by its own offset only and F1 0.97 is out of reach.
      spec.jitter_m = 0.1 + 0.1 * static_cast<double>(seed);
      const Series s = simulate_scan(1000 * static_cast<std::uint64_t>(len) + seed, spec);
      const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
      ASSERT_EQ(r.status, "ok") << r.message;
      const Score sc = score(r, s.jump_frames);
      f1_min = std::min(f1_min, sc.f1);
      size_err_max = std::max(size_err_max, std::abs(r.size_m - 2.9));
      size_z_max = std::max(size_z_max, std::abs(r.size_m - 2.9) / r.size_sigma_m);
      EXPECT_GE(sc.f1, 0.97) << "runs of " << len << ", seed " << seed << ": precision "
                             << sc.precision << ", recall " << sc.recall << "; " << r.message;
      EXPECT_LE(false_fraction(r, s), 0.005) << "runs of " << len << ", seed " << seed;
      // The size's sigma includes the run-to-run scatter of the edges' baselines.
      EXPECT_LT(std::abs(r.size_m - 2.9), 4.0 * r.size_sigma_m + 0.02)
          << "runs of " << len << ", seed " << seed << ": " << r.message;
      EXPECT_NEAR(r.size_m, 2.9, 0.3)
          << "runs of " << len << ", seed " << seed << ": " << r.message;
    }
    std::cout << "runs of " << len << ": min F1 " << f1_min << ", max |size - 2.9| " << size_err_max
              << " m, max |size - 2.9| / sigma " << size_z_max << "\n";
  }
}

TEST(DetectRangeJumps, FindsFifteenPercentOfJumpFramesInRunsOfMixedLengths) {
  // Heavy-tailed run lengths (1 to 300 frames) filling 15 % of a 7200-frame scan.
  for (std::uint64_t seed = 1; seed <= 4; ++seed) {
    ScanSpec spec;
    spec.jitter_m = 0.5;
    spec.runs = std::vector<int>{300, 150, 90, 51, 40, 30, 20, 12, 8, 5, 5, 3, 3, 2, 2, 1, 1, 1, 1};
    int total = 0;
    for (int len : spec.runs) total += len;
    std::mt19937_64 rng(seed);
    std::uniform_int_distribution<int> short_run(1, 5);
    while (total < 0.15 * spec.n_frames) {
      spec.runs.push_back(short_run(rng));
      total += spec.runs.back();
    }
    const Series s = simulate_scan(500 + seed, spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    const Score sc = score(r, s.jump_frames);
    std::cout << "15 %, seed " << seed << ": F1 " << sc.f1 << "; " << r.message << "\n";
    EXPECT_GE(sc.f1, 0.97) << "seed " << seed << ": precision " << sc.precision << ", recall "
                           << sc.recall << "; " << r.message;
    EXPECT_NEAR(r.size_m, 2.9, 0.25) << r.message;
  }
}

TEST(DetectRangeJumps, FindsLongRunsAtPointEightMetrePerFrame) {
  // 0.78 m per frame (jitter 0.765 m and 0.15 m of pixel noise): 2.9 m is 3.7 SDs, but a
  // run's frames share their state, so long runs are still found frame by frame.
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    ScanSpec spec;
    spec.jitter_m = 0.765;
    spec.runs = std::vector<int>{300, 80, 80, 51, 51, 30};
    const Series s = simulate_scan(600 + seed, spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    const Score sc = score(r, s.jump_frames);
    std::cout << "0.78 m, long runs, seed " << seed << ": F1 " << sc.f1 << "; " << r.message
              << "\n";
    EXPECT_GE(sc.f1, 0.97) << "seed " << seed << ": " << r.message;
    EXPECT_LE(false_fraction(r, s), 0.005) << "seed " << seed;
  }
}

TEST(DetectRangeJumps, FlagsAtMostHalfAPercentOnScansWithoutJumps) {
  // Many seeds, 1500-7200 frames, jitter 0.2-0.6 m, drifting baselines with terrain structure.
  double worst = 0.0;
  int with_any = 0;
  for (std::uint64_t seed = 0; seed < 30; ++seed) {
    ScanSpec spec;
    spec.n_frames = 1500 + static_cast<int>(seed % 4) * 1900;
    spec.jitter_m = 0.2 + 0.4 * static_cast<double>(seed % 5) / 4.0;
    const Series s = simulate_scan(3000 + seed, spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    ASSERT_EQ(r.status, "ok") << r.message;
    worst = std::max(worst, r.fraction);
    with_any += r.count > 0;
    EXPECT_LE(r.fraction, 0.005) << "seed " << seed << ": " << r.message;
  }
  std::cout << "no jumps, 30 scans: worst false fraction " << worst << ", scans with any "
            << with_any << "\n";
}

TEST(DetectRangeJumps, StudentTNoiseFramesAreNotJumps) {
  // Student t (3 and 4 dof) frame noise: tails beyond 2 m on both sides; without jumps at most
  // 0.5 % of frames flagged, with long and short runs F1 still high.
  for (std::uint64_t seed = 0; seed < 8; ++seed) {
    ScanSpec spec;
    spec.dof = seed % 2 == 0 ? 3.0 : 4.0;
    spec.jitter_m = 0.45;
    const Series clean = simulate_scan(4000 + seed, spec);
    const RangeJumpResult none = detect_range_jumps(clean.t_s, clean.residual_m, {});
    EXPECT_LE(none.fraction, 0.005) << "seed " << seed << ": " << none.message;
    spec.runs = std::vector<int>{120, 51, 30, 5, 5, 3, 1, 1, 1, 1, 2, 2};
    const Series s = simulate_scan(4100 + seed, spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    // The Gaussian states misplace the boundary a little under t tails (size low by up to
    // 0.35 m): F1 0.93-0.99.
    std::cout << "Student t " << spec.dof << ", seed " << seed << ": no jumps " << none.fraction
              << " flagged; with jumps F1 " << score(r, s.jump_frames).f1 << ", false "
              << false_fraction(r, s) << "\n";
    EXPECT_GE(score(r, s.jump_frames).f1, 0.9) << "seed " << seed << ": " << r.message;
    EXPECT_LE(false_fraction(r, s), 0.005) << "seed " << seed << ": " << r.message;
  }
}

TEST(DetectRangeJumps, FindsLongRunsOfOtherSizesThanThePrior) {
  for (double jump_m : {1.5, 2.2, 4.0, 5.0}) {
    ScanSpec spec;
    spec.jitter_m = jump_m < 2.0 ? 0.25 : 0.5;  // 1.5 m needs 5 SDs like 2.9 m at 0.5 m
    spec.jump_m = jump_m;
    spec.runs = std::vector<int>{300, 80, 51, 20, 5, 5, 3, 1, 1, 1};
    const Series s = simulate_scan(77, spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    EXPECT_GE(score(r, s.jump_frames).f1, 0.97) << "jump " << jump_m << ": " << r.message;
    EXPECT_NEAR(r.size_m, jump_m, 0.15) << r.message;
  }
}

TEST(DetectRangeJumps, HoldsOverAMonteCarloOfScans) {
  // 24 scans drawn at random: 1500-7200 frames, jitter 0.2-0.6 m, jump size 2.5-3.3 m, run
  // lengths from a heavy-tailed law (Pareto, alpha 1, 1 to 300 frames) up to a jump fraction of
  // 0-15 % (a quarter of the scans without jumps).
  std::mt19937_64 rng(2026);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  double f1_min = 1.0, false_max = 0.0;
  for (int scan = 0; scan < 24; ++scan) {
    ScanSpec spec;
    spec.n_frames = 1500 + static_cast<int>(unit(rng) * 5700);
    spec.jitter_m = 0.2 + 0.4 * unit(rng);
    spec.jump_m = 2.5 + 0.8 * unit(rng);
    const double fraction = scan % 4 == 0 ? 0.0 : 0.15 * unit(rng);
    int total = 0;
    while (total < fraction * spec.n_frames) {
      const int len = std::min(300, static_cast<int>(1.0 / (1.0 - unit(rng))));
      spec.runs.push_back(len);
      total += len;
    }
    const Series s = simulate_scan(9000 + static_cast<std::uint64_t>(scan), spec);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    ASSERT_EQ(r.status, "ok") << r.message;
    const double wrong = false_fraction(r, s);
    false_max = std::max(false_max, wrong);
    EXPECT_LE(wrong, 0.005) << "scan " << scan << ": " << r.message;
    if (!s.jump_frames.empty()) {
      const Score sc = score(r, s.jump_frames);
      f1_min = std::min(f1_min, sc.f1);
      EXPECT_GE(sc.f1, 0.97) << "scan " << scan << ", " << s.jump_frames.size()
                             << " jump frames, jitter " << spec.jitter_m << ": precision "
                             << sc.precision << ", recall " << sc.recall << "; " << r.message;
    } else {
      EXPECT_EQ(r.count, 0u) << "scan " << scan << ": " << r.message;
    }
  }
  std::cout << "Monte Carlo, 24 scans: min F1 " << f1_min << ", max false fraction " << false_max
            << "\n";
}

TEST(DetectRangeJumps, FindsRunsThatBeginOrEndAtADropout) {
  // An 80-frame run right after a 4 s dropout and a 120-frame run right before another: each
  // shows one edge only against the frames across the dropout.
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    ScanSpec spec;
    spec.runs = std::vector<int>{5, 3, 1, 1};
    Series s = simulate_scan(700 + seed, spec);
    auto drop = [&](int first, int count) {
      for (int i = first; i < first + count; ++i) {
        s.residual_m[i] = std::numeric_limits<double>::quiet_NaN();
        s.jump_frames.erase(i);
      }
    };
    auto jump = [&](int first, int count) {
      for (int i = first; i < first + count; ++i) {
        if (s.jump_frames.count(i) || !std::isfinite(s.residual_m[i])) continue;
        s.residual_m[i] += 2.9;
        s.jump_frames.insert(i);
      }
    };
    drop(2000, 40);
    jump(2040, 80);
    jump(4880, 120);
    drop(5000, 40);
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    const Score sc = score(r, s.jump_frames);
    EXPECT_GE(sc.f1, 0.97) << "seed " << seed << ": precision " << sc.precision << ", recall "
                           << sc.recall << "; " << r.message;
  }
}

TEST(DetectRangeJumps, ALongGapAtARunCostsAtMostThatRun) {
  // Gaps longer than a window split the baselines: a run beginning at such a gap may be lost
  // (one edge, nothing across), but must not take the other runs with it.
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    ScanSpec spec;
    spec.runs = std::vector<int>{51, 30, 5, 5, 3, 1, 1, 1, 1};
    Series s = simulate_scan(800 + seed, spec);
    for (int i = 2000; i < 2200; ++i) {
      s.residual_m[i] = std::numeric_limits<double>::quiet_NaN();
      s.jump_frames.erase(i);
    }
    std::set<std::size_t> at_gap;
    for (int i = 2200; i < 2280; ++i) {
      if (s.jump_frames.count(i) || !std::isfinite(s.residual_m[i])) continue;
      s.residual_m[i] += 2.9;
      s.jump_frames.insert(i);
      at_gap.insert(i);
    }
    const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
    std::set<std::size_t> others;
    for (std::size_t f : s.jump_frames) {
      if (!at_gap.count(f)) others.insert(f);
    }
    std::size_t found_others = 0, false_frames = 0;
    for (std::size_t f : r.frames) {
      found_others += others.count(f);
      false_frames += !s.jump_frames.count(f);
    }
    std::cout << "long gap, seed " << seed << ": " << found_others << " of " << others.size()
              << " other jump frames, " << false_frames << " false; " << r.message << "\n";
    EXPECT_GE(found_others, others.size() * 97 / 100) << r.message;
    EXPECT_LE(false_frames, 10u) << r.message;
  }
}

TEST(DetectRangeJumps, AFrameWideOutlierIsNotAJump) {
  // +10 m on single frames is not a 2.9 m jump: the per-run check drops it, and it stays out
  // of the baseline.
  ScanSpec spec;
  spec.runs = std::vector<int>{80, 5, 5, 1, 1};
  Series s = simulate_scan(88, spec);
  std::vector<std::size_t> outliers;
  for (std::size_t f = 500; f < 7000; f += 1300) {
    if (s.jump_frames.count(f) || !std::isfinite(s.residual_m[f])) continue;
    s.residual_m[f] += 10.0;
    outliers.push_back(f);
  }
  const RangeJumpResult r = detect_range_jumps(s.t_s, s.residual_m, {});
  for (std::size_t f : outliers) EXPECT_EQ(r.is_jump[f], 0) << f << ": " << r.message;
  EXPECT_GE(score(r, s.jump_frames).f1, 0.97) << r.message;
  EXPECT_GE(r.rejected_runs, outliers.size()) << r.message;
}

// A full 12-minute scan (7200 frames) with runs of every length: found, and the same frames on
// a second call (no state kept between calls). Its speed is not a unit test's business (the
// machine is shared): the run's stage timings show it.
TEST(DetectRangeJumps, A7200FrameScanWithRunsOfEveryLengthIsFoundTheSameTwice) {
  ScanSpec spec;
  spec.runs = std::vector<int>{300, 80, 51, 20, 5, 5, 3, 1, 1, 1};
  const Series s = simulate_scan(99, spec);
  const RangeJumpResult a = detect_range_jumps(s.t_s, s.residual_m, {});
  const RangeJumpResult b = detect_range_jumps(s.t_s, s.residual_m, {});
  EXPECT_GE(score(a, s.jump_frames).f1, 0.97) << a.message;
  EXPECT_EQ(a.frames, b.frames);
  EXPECT_EQ(a.size_m, b.size_m);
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
    // The tails beyond the decision boundary still become false alarms (F1 above 0.85), and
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
  // 600 frames (1 minute), 6 jump frames: the docs/formats.md's truth.json example has 3 in a scan.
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
