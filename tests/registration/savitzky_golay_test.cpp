// Savitzky-Golay smoothing: classic tables, scipy / numpy reference values
// (fixtures/savitzky_golay/make_reference.py), exact reproduction of polynomials, gaps, missing
// and excluded samples, and the detrended SD on white noise against its closed form.
#include "registration/savitzky_golay.hpp"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <cmath>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace xcal::registration {
namespace {

constexpr double kWeightTol = 1e-14;     // table weights are exact rationals
constexpr double kReferenceTol = 1e-12;  // against scipy / numpy on O(1) values
constexpr double kPolyRelTol = 1e-9;     // polynomial reproduction, relative to the values' scale

struct Table {
  std::vector<std::vector<double>> columns;
};

Table read_fixture(const std::string& name) {
  const std::string path = std::string(XCAL_SOURCE_DIR) + "/fixtures/savitzky_golay/" + name;
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open " + path);
  Table table;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::stringstream ss(line);
    std::string cell;
    std::size_t c = 0;
    while (std::getline(ss, cell, ',')) {
      if (table.columns.size() <= c) table.columns.emplace_back();
      table.columns[c++].push_back(std::stod(cell));
    }
  }
  return table;
}

double max_abs(const std::vector<double>& v) {
  double m = 0.0;
  for (double x : v) m = std::max(m, std::abs(x));
  return m;
}

// A cubic with all four terms of similar size over [0, span].
double cubic(double x, double span) {
  const double u = x / span;
  return 3.0 - 2.0 * u + 5.0 * u * u - 4.0 * u * u * u;
}

TEST(SavitzkyGolayWeights, MatchTheClassicTables) {
  // Savitzky & Golay 1964, Table I (smoothing, quadratic/cubic): 5 and 7 points.
  const std::vector<double> w5 = savitzky_golay_weights(5, 2, 2);
  const double t5[] = {-3, 12, 17, 12, -3};
  for (int j = 0; j < 5; ++j) EXPECT_NEAR(w5[j], t5[j] / 35.0, kWeightTol) << j;
  const std::vector<double> w5c = savitzky_golay_weights(5, 3, 2);
  for (int j = 0; j < 5; ++j) EXPECT_NEAR(w5c[j], t5[j] / 35.0, kWeightTol) << j;
  const std::vector<double> w7 = savitzky_golay_weights(7, 2, 3);
  const double t7[] = {-2, 3, 6, 7, 6, 3, -2};
  for (int j = 0; j < 7; ++j) EXPECT_NEAR(w7[j], t7[j] / 21.0, kWeightTol) << j;
  // The end point of the 5-point quadratic, from the normal equations by hand:
  // (31, 9, -3, -5, 3) / 35.
  const std::vector<double> e5 = savitzky_golay_weights(5, 2, 0);
  const double te5[] = {31, 9, -3, -5, 3};
  for (int j = 0; j < 5; ++j) EXPECT_NEAR(e5[j], te5[j] / 35.0, kWeightTol) << j;
}

TEST(SavitzkyGolayWeights, CentralWeightOf51PointCubicMatchesClosedFormAndScipy) {
  const Table ref = read_fixture("weights_51_3.csv");
  const std::vector<double> w = savitzky_golay_weights(51, 3, 25);
  ASSERT_EQ(ref.columns.at(1).size(), 51u);
  for (int j = 0; j < 51; ++j) EXPECT_NEAR(w[j], ref.columns[1][j], kReferenceTol) << j;
  // h0 = 3 (3 m^2 + 3 m - 1) / ((2m - 1)(2m + 1)(2m + 3)), m = 25 (quadratic/cubic smoothing).
  const double m = 25.0;
  const double h0 = 3.0 * (3 * m * m + 3 * m - 1) / ((2 * m - 1) * (2 * m + 1) * (2 * m + 3));
  EXPECT_NEAR(w[25], h0, kWeightTol);
}

TEST(SavitzkyGolayWeights, RejectsImpossibleArguments) {
  EXPECT_THROW(savitzky_golay_weights(5, 5, 2), std::invalid_argument);
  EXPECT_THROW(savitzky_golay_weights(5, 2, 5), std::invalid_argument);
  EXPECT_THROW(savitzky_golay_weights(0, 0, 0), std::invalid_argument);
}

