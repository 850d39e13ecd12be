// Tests of the grouped robust GLS against simulated truths with known noise structure.
#include "registration/calibration.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <random>
#include <utility>

#include "registration/jackknife.hpp"

namespace xcal::registration {
namespace {

struct Synthetic {
  GroupedLsqProblem problem;
  Eigen::Vector3d truth;
};

// Flash-like: frames of 36 pixels sharing a jitter; pixel noise by intensity class; partials that
// vary from frame to frame (terrain slope) and within a frame (roughness); outliers skewed to
// shorter ranges (negative residuals), as the GNC LIDAR's.
// The outliers' displacement is Gamma(shape, mean outlier_mean_m / shape): shape 1 is an
// exponential, shape 2 has its mode away from zero (the hard simulator's).
Synthetic make_flash_like(std::uint64_t seed, int frames, double jitter_sd_m,
                          double outlier_fraction, double jitter_dof = 0.0,
                          double outlier_shape = 1.0, double outlier_mean_m = 3.0) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  std::gamma_distribution<double> expo(outlier_shape, outlier_mean_m / outlier_shape);
  const double class_sd[3] = {0.3, 0.6, 1.5};
  Synthetic s;
  s.truth = Eigen::Vector3d(0.42, 2.0e-4, -1.5e-4);  // bias m, dx rad, dy rad
  const int pixels = 36;
  const int n = frames * pixels;
  s.problem.J.resize(n, 3);
  s.problem.r.resize(n);
  s.problem.group.resize(static_cast<std::size_t>(n));
  s.problem.noise_class.resize(static_cast<std::size_t>(n));
  s.problem.parameter_names = {"bias", "dx", "dy"};
  int i = 0;
  for (int f = 0; f < frames; ++f) {
    // Gaussian jitter, or Student t of jitter_dof degrees of freedom scaled to the same SD.
    double jitter = jitter_sd_m * gauss(rng);
    if (jitter_dof > 2.0) {
      std::chi_squared_distribution<double> chi2(jitter_dof);
      jitter *= std::sqrt((jitter_dof - 2.0) / chi2(rng));
    }
    const double slope_x = 150.0 * gauss(rng), slope_y = 150.0 * gauss(rng);  // m/rad
    for (int p = 0; p < pixels; ++p, ++i) {
      const double jx = slope_x + 200.0 * gauss(rng);
      const double jy = slope_y + 200.0 * gauss(rng);
      const int c = p % 3;
      double noise = class_sd[c] * gauss(rng);
      if (uni(rng) < outlier_fraction) noise -= expo(rng);
      s.problem.J.row(i) << 1.0, jx, jy;
      s.problem.r[i] = s.truth[0] + jx * s.truth[1] + jy * s.truth[2] + jitter + noise;
      s.problem.group[static_cast<std::size_t>(i)] = 1000 + f;
      s.problem.noise_class[static_cast<std::size_t>(i)] = c;
    }
  }
  return s;
}

TEST(GroupedLsq, RecoversBiasAndBoresightWithinFourSigmaUnderFrameJitter) {
  const Synthetic s = make_flash_like(7, 600, 0.45, 0.02);
  const GroupedLsqResult res = solve_grouped_lsq(s.problem);
  ASSERT_EQ(res.status, LsqStatus::kConverged) << res.message;
  for (int k = 0; k < 3; ++k) {
    const double sigma = std::sqrt(res.covariance(k, k));
    EXPECT_LT(std::abs(res.x[k] - s.truth[k]), 4.0 * sigma) << "parameter " << k;
  }
  // Bias precision is bounded by jitter / sqrt(frames) = 0.45 / sqrt(600) = 1.8 cm.
  EXPECT_GT(std::sqrt(res.covariance(0, 0)), 0.8 * 0.45 / std::sqrt(600.0));
  EXPECT_NEAR(res.sigma_group_m, 0.45, 0.06);
  ASSERT_EQ(res.sigma_class_m.size(), 3u);
  EXPECT_NEAR(res.sigma_class_m[0], 0.3, 0.04);
  EXPECT_NEAR(res.sigma_class_m[2], 1.5, 0.15);
}

TEST(GroupedLsq, FormalSigmasMatchTheScatterOverSeeds) {
  // Over many realisations the normalised errors must have unit spread: the sigmas are neither
  // too small (jitter treated as independent) nor inflated.
  const int trials = 40;
  double sum_sq[3] = {0, 0, 0};
  for (int t = 0; t < trials; ++t) {
    const Synthetic s = make_flash_like(100 + static_cast<std::uint64_t>(t), 200, 0.45, 0.0);
    const GroupedLsqResult res = solve_grouped_lsq(s.problem);
    for (int k = 0; k < 3; ++k) {
      const double z = (res.x[k] - s.truth[k]) / std::sqrt(res.covariance(k, k));
      sum_sq[k] += z * z;
    }
  }
  for (int k = 0; k < 3; ++k) {
    const double rms = std::sqrt(sum_sq[k] / trials);
    EXPECT_GT(rms, 0.65) << "parameter " << k;
    EXPECT_LT(rms, 1.45) << "parameter " << k;
  }
}

// The problem solved with Huber weights alone and with the near-side outlier mixture.
std::pair<GroupedLsqResult, GroupedLsqResult> huber_and_mixture(const GroupedLsqProblem& p) {
  GroupedLsqOptions mixture;
  mixture.near_side_outliers = true;
  return {solve_grouped_lsq(p), solve_grouped_lsq(p, mixture)};
}

TEST(GroupedLsq, NearSideMixtureRemovesTheOneSidedOutliersPullOnTheBias) {
  // 6 % of the pixels short of the surface by Exp(3 m): Huber weights bound each one's pull but
  // the pulls all point one way; the mixture's clean-posterior weights do not.
  const Synthetic s = make_flash_like(21, 3000, 0.45, 0.06);
  const auto [huber, mixed] = huber_and_mixture(s.problem);
  ASSERT_EQ(mixed.status, LsqStatus::kConverged) << mixed.message;
  const double sigma = std::sqrt(mixed.covariance(0, 0));
  const double err_huber = huber.x[0] - s.truth[0], err_mixed = mixed.x[0] - s.truth[0];
  EXPECT_LT(err_huber, -4.0 * sigma) << "the Huber-only bias should be pulled short";
  EXPECT_LT(std::abs(err_mixed), 3.0 * sigma) << "huber " << err_huber << " m, sigma " << sigma;
  for (int k = 1; k < 3; ++k) {
    EXPECT_LT(std::abs(mixed.x[k] - s.truth[k]), 4.0 * std::sqrt(mixed.covariance(k, k)));
  }
  // The fitted component carries the injected mean displacement per pixel, f x mean = 0.18 m
  // (the smallest displacements are not told from the core, so f alone is lower than 6 %).
  EXPECT_NEAR(mixed.outlier_fraction * mixed.outlier_mean_m, 0.06 * 3.0, 0.018);
  EXPECT_GT(mixed.outlier_fraction, 0.03);
  EXPECT_LT(mixed.outlier_fraction, 0.07);
  EXPECT_TRUE(std::isnan(huber.outlier_fraction));
}

// The near-side component's shape is not assumed: none, exponential, gamma with a mode away from
// zero, and a noisy class of 1.5 m; over 8 seeds each the bias error stays within 3 sigma and
// its RMS(error / sigma) near 1 (the displacement distribution is a free grid shared in metres
// by the classes).
TEST(GroupedLsq, NearSideMixtureIsUnbiasedWhateverTheOutliersShape) {
  struct Case {
    const char* name;
    double fraction, shape, mean_m;
  };
  const Case cases[] = {{"none", 0.0, 1.0, 1.0},
                        {"exponential 1.5 m", 0.04, 1.0, 1.5},
                        {"gamma(2) 2 m", 0.04, 2.0, 2.0},
                        {"gamma(4) 3 m", 0.05, 4.0, 3.0}};
  GroupedLsqOptions options;
  options.near_side_outliers = true;
  for (const Case& c : cases) {
    double sum_z2 = 0.0, max_z = 0.0;
    const int seeds = 8;
    for (int seed = 0; seed < seeds; ++seed) {
      const Synthetic s = make_flash_like(300 + static_cast<std::uint64_t>(seed), 400, 0.3,
                                          c.fraction, 0.0, c.shape, c.mean_m);
      const GroupedLsqResult r = solve_grouped_lsq(s.problem, options);
      ASSERT_TRUE(r.status == LsqStatus::kConverged || r.status == LsqStatus::kMaxIterations)
          << r.message;
      const double z = (r.x[0] - s.truth[0]) / std::sqrt(r.covariance(0, 0));
      sum_z2 += z * z;
      max_z = std::max(max_z, std::abs(z));
    }
    const double rms = std::sqrt(sum_z2 / seeds);
    std::cout << c.name << ": bias RMS(error / sigma) " << rms << ", max " << max_z << "\n";
    EXPECT_LT(max_z, 3.0) << c.name;
    EXPECT_LT(rms, 1.5) << c.name;
  }
}

TEST(GroupedLsq, NearSideMixtureLeavesCleanDataAlone) {
  // Without outliers the mixture finds (almost) none and the estimate is the Huber one.
  const Synthetic s = make_flash_like(23, 600, 0.45, 0.0);
  const auto [huber, mixed] = huber_and_mixture(s.problem);
  EXPECT_LT(mixed.outlier_fraction, 0.01);
  EXPECT_NEAR(mixed.x[0], huber.x[0], 0.2 * std::sqrt(huber.covariance(0, 0)));
  EXPECT_NEAR(std::sqrt(mixed.covariance(0, 0)), std::sqrt(huber.covariance(0, 0)),
              0.05 * std::sqrt(huber.covariance(0, 0)));
}

// Adds offset_m to every observation of `frames` frames spread over the problem (every
// frames-th frame from `first`): frame-wide offsets that a jump detector did not flag.
void inject_frame_offsets(GroupedLsqProblem* p, int num_frames, int count, double offset_m,
                          int first) {
  const int step = num_frames / count;
  for (Eigen::Index i = 0; i < p->r.size(); ++i) {
    const int f = p->group[static_cast<std::size_t>(i)] - 1000;
    if (f >= first && (f - first) % step == 0 && (f - first) / step < count) p->r[i] += offset_m;
  }
}

double sigma_of(const GroupedLsqResult& r, int k) { return std::sqrt(r.covariance(k, k)); }

TEST(GroupedLsq, FrameWideOffsetsMoveTheEstimatesByLessThanTheirSigma) {
  // 1500 frames of 36 pixels; offsets the detector missed on a few frames: +2.9 m (a missed
  // jump), +10 m, -3 m, and the campaigns' case of 28 missed +2.9 m frames.
  struct Case {
    int count;
    double offset_m;
  };
  const Case cases[] = {{5, 2.9}, {28, 2.9}, {5, 10.0}, {5, -3.0}, {15, 2.9}};
  double worst_shift = 0.0, worst_ratio = 0.0;  // |shift| / sigma, |sigma / clean sigma - 1|
  for (std::uint64_t seed : {31u, 32u, 33u}) {
    const Synthetic clean = make_flash_like(seed, 1500, 0.45, 0.02);
    GroupedLsqOptions options;
    options.near_side_outliers = true;
    const GroupedLsqResult ref = solve_grouped_lsq(clean.problem, options);
    ASSERT_EQ(ref.status, LsqStatus::kConverged) << ref.message;
    for (const Case& c : cases) {
      Synthetic s = clean;
      inject_frame_offsets(&s.problem, 1500, c.count, c.offset_m, 7);
      const GroupedLsqResult res = solve_grouped_lsq(s.problem, options);
      ASSERT_EQ(res.status, LsqStatus::kConverged) << res.message;
      for (int k = 0; k < 3; ++k) {
        const double sigma = sigma_of(ref, k);
        worst_shift = std::max(worst_shift, std::abs(res.x[k] - ref.x[k]) / sigma);
        worst_ratio = std::max(worst_ratio, std::abs(sigma_of(res, k) / sigma - 1.0));
        // Half a sigma (the requirement is one): the near-side component is re-fitted on pixels
        // that moved with their frames, and its free shape follows them a little.
        EXPECT_LT(std::abs(res.x[k] - ref.x[k]), 0.5 * sigma)
            << "seed " << seed << ", " << c.count << " x " << c.offset_m << " m, parameter " << k;
        EXPECT_LT(std::abs(res.x[k] - s.truth[k]), 4.0 * sigma_of(res, k));
        EXPECT_NEAR(sigma_of(res, k), sigma, 0.1 * sigma)
            << "seed " << seed << ", " << c.count << " x " << c.offset_m << " m, parameter " << k;
      }
      // A +2.9 m frame whose own jitter is -1.5 m sits within 3 jitter SDs: it may pass.
      EXPECT_GE(res.num_outlier_groups + 2, static_cast<std::size_t>(c.count)) << res.message;
      EXPECT_LE(res.num_outlier_groups, static_cast<std::size_t>(c.count) + 3) << res.message;
      EXPECT_NEAR(res.sigma_group_m, ref.sigma_group_m, 0.05 * ref.sigma_group_m);
    }
  }
  std::cout << "frame offsets: max |shift| / sigma " << worst_shift << ", max |sigma / clean - 1| "
            << worst_ratio << "\n";
}

TEST(GroupedLsq, AGaussianFrameTermIsPulledByMissedJumpFrames) {
  // The same 28 missed +2.9 m frames with the frame-robust term off: the bias moves by more
  // than its sigma (the regression the frame mixture removes).
  Synthetic s = make_flash_like(31, 1500, 0.45, 0.02);
  inject_frame_offsets(&s.problem, 1500, 28, 2.9, 7);
  GroupedLsqOptions gaussian;
  gaussian.near_side_outliers = true;
  gaussian.frame_outliers = false;
  GroupedLsqOptions robust = gaussian;
  robust.frame_outliers = true;
  const GroupedLsqResult g = solve_grouped_lsq(s.problem, gaussian);
  const GroupedLsqResult r = solve_grouped_lsq(s.problem, robust);
  // 28 / 1500 x 2.9 m = 5.4 cm expected pull at full weight; sigma about 1.2 cm.
  std::cout << "28 missed frames: Gaussian bias error " << (g.x[0] - s.truth[0]) / sigma_of(g, 0)
            << " sigma, frame-robust " << (r.x[0] - s.truth[0]) / sigma_of(r, 0) << " sigma\n";
  EXPECT_GT(g.x[0] - s.truth[0], 2.0 * sigma_of(g, 0)) << g.message;
  EXPECT_LT(std::abs(r.x[0] - s.truth[0]), 3.0 * sigma_of(r, 0)) << r.message;
  EXPECT_TRUE(std::isnan(g.frame_outlier_fraction));
  EXPECT_NEAR(r.frame_outlier_fraction, 28.0 / 1500.0, 0.01);
}

TEST(GroupedLsq, TheFrameMixtureLeavesCleanProblemsAlone) {
  for (std::uint64_t seed : {41u, 42u, 43u, 44u}) {
    const Synthetic s = make_flash_like(seed, 1500, 0.45, 0.02);
    GroupedLsqOptions gaussian;
    gaussian.near_side_outliers = true;
    gaussian.frame_outliers = false;
    GroupedLsqOptions robust = gaussian;
    robust.frame_outliers = true;
    const GroupedLsqResult g = solve_grouped_lsq(s.problem, gaussian);
    const GroupedLsqResult r = solve_grouped_lsq(s.problem, robust);
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(r.x[k], g.x[k], 0.1 * sigma_of(g, k)) << "seed " << seed << ", " << k;
      EXPECT_NEAR(sigma_of(r, k), sigma_of(g, k), 0.02 * sigma_of(g, k));
    }
    EXPECT_LT(r.frame_outlier_fraction, 0.003) << r.message;
  }
}

