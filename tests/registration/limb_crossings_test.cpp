// The limb-crossing maths against simulated truths: the edge delay of a moving limb recovered by
// Gauss-Newton from binomial pixel counts (sigmas honest over seeds), the pointing fit's timing,
// boresight and size offsets from crossings of known partials (and weak parameters reported when
// the slews never move along an axis), and the range-walk law from binned medians.
#include "registration/limb_crossings.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

namespace xcal::registration {
namespace {

// A straight limb sweeping a 40 x 40 window in 12.5 s ("on": the count rises), frames at 2 Hz.
constexpr double kPixels = 1600.0;
constexpr double kSweepS = 12.5;
constexpr double kFrameS = 0.5;

double true_count(double t, double t_cross) {
  const double f = std::clamp((t - t_cross) / kSweepS + 0.5, 0.0, 1.0);
  return kPixels * f;
}

// Observed counts: each pixel on the body returns with probability p_return, a pixel off the
// body falsely with p_false (binomial draws), the observed edge lagging by `delay`.
std::vector<double> observed_counts(const std::vector<double>& t, double t_cross, double delay,
                                    double p_return, double p_false, std::mt19937_64* rng) {
  std::vector<double> n;
  for (double tf : t) {
    const int on = static_cast<int>(std::lround(true_count(tf - delay, t_cross)));
    std::binomial_distribution<int> hit(on, p_return),
        fake(static_cast<int>(kPixels) - on, p_false);
    n.push_back(hit(*rng) + fake(*rng));
  }
  return n;
}

// Gauss-Newton as the pipeline runs it: rates from the model at t +- h, then steps re-evaluating
// the predicted count at t - delay.
EdgeStep fit_delay(const std::vector<double>& t, const std::vector<double>& n_obs, double t_cross,
                   double* delay) {
  constexpr double kH = 0.25;
  EdgeFrames e;
  for (double tf : t) {
    e.n_rate_per_s.push_back((true_count(tf + kH, t_cross) - true_count(tf - kH, t_cross)) /
                             (2 * kH));
  }
  *delay = 0.0;
  EdgeStep step;
  for (int it = 0; it < 6; ++it) {
    // The model's count of pixels on the body; the fit finds the returns' level itself.
    e.n_predicted.clear();
    e.n_observed = n_obs;
    for (std::size_t k = 0; k < t.size(); ++k) {
      e.n_predicted.push_back(true_count(t[k] - *delay, t_cross));
    }
    step = edge_delay_step(e);
    if (!step.ok) break;
    *delay += step.step_s;
    if (std::abs(step.step_s) < 1e-5) break;
  }
  return step;
}

TEST(EdgeDelay, RecoversTheLagOfAMovingEdgeWithHonestSigmaOverSeeds) {
  const double t_cross = 100.0;
  std::vector<double> t;
  for (double tf = t_cross - 20.0; tf <= t_cross + 20.0; tf += kFrameS) t.push_back(tf);
  double sum_z2 = 0.0, max_abs_z = 0.0;
  constexpr int kSeeds = 200;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u(-1.5, 1.5);
    const double truth = u(rng);  // up to three frames of lag either way
    const auto n = observed_counts(t, t_cross, truth, 1.0, 0.0, &rng);
    double delay = 0.0;
    const EdgeStep s = fit_delay(t, n, t_cross, &delay);
    ASSERT_TRUE(s.ok) << s.message;
    const double z = (delay - truth) / s.sigma_s;
    sum_z2 += z * z;
    max_abs_z = std::max(max_abs_z, std::abs(z));
    EXPECT_NEAR(delay, truth, 0.01) << "seed " << seed;  // a 50th of a frame
  }
  // Noiseless counts but for rounding, shared by every frame (the edge moves a whole number of
  // pixels a frame): the quantisation term covers it.
  EXPECT_LE(std::sqrt(sum_z2 / kSeeds), 1.25);
  EXPECT_LE(max_abs_z, 2.0);
}

TEST(EdgeDelay, HonestWithMissingAndFalseReturns) {
  const double t_cross = 50.0;
  std::vector<double> t;
  for (double tf = t_cross - 20.0; tf <= t_cross + 20.0; tf += kFrameS) t.push_back(tf);
  double sum_z2 = 0.0;
  constexpr int kSeeds = 200;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    std::mt19937_64 rng(1000 + seed);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    const double truth = u(rng);
    // 70 % of the pixels on the body return, 2 % off it return falsely: counts scatter by tens.
    const auto n = observed_counts(t, t_cross, truth, 0.7, 0.02, &rng);
    double delay = 0.0;
    const EdgeStep s = fit_delay(t, n, t_cross, &delay);
    ASSERT_TRUE(s.ok) << s.message;
    const double z = (delay - truth) / s.sigma_s;
    sum_z2 += z * z;
    EXPECT_LT(std::abs(z), 4.5) << "seed " << seed;
  }
  const double rms_z = std::sqrt(sum_z2 / kSeeds);
  EXPECT_GT(rms_z, 0.75);
  EXPECT_LT(rms_z, 1.25);
}