TEST(SavitzkyGolaySmooth, MatchesScipyInterpModeIncludingEnds) {
  const Table ref = read_fixture("even_51_3.csv");
  const std::vector<double> s = savitzky_golay_smooth(ref.columns.at(1), 51, 3);
  ASSERT_EQ(s.size(), ref.columns[2].size());
  for (std::size_t i = 0; i < s.size(); ++i) EXPECT_NEAR(s[i], ref.columns[2][i], kReferenceTol);
  // The time-axis overload on an even axis is the same filter.
  const std::vector<double> s_t = savitzky_golay_smooth(ref.columns[0], ref.columns[1], {});
  for (std::size_t i = 0; i < s.size(); ++i) EXPECT_NEAR(s_t[i], ref.columns[2][i], kReferenceTol);
}

TEST(SavitzkyGolaySmooth, ShortSeriesIsOnePolynomialThroughAll) {
  const Table ref = read_fixture("short_30_3.csv");
  const std::vector<double> s = savitzky_golay_smooth(ref.columns.at(1), 51, 3);
  const std::vector<double> s_t = savitzky_golay_smooth(ref.columns[0], ref.columns[1], {});
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_NEAR(s[i], ref.columns[2][i], kReferenceTol);
    EXPECT_NEAR(s_t[i], ref.columns[2][i], kReferenceTol);
  }
  // Three samples allow a quadratic at most: it interpolates them.
  const std::vector<double> three = {1.0, -2.0, 5.0};
  const std::vector<double> s3 = savitzky_golay_smooth(three, 51, 3);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(s3[i], three[i], kReferenceTol);
}

TEST(SavitzkyGolaySmooth, MatchesNumpyLocalFitsOnUnevenAxisNearRealEpochs) {
  const Table ref = read_fixture("uneven_51_3.csv");
  const std::vector<double> s = savitzky_golay_smooth(ref.columns.at(0), ref.columns[1], {});
  for (std::size_t i = 0; i < s.size(); ++i) EXPECT_NEAR(s[i], ref.columns[2][i], kReferenceTol);
}

TEST(SavitzkyGolaySmooth, ReproducesPolynomialsUpToItsOrderExactly) {
  for (int order = 0; order <= 4; ++order) {
    for (int window : {5, 7, 21, 51}) {
      if (order >= window - 1) continue;
      const int n = 137;
      std::vector<double> y(n);
      for (int i = 0; i < n; ++i) {
        double v = 0.0;
        for (int p = 0; p <= order; ++p) v += (p % 2 ? -1.5 : 2.0) * std::pow(i / 68.0, p);
        y[i] = 100.0 * v;
      }
      const std::vector<double> s = savitzky_golay_smooth(y, window, order);
      const double scale = max_abs(y);
      for (int i = 0; i < n; ++i) {
        ASSERT_NEAR(s[i], y[i], kPolyRelTol * scale)
            << "order " << order << " window " << window << " sample " << i;
      }
    }
  }
}

TEST(SavitzkyGolaySmooth, ReproducesCubicOnJitteredAxisAtRealEpochs) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> jitter(-0.045, 0.045);
  const int n = 600;
  std::vector<double> t(n), y(n);
  for (int i = 0; i < n; ++i) {
    t[i] = 6.2e8 + 0.1 * i + jitter(rng);
    y[i] = cubic(t[i] - 6.2e8, 60.0);
  }
  const std::vector<double> s = savitzky_golay_smooth(t, y, {});
  const double scale = max_abs(y);
  for (int i = 0; i < n; ++i) ASSERT_NEAR(s[i], y[i], kPolyRelTol * scale) << i;
}

TEST(SavitzkyGolaySmooth, AllowsRepeatedEpochsAndStillReproducesACubic) {
  std::vector<double> t, y;
  for (int i = 0; i < 200; ++i) {
    t.push_back(0.1 * (i / 2));  // every epoch twice
    y.push_back(cubic(t.back(), 10.0));
  }
  const std::vector<double> s = savitzky_golay_smooth(t, y, {});
  for (std::size_t i = 0; i < t.size(); ++i) ASSERT_NEAR(s[i], y[i], kPolyRelTol * 10.0) << i;
  // A window with two distinct epochs allows a line at most: the mean at each epoch.
  const std::vector<double> s2 = savitzky_golay_smooth({0.0, 0.0, 1.0, 1.0}, {1, 3, 5, 9}, {});
  EXPECT_NEAR(s2[0], 2.0, kReferenceTol);
  EXPECT_NEAR(s2[3], 7.0, kReferenceTol);
}