// Each parameter's RMS over `trials` seeds of (estimate - truth) / sigma, for the problems
// make(t) gives, lies in [kMinRmsZ, kMaxRmsZ]: the RMS of 30 unit normals lies in 0.73-1.25 at
// 95 %, widened for the error of the fitted noise model itself.
constexpr double kMinRmsZ = 0.65, kMaxRmsZ = 1.45;

template <typename Make>
void expect_honest_sigmas(int trials, Make make, const std::string& label) {
  double sum_sq[3] = {0, 0, 0};
  for (int t = 0; t < trials; ++t) {
    const Synthetic s = make(t);
    const GroupedLsqResult res = solve_grouped_lsq(s.problem);
    for (int k = 0; k < 3; ++k) {
      const double z = (res.x[k] - s.truth[k]) / sigma_of(res, k);
      sum_sq[k] += z * z;
    }
  }
  for (int k = 0; k < 3; ++k) {
    const double rms = std::sqrt(sum_sq[k] / trials);
    std::cout << label << "parameter " << k << ": RMS z " << rms << "\n";
    EXPECT_GT(rms, kMinRmsZ) << "parameter " << k;
    EXPECT_LT(rms, kMaxRmsZ) << "parameter " << k;
  }
}

TEST(GroupedLsq, SigmasStayHonestWithMissedJumpFramesOverSeeds) {
  // RMS of error / sigma over seeds, each problem with 10 missed +2.9 m frames.
  expect_honest_sigmas(
      30,
      [](int t) {
        Synthetic s = make_flash_like(300 + static_cast<std::uint64_t>(t), 500, 0.45, 0.0);
        inject_frame_offsets(&s.problem, 500, 10, 2.9, t);
        return s;
      },
      "");
}