TEST(EdgeDelay, RefusesFramesWithoutAMovingEdge) {
  EdgeFrames e;
  e.n_predicted = {1600, 1600, 1600};
  e.n_rate_per_s = {0, 0, 0};
  e.n_observed = {1500, 1510, 1490};
  const EdgeStep s = edge_delay_step(e);
  EXPECT_FALSE(s.ok);
  EXPECT_NE(s.message.find("0 with a moving edge"), std::string::npos) << s.message;
}

// Crossings of slews along +-x and +-y, off and on, at 2.6 mrad/s: d t / d boresight is
// -+1 / omega along the slew axis (a boresight ahead along the slew crosses earlier); a larger
// body crosses later going off and earlier coming on (R / omega at unit scale, R = 0.35 rad).
std::vector<CrossingDelay> make_crossings(bool only_x, double tau, const Eigen::Vector3d& p,
                                          double sigma_s, std::mt19937_64* rng) {
  constexpr double kOmega = 2.6e-3;
  constexpr double kLimbRad = 0.35;
  std::normal_distribution<double> noise(0.0, sigma_s);
  std::vector<CrossingDelay> out;
  for (int slew = 0; slew < 6; ++slew) {
    const int axis = only_x ? 0 : slew % 2;
    for (int dir : {+1, -1}) {
      for (int off : {1, 0}) {
        CrossingDelay c;
        c.sigma_s = sigma_s;
        c.dt_d_param(axis) = -dir / kOmega;
        c.dt_d_param(1 - axis) = 0.1 * dir / kOmega * (slew % 3 - 1);  // a limb not square on
        c.dt_d_param(2) = (off ? 1.0 : -1.0) * kLimbRad / kOmega;
        c.delay_s = tau + c.dt_d_param.dot(p) + noise(*rng);
        out.push_back(c);
      }
    }
  }
  return out;
}

TEST(LimbPointing, RecoversTimingBoresightAndSizeWithHonestSigmas) {
  double z2[4] = {0, 0, 0, 0};
  constexpr int kSeeds = 300;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> g(0.0, 1.0);
    const double tau = 0.05 * g(rng);
    const Eigen::Vector3d p(3e-5 * g(rng), 3e-5 * g(rng), -2e-3 * std::abs(g(rng)));
    const auto crossings = make_crossings(false, tau, p, 0.02, &rng);
    const LimbPointingFit f = fit_limb_pointing(crossings);
    ASSERT_TRUE(f.ok) << f.message;
    ASSERT_TRUE(f.weak.empty()) << f.message;
    const double e[4] = {f.timing_offset_s - tau, f.boresight_rad.x() - p.x(),
                         f.boresight_rad.y() - p.y(), f.size_offset - p.z()};
    const double s[4] = {f.timing_offset_sigma_s, f.boresight_sigma_rad.x(),
                         f.boresight_sigma_rad.y(), f.size_offset_sigma};
    for (int k = 0; k < 4; ++k) {
      ASSERT_GT(s[k], 0.0);
      z2[k] += e[k] * e[k] / (s[k] * s[k]);
    }
  }
  for (int k = 0; k < 4; ++k) {
    const double rms = std::sqrt(z2[k] / kSeeds);
    // The reduced chi-square inflates only when above 1: RMS z slightly under 1 is expected.
    EXPECT_GT(rms, 0.7) << "parameter " << k;
    EXPECT_LT(rms, 1.2) << "parameter " << k;
  }
}