TEST(SavitzkyGolaySmooth, DoesNotDependOnTheThreadCount) {
  std::mt19937_64 rng(13);
  std::normal_distribution<double> noise(0.0, 1.0);
  const int n = 50000;
  std::vector<double> t(n), y(n);
  for (int i = 0; i < n; ++i) {
    t[i] = 6.2e8 + 1e-4 * i;  // OLA-like 10 kHz
    y[i] = noise(rng);
  }
  const std::vector<double> parallel = savitzky_golay_smooth(t, y, {});
  std::vector<double> serial;
  {
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    serial = savitzky_golay_smooth(t, y, {});
  }
  ASSERT_EQ(serial.size(), parallel.size());
  for (int i = 0; i < n; ++i) ASSERT_EQ(serial[i], parallel[i]) << i;  // bitwise
}

TEST(SavitzkyGolaySmooth, SplitsAtGapsSoEachSideKeepsItsOwnCubic) {
  // Two different cubics separated by a 5 s gap (50 missing frames): both reproduced exactly,
  // which a filter reaching across the gap could not do.
  std::vector<double> t, y;
  for (int i = 0; i < 200; ++i) {
    t.push_back(0.1 * i);
    y.push_back(cubic(t.back(), 20.0));
  }
  for (int i = 0; i < 120; ++i) {
    t.push_back(25.0 + 0.1 * i);
    y.push_back(-7.0 + 2.0 * cubic(t.back() - 25.0, 5.0));
  }
  const std::vector<double> s = savitzky_golay_smooth(t, y, {});
  for (std::size_t i = 0; i < t.size(); ++i) ASSERT_NEAR(s[i], y[i], kPolyRelTol * 20.0) << i;
  // With gap splitting disabled by a huge factor the filter does reach across and errs.
  SavitzkyGolayOptions no_split;
  no_split.max_gap_factor = 1e6;
  const std::vector<double> s_across = savitzky_golay_smooth(t, y, no_split);
  EXPECT_GT(std::abs(s_across[199] - y[199]), 1e-3);
}

TEST(SavitzkyGolaySmooth, SkipsNanSamplesAndEqualsTheFilterWithoutThem) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> noise(0.0, 1.0);
  const int n = 300;
  std::vector<double> t(n), y(n);
  for (int i = 0; i < n; ++i) {
    t[i] = 0.1 * i;
    y[i] = noise(rng);
  }
  std::vector<double> t_kept, y_kept;
  for (int i = 0; i < n; ++i) {
    if (i % 17 == 3) {
      y[i] = std::numeric_limits<double>::quiet_NaN();  // isolated: no gap (step 0.2 s < 0.3 s)
    } else {
      t_kept.push_back(t[i]);
      y_kept.push_back(y[i]);
    }
  }
  const std::vector<double> s = savitzky_golay_smooth(t, y, {});
  const std::vector<double> s_kept = savitzky_golay_smooth(t_kept, y_kept, {});
  std::size_t k = 0;
  for (int i = 0; i < n; ++i) {
    if (std::isnan(y[i])) {
      EXPECT_TRUE(std::isnan(s[i])) << i;
    } else {
      EXPECT_NEAR(s[i], s_kept[k++], kReferenceTol) << i;
    }
  }
}

TEST(SavitzkyGolayBaseline, ExcludedSamplesLeaveTheFitAndGetTheBaselineUnderThem) {
  const int n = 400;
  std::vector<double> t(n), y(n), truth(n);
  std::vector<char> exclude(n, 0);
  for (int i = 0; i < n; ++i) {
    t[i] = 0.1 * i;
    truth[i] = cubic(t[i], 40.0);
    y[i] = truth[i];
  }
  // Runs of 1 to 5 jump frames of +2.9 m, including at both ends of the series.
  for (int start : {0, 37, 120, 121, 250, 396}) {
    for (int i = start; i < std::min(n, start + 1 + start % 5); ++i) {
      y[i] += 2.9;
      exclude[i] = 1;
    }
  }
  const std::vector<double> b = savitzky_golay_baseline(t, y, exclude, {});
  for (int i = 0; i < n; ++i) ASSERT_NEAR(b[i], truth[i], kPolyRelTol * 10.0) << i;
  const DetrendedPrecision p = sg_detrended_sd(t, y, exclude, {});
  EXPECT_EQ(p.status, "ok");
  EXPECT_NEAR(p.sd_m, 0.0, 1e-9);
  std::size_t n_excluded = 0;
  for (char e : exclude) n_excluded += e != 0;
  EXPECT_EQ(p.n, n - n_excluded);
}