TEST(GroupedLsq, SigmasStayHonestUnderHeavyTailedFrameJitter) {
  // Student-t (4 dof) frame jitter: its tails are frames the mixture calls outlying; the sigmas
  // must still match the scatter over seeds.
  expect_honest_sigmas(
      30,
      [](int t) {
        return make_flash_like(500 + static_cast<std::uint64_t>(t), 500, 0.45, 0.0,
                               /*jitter_dof=*/4.0);
      },
      "t4 jitter, ");
}

TEST(GroupedLsq, IgnoringTheGroupsUnderestimatesTheBiasSigma) {
  const Synthetic s = make_flash_like(11, 300, 0.45, 0.0);
  GroupedLsqOptions independent;
  independent.estimate_group_variance = false;
  const GroupedLsqResult grouped = solve_grouped_lsq(s.problem);
  const GroupedLsqResult naive = solve_grouped_lsq(s.problem, independent);
  EXPECT_GT(std::sqrt(grouped.covariance(0, 0)), 3.0 * std::sqrt(naive.covariance(0, 0)));
}

TEST(GroupedLsq, SolvesUngroupedLinearProblemExactlyWithoutNoise) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const int n = 500;
  GroupedLsqProblem problem;
  problem.J.resize(n, 6);
  problem.r.resize(n);
  Eigen::VectorXd truth(6);
  truth << 0.3, -0.2, 0.1, 1e-4, -2e-4, 3e-4;
  for (int i = 0; i < n; ++i) {
    for (int k = 0; k < 6; ++k) problem.J(i, k) = gauss(rng) * (k < 3 ? 1.0 : 300.0);
    problem.r[i] = problem.J.row(i).dot(truth) + 1e-6 * gauss(rng);
  }
  const GroupedLsqResult res = solve_grouped_lsq(problem);
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(res.x[k], truth[k], 1e-6 / (k < 3 ? 1.0 : 300.0) * 20);
}