TEST(LimbPointing, ReportsTheAxisNoSlewMovesAlongAsWeak) {
  std::mt19937_64 rng(7);
  auto crossings = make_crossings(true, 0.01, Eigen::Vector3d(2e-5, 0.0, -1e-3), 0.02, &rng);
  for (auto& c : crossings) c.dt_d_param(1) = 0.0;  // nothing depends on dy
  const LimbPointingFit f = fit_limb_pointing(crossings);
  ASSERT_TRUE(f.ok);
  ASSERT_EQ(f.weak.size(), 1u);
  EXPECT_EQ(f.weak[0], "boresight_dy");
  EXPECT_TRUE(std::isnan(f.boresight_rad.y()));
  EXPECT_NEAR(f.boresight_rad.x(), 2e-5, 4 * f.boresight_sigma_rad.x());
}

TEST(LimbPointing, OneLimbPerSlewAxisLeavesBoresightAndSizeWeakButTimes) {
  // Off and back across one limb per axis: a boresight ahead along the slew and a smaller body
  // move both crossings alike.
  constexpr double kOmega = 13.9e-3, kLimbRad = 0.35;
  std::mt19937_64 rng(11);
  std::normal_distribution<double> noise(0.0, 0.01);
  std::vector<CrossingDelay> crossings;
  for (int axis = 0; axis < 2; ++axis) {
    for (int off : {1, 0}) {
      CrossingDelay c;
      c.sigma_s = 0.01;
      const double sign = off ? 1.0 : -1.0;
      c.dt_d_param(axis) = -sign / kOmega;
      c.dt_d_param(2) = sign * kLimbRad / kOmega;
      c.delay_s = 0.02 + c.dt_d_param.dot(Eigen::Vector3d(5e-5, -7e-5, -1e-3)) + noise(rng);
      crossings.push_back(c);
    }
  }
  const LimbPointingFit f = fit_limb_pointing(crossings);
  ASSERT_TRUE(f.ok) << f.message;
  EXPECT_EQ(f.weak, (std::vector<std::string>{"boresight_dx", "boresight_dy", "size_offset"}));
  EXPECT_TRUE(std::isnan(f.boresight_rad.x()));
  EXPECT_TRUE(std::isnan(f.size_offset));
  ASSERT_TRUE(std::isfinite(f.timing_offset_sigma_s));
  EXPECT_NEAR(f.timing_offset_s, 0.02, 4 * f.timing_offset_sigma_s);
}

TEST(LimbPointing, NeedsTwoCrossings) {
  const LimbPointingFit f = fit_limb_pointing({CrossingDelay{0.1, 0.01, {1, 2, 3}}});
  EXPECT_FALSE(f.ok);
  EXPECT_NE(f.message.find("1 crossings"), std::string::npos) << f.message;
}

TEST(RangeWalk, RecoversOffsetAndCoefficientFromBins) {
  // Bins of 10 deg at 750 m with a 0.818 mrad IFOV: x = R i tan(theta) at the bin centres.
  double z2[2] = {0, 0};
  constexpr int kSeeds = 300;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> g(0.0, 1.0);
    std::vector<double> x, y, s;
    for (int b = 0; b < 8; ++b) {
      const double theta = (b * 10.0 + 5.0) * 3.14159265358979323846 / 180.0;
      x.push_back(750.0 * 0.818e-3 * std::tan(theta));
      s.push_back(0.01 * (1 + b));
      y.push_back(0.03 + 0.5 * x.back() + s.back() * g(rng));
    }
    const RangeWalkFit f = fit_range_walk(x, y, s);
    ASSERT_TRUE(f.ok) << f.message;
    z2[0] += std::pow((f.offset_m - 0.03) / f.offset_sigma_m, 2);
    z2[1] += std::pow((f.coefficient - 0.5) / f.coefficient_sigma, 2);
  }
  for (double v : z2) {
    EXPECT_GT(std::sqrt(v / kSeeds), 0.7);
    EXPECT_LT(std::sqrt(v / kSeeds), 1.2);
  }
}

TEST(RangeWalk, NeedsTwoBinsWithData) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const RangeWalkFit f = fit_range_walk({0.1, 0.2, 0.3}, {0.05, nan, nan}, {0.01, 0.01, 0.01});
  EXPECT_FALSE(f.ok);
}

}  // namespace
}  // namespace xcal::registration