TEST(SgDetrendedSd, IsSqrtOneMinusH0OfTheNoiseOnWhiteNoise) {
  // Residual of a linear smoother on white noise: var = s^2 (1 - 2 h0 + sum h^2) = s^2 (1 - h0)
  // (the hat matrix is a projection). 51-point cubic: sqrt(1 - 0.044146) = 0.97768.
  const double m = 25.0;
  const double h0 = 3.0 * (3 * m * m + 3 * m - 1) / ((2 * m - 1) * (2 * m + 1) * (2 * m + 3));
  const double factor = std::sqrt(1.0 - h0);
  const double noise_sd_m = 0.6;
  const int n = 20000;
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> noise(0.0, noise_sd_m);
    std::vector<double> t(n), y(n), pure(n);
    for (int i = 0; i < n; ++i) {
      t[i] = 0.1 * i;
      pure[i] = noise(rng);
      y[i] = pure[i] + 5.0 * std::sin(t[i] / 300.0);  // a slow trend the filter removes
    }
    double ss = 0.0;
    for (double v : pure) ss += v * v;
    const double sample_sd = std::sqrt(ss / n);  // compare with the noise actually drawn
    const DetrendedPrecision p = sg_detrended_sd(t, y, {}, {});
    ASSERT_EQ(p.status, "ok") << p.message;
    EXPECT_EQ(p.window, 51);
    EXPECT_EQ(p.order, 3);
    EXPECT_EQ(p.n, static_cast<std::size_t>(n));
    // Sampling error of the ratio: about 1 / sqrt(2 n) = 0.005; 4 of it.
    const double tol = 4.0 / std::sqrt(2.0 * n);
    EXPECT_NEAR(p.sd_m / sample_sd, factor, tol) << "seed " << seed;
    EXPECT_NEAR(p.sd_m / noise_sd_m, 0.98, 0.01 + tol) << "seed " << seed;
  }
}

TEST(SgDetrendedSd, LeavesShortSegmentsOutAndSaysSo) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::vector<double> t, y;
  for (int i = 0; i < 300; ++i) {
    t.push_back(0.1 * i);
    y.push_back(noise(rng));
  }
  for (int i = 0; i < 20; ++i) {  // an island of 20 frames after a 10 s gap
    t.push_back(40.0 + 0.1 * i);
    y.push_back(noise(rng));
  }
  const DetrendedPrecision p = sg_detrended_sd(t, y, {}, {});
  EXPECT_EQ(p.status, "ok");
  EXPECT_EQ(p.n, 300u);
  EXPECT_NE(p.message.find("20 in segments shorter"), std::string::npos) << p.message;
}

TEST(SgDetrendedSd, FailsWithAMessageWhenNothingIsLeft) {
  const std::vector<double> t = {0.0, 0.1, 0.2};
  const std::vector<double> y = {1.0, 2.0, 3.0};
  const DetrendedPrecision p = sg_detrended_sd(t, y, {}, {});
  EXPECT_EQ(p.status, "failed");
  EXPECT_TRUE(std::isnan(p.sd_m));
  EXPECT_NE(p.message.find("too few residuals"), std::string::npos) << p.message;
}

TEST(SavitzkyGolayOptions, ValidateNamesEveryBrokenRule) {
  SavitzkyGolayOptions o;
  EXPECT_TRUE(o.validate().empty());
  o.window = 4;
  o.order = 4;
  o.max_gap_factor = 0.5;
  const std::vector<std::string> problems = o.validate();
  ASSERT_EQ(problems.size(), 3u);
  EXPECT_EQ(problems[0], "window = 4: must be odd");
  EXPECT_EQ(problems[1], "order = 4: must be < window = 4");
  EXPECT_EQ(problems[2], "max_gap_factor = 0.5: must be >= 1");
}

TEST(SavitzkyGolaySmooth, RejectsBadInputWithAMessage) {
  EXPECT_THROW(savitzky_golay_smooth(std::vector<double>{1, 2, 3}, 4, 2), std::invalid_argument);
  try {
    savitzky_golay_smooth(std::vector<double>{1, std::nan(""), 3}, 5, 2);
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("y[1]"), std::string::npos) << e.what();
  }
  try {
    savitzky_golay_smooth(std::vector<double>{0.0, 0.2, 0.1}, std::vector<double>{1, 2, 3}, {});
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("t[2]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(savitzky_golay_smooth(std::vector<double>{0.0}, std::vector<double>{1, 2}, {}),
               std::invalid_argument);
  EXPECT_THROW(savitzky_golay_baseline({0.0, 1.0}, {1.0, 2.0}, {1}, {}), std::invalid_argument);
}

}  // namespace
}  // namespace xcal::registration