TEST(GroupedLsq, ReportsDegenerateWhenAParameterIsUnobservable) {
  Synthetic s = make_flash_like(5, 50, 0.45, 0.0);
  s.problem.J.col(2).setZero();  // dy unobservable (flat terrain at nadir)
  const GroupedLsqResult res = solve_grouped_lsq(s.problem);
  EXPECT_EQ(res.status, LsqStatus::kDegenerate);
  EXPECT_NE(res.message.find("dy"), std::string::npos) << res.message;
}

TEST(GroupedLsq, RejectsInvalidOptionsNamingTheRule) {
  GroupedLsqOptions options;
  options.huber_k = -1.0;
  options.max_iterations = 0;
  const auto errors = options.validate();
  ASSERT_EQ(errors.size(), 2u);
  EXPECT_NE(errors[0].find("max_iterations"), std::string::npos);
  EXPECT_NE(errors[1].find("huber_k"), std::string::npos);
  GroupedLsqOptions scale;
  scale.frame_outlier_scale = 1.0;
  ASSERT_EQ(scale.validate().size(), 1u);
  EXPECT_EQ(scale.validate()[0].rfind("frame_outlier_scale = 1", 0), 0u) << scale.validate()[0];
}

// The folds get their own iteration cap: a fold stopped at its cap is left out, and with two
// such folds the jackknife is dropped, so folds that need more iterations than the full solve
// allows must still converge. Here the full solve's cap is 5 (the folds need 10-20).
TEST(Jackknife, FoldsConvergeBeyondTheFullSolvesIterationCap) {
  const Synthetic s = make_flash_like(77, 400, 0.3, 0.03);
  GroupedLsqOptions lsq;
  lsq.near_side_outliers = true;
  lsq.max_iterations = 5;
  const GroupedLsqResult full = solve_grouped_lsq(s.problem, lsq);
  JackknifeOptions room;  // max_fold_iterations = 100
  const JackknifeResult ok = jackknife_covariance(s.problem, lsq, room);
  ASSERT_TRUE(ok.ok) << ok.message;
  EXPECT_EQ(ok.blocks_used, room.blocks) << ok.message;
  for (int k = 0; k < 3; ++k) {  // clean-ish data: the jackknife near the formal sigma
    const double ratio = std::sqrt(ok.covariance(k, k) / full.covariance(k, k));
    EXPECT_GT(ratio, 0.4) << k;
    EXPECT_LT(ratio, 2.5) << k;
  }
  JackknifeOptions tight;
  tight.max_fold_iterations = 5;
  const JackknifeResult dropped = jackknife_covariance(s.problem, lsq, tight);
  EXPECT_FALSE(dropped.ok) << dropped.message;
  EXPECT_LT(dropped.blocks_used, tight.blocks - 1) << dropped.message;
  JackknifeOptions bad;
  bad.max_fold_iterations = 0;
  ASSERT_EQ(bad.validate().size(), 1u);
  EXPECT_NE(bad.validate()[0].find("max_fold_iterations = 0"), std::string::npos);
}

}  // namespace
}  // namespace xcal::registration
