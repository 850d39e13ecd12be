// Range-jump detection: detrended frame offsets, a tied-variance two-Gaussian mixture by EM,
// and the tests that let the mixture collapse to "no jumps".
#include "registration/range_jumps.hpp"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "registration/statistics.hpp"

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kLog2Pi = 1.8378770664093453;
constexpr std::size_t kMinFramesWithData = 10;

// Running median over `window` samples with data (by position among them), the window clamped
// to the first / last `window` at the ends like the Savitzky-Golay fit. Robust first baseline:
// a few per cent of jump frames barely move it.
std::vector<double> running_median(const std::vector<double>& y,
                                   const std::vector<std::size_t>& data, int window) {
  std::vector<double> out(y.size(), kNaN);
  const std::size_t m = data.size();
  const std::size_t w = std::min<std::size_t>(static_cast<std::size_t>(window), m);
  const std::size_t half = w / 2;
  std::vector<double> scratch(w);
  for (std::size_t k = 0; k < m; ++k) {
    const std::size_t start = std::min(k >= half ? k - half : std::size_t{0}, m - w);
    for (std::size_t j = 0; j < w; ++j) scratch[j] = y[data[start + j]];
    out[data[k]] = median(scratch);
  }
  return out;
}

struct Mixture {
  double pi = 0.0;  // weight of the jump component
  double mu0 = 0.0;
  double mu1 = 0.0;
  double s = 0.0;  // tied SD
  double log_likelihood = -std::numeric_limits<double>::infinity();
  std::vector<double> posterior;  // p(jump | d_i)
  bool collapsed = false;         // the jump component lost all weight
  bool converged = false;
  int iterations = 0;
};

// EM for p(d) = (1 - pi) N(mu0, s^2) + pi N(mu1, s^2) (Dempster et al. 1977; tied variance:
// the jump adds a constant, not noise). Sums run in index order: deterministic.
Mixture fit_mixture(const std::vector<double>& d, Mixture m, const RangeJumpOptions& options) {
  const std::size_t n = d.size();
  const double s_floor = 1e-9 * std::max(1.0, m.s);
  m.posterior.assign(n, 0.0);
  double previous = -std::numeric_limits<double>::infinity();
  for (int it = 0; it < options.max_em_iterations; ++it) {
    m.iterations = it + 1;
    // E step, in logs so that far tails do not underflow. The tied variance lets the
    // normalisation -log(s sqrt(2 pi)) come out of the sum: one exp and one log1p a sample.
    double ll = 0.0;
    const double log_w0 = std::log1p(-m.pi);
    const double log_w1 = std::log(m.pi);
    const double inv_s = 1.0 / m.s;
    for (std::size_t i = 0; i < n; ++i) {
      const double z0 = (d[i] - m.mu0) * inv_s;
      const double z1 = (d[i] - m.mu1) * inv_s;
      const double a = log_w0 - 0.5 * z0 * z0;
      const double b = log_w1 - 0.5 * z1 * z1;
      const double e = std::exp(-std::abs(b - a));
      m.posterior[i] = b > a ? 1.0 / (1.0 + e) : e / (1.0 + e);
      ll += std::max(a, b) + std::log1p(e);
    }
    ll -= static_cast<double>(n) * (0.5 * kLog2Pi + std::log(m.s));
    m.log_likelihood = ll;
    // M step.
    double n1 = 0.0, sum0 = 0.0, sum1 = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      n1 += m.posterior[i];
      sum1 += m.posterior[i] * d[i];
      sum0 += (1.0 - m.posterior[i]) * d[i];
    }
    const double n0 = static_cast<double>(n) - n1;
    if (n1 < 1e-6 || n0 < 1e-6) {
      m.collapsed = true;
      return m;
    }
    m.pi = n1 / static_cast<double>(n);
    m.mu0 = sum0 / n0;
    m.mu1 = sum1 / n1;
    double ss = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      const double r0 = d[i] - m.mu0;
      const double r1 = d[i] - m.mu1;
      ss += (1.0 - m.posterior[i]) * r0 * r0 + m.posterior[i] * r1 * r1;
    }
    m.s = std::max(std::sqrt(ss / static_cast<double>(n)), s_floor);
    // Without jumps EM crawls for hundreds of iterations as the second component melts into a
    // tail of the first. Once it is well inside the acceptance bounds it cannot be accepted:
    // abandon it (with jumps EM converges in under 30 iterations).
    if (std::abs(m.mu1 - m.mu0) < 0.5 * options.min_separation_sigma * m.s) {
      m.collapsed = true;
      return m;
    }
    if (std::abs(ll - previous) <= options.em_tolerance * static_cast<double>(n)) {
      m.converged = true;
      break;
    }
    previous = ll;
  }
  return m;
}

// Log-likelihood of one Gaussian at its maximum (mean and ddof-0 SD of d).
double single_gaussian_log_likelihood(const std::vector<double>& d) {
  const MeanSd ms = mean_sd(d);
  const double n = static_cast<double>(d.size());
  return -0.5 * n * (kLog2Pi + 1.0) - n * std::log(ms.sd);
}

struct Classification {
  bool found = false;
  std::vector<char> is_jump;  // per offset
  Mixture mixture;
  double bic_improvement = kNaN;
  std::string message;
};

// Fits the mixture from each seed; keeps the accepted fit of highest likelihood.
Classification classify(const std::vector<double>& d, const RangeJumpOptions& options) {
  Classification out;
  out.is_jump.assign(d.size(), 0);
  const double n = static_cast<double>(d.size());
  const double m0 = median(d);
  double s_robust = mad_sd(d);
  if (!(s_robust > 0.0)) s_robust = mean_sd(d).sd;
  if (!(s_robust > 0.0)) {
    out.message = "no jumps: the frame offsets are all equal";
    return out;
  }
  const double sign = options.expected_jump_m > 0.0 ? 1.0 : -1.0;
  std::vector<double> seeds = {options.expected_jump_m};
  auto data_seed = [&](double side) {
    double sum = 0.0;
    std::size_t count = 0;
    for (double v : d) {
      if (side * (v - m0) > options.seed_threshold_sigma * s_robust) {
        sum += v - m0;
        ++count;
      }
    }
    if (count >= options.min_jump_frames) seeds.push_back(sum / static_cast<double>(count));
  };
  data_seed(sign);
  if (options.two_sided) {
    seeds.push_back(-options.expected_jump_m);
    data_seed(-sign);
  }
  const double bic_one = -2.0 * single_gaussian_log_likelihood(d) + 2.0 * std::log(n);
  double best_ll = -std::numeric_limits<double>::infinity();
  std::string best_reject;
  for (double jump : seeds) {
    Mixture seed;
    seed.mu0 = m0;
    seed.mu1 = m0 + jump;
    seed.s = s_robust;
    // Prior weight: the share of offsets past the midpoint, at least min_jump_frames.
    std::size_t beyond = 0;
    for (double v : d) beyond += (jump > 0 ? v - m0 > 0.5 * jump : v - m0 < 0.5 * jump);
    seed.pi = std::clamp(
        std::max(static_cast<double>(beyond), static_cast<double>(options.min_jump_frames)) / n,
        1.0 / n, 0.5);
    const Mixture fit = fit_mixture(d, seed, options);
    std::string reject;
    std::size_t n_jump = 0;
    for (double p : fit.posterior) n_jump += p > options.posterior_threshold;
    const double separation = fit.mu1 - fit.mu0;
    // Jumps are one-sided, noise tails are not: the frames as far from mu0 on the other side
    // estimate how many of the classified frames are tail noise (a heavy-tailed series without
    // jumps fills both sides alike; with jumps the mirror holds a few per cent of them).
    const double side = separation >= 0.0 ? 1.0 : -1.0;
    double reach = std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < d.size(); ++i) {
      if (fit.posterior[i] > options.posterior_threshold) {
        reach = std::min(reach, side * (d[i] - fit.mu0));
      }
    }
    std::size_t n_mirror = 0;
    for (double v : d) n_mirror += -side * (v - fit.mu0) >= reach;
    const double bic_two = -2.0 * fit.log_likelihood + 4.0 * std::log(n);
    const double improvement = bic_one - bic_two;
    if (fit.collapsed) {
      reject = "the jump component lost its weight or sank into the baseline";
    } else if (!fit.converged) {
      reject = fmt::format("EM still moving after {} iterations", options.max_em_iterations);
    } else if (!options.two_sided && separation * sign <= 0.0) {
      reject = fmt::format("the second component sits on the other side ({:.3f} m)", separation);
    } else if (std::abs(separation) < options.min_separation_sigma * fit.s) {
      reject = fmt::format("separation {:.3f} m < {} x noise SD {:.3f} m", separation,
                           options.min_separation_sigma, fit.s);
    } else if (n_jump < options.min_jump_frames) {
      reject = fmt::format("{} frames classified, fewer than {}", n_jump, options.min_jump_frames);
    } else if (static_cast<double>(n_mirror) >
               (1.0 - options.min_excess_over_mirror) * static_cast<double>(n_jump)) {
      reject = fmt::format(
          "{} frames classified but {} as far on the other side: heavy-tailed noise, not jumps",
          n_jump, n_mirror);
    } else if (!(improvement > options.min_bic_improvement)) {
      reject =
          fmt::format("BIC improvement {:.1f} <= {}", improvement, options.min_bic_improvement);
    }
    if (!reject.empty()) {
      if (best_reject.empty()) best_reject = fmt::format("seed {:+.2f} m: {}", jump, reject);
      continue;
    }
    if (fit.log_likelihood > best_ll) {
      best_ll = fit.log_likelihood;
      out.found = true;
      out.mixture = fit;
      out.bic_improvement = improvement;
    }
  }
  if (!out.found) {
    out.message = "no jumps: " + best_reject;
    return out;
  }
  for (std::size_t i = 0; i < d.size(); ++i) {
    out.is_jump[i] = out.mixture.posterior[i] > options.posterior_threshold;
  }
  return out;
}

// Standard error of mu1 - mu0 from the empirical information of the mixture (Meilijson 1989):
// the sum of outer products of the per-frame scores of the observed-data log-likelihood, which
// for a mixture are the posterior-weighted complete-data scores. Unlike s sqrt(1/n1 + 1/n0)
// it knows that overlapping components share frames (at 0.8 m jitter it is about 1.3x larger).
double size_standard_error(const std::vector<double>& d, const Mixture& m) {
  Eigen::Matrix4d info = Eigen::Matrix4d::Zero();  // (mu0, mu1, s, pi)
  const double s2 = m.s * m.s;
  for (std::size_t i = 0; i < d.size(); ++i) {
    const double r = m.posterior[i];
    const double e0 = d[i] - m.mu0;
    const double e1 = d[i] - m.mu1;
    Eigen::Vector4d g;
    g(0) = (1.0 - r) * e0 / s2;
    g(1) = r * e1 / s2;
    g(2) = ((1.0 - r) * e0 * e0 + r * e1 * e1) / (s2 * m.s) - 1.0 / m.s;
    g(3) = r / m.pi - (1.0 - r) / (1.0 - m.pi);
    info += g * g.transpose();
  }
  const Eigen::Vector4d a(-1.0, 1.0, 0.0, 0.0);
  const Eigen::LDLT<Eigen::Matrix4d> ldlt(info);
  if (ldlt.info() != Eigen::Success) return kNaN;
  const double var = a.dot(ldlt.solve(a));
  return var > 0.0 ? std::sqrt(var) : kNaN;
}

}  // namespace

std::vector<std::string> RangeJumpOptions::validate() const {
  std::vector<std::string> problems;
  if (!std::isfinite(expected_jump_m) || expected_jump_m == 0.0) {
    problems.push_back(
        fmt::format("expected_jump_m = {}: must be finite and != 0", expected_jump_m));
  }
  for (const std::string& p : baseline.validate()) problems.push_back("baseline." + p);
  if (!(min_separation_sigma > 0.0)) {
    problems.push_back(fmt::format("min_separation_sigma = {}: must be > 0", min_separation_sigma));
  }
  if (!(posterior_threshold > 0.0 && posterior_threshold < 1.0)) {
    problems.push_back(
        fmt::format("posterior_threshold = {}: must be in (0, 1)", posterior_threshold));
  }
  if (!(baseline_exclusion_posterior > 0.0 &&
        baseline_exclusion_posterior <= posterior_threshold)) {
    problems.push_back(
        fmt::format("baseline_exclusion_posterior = {}: must be in (0, posterior_threshold = {}]",
                    baseline_exclusion_posterior, posterior_threshold));
  }
  if (!(min_excess_over_mirror >= 0.0 && min_excess_over_mirror <= 1.0)) {
    problems.push_back(
        fmt::format("min_excess_over_mirror = {}: must be in [0, 1]", min_excess_over_mirror));
  }
  if (min_jump_frames < 1) {
    problems.push_back(fmt::format("min_jump_frames = {}: must be >= 1", min_jump_frames));
  }
  if (!(min_bic_improvement >= 0.0)) {
    problems.push_back(fmt::format("min_bic_improvement = {}: must be >= 0", min_bic_improvement));
  }
  if (!(seed_threshold_sigma > 0.0)) {
    problems.push_back(fmt::format("seed_threshold_sigma = {}: must be > 0", seed_threshold_sigma));
  }
  if (max_rounds < 1) problems.push_back(fmt::format("max_rounds = {}: must be >= 1", max_rounds));
  if (max_em_iterations < 1) {
    problems.push_back(fmt::format("max_em_iterations = {}: must be >= 1", max_em_iterations));
  }
  if (!(em_tolerance > 0.0)) {
    problems.push_back(fmt::format("em_tolerance = {}: must be > 0", em_tolerance));
  }
  return problems;
}

RangeJumpResult detect_range_jumps(const std::vector<double>& t,
                                   const std::vector<double>& frame_residual_m,
                                   const RangeJumpOptions& options) {
  const std::vector<std::string> problems = options.validate();
  if (!problems.empty()) {
    std::string all = "RangeJumpOptions:";
    for (const std::string& p : problems) all += " " + p + ";";
    throw std::invalid_argument(all);
  }
  const std::vector<double>& y = frame_residual_m;
  if (t.size() != y.size()) {
    throw std::invalid_argument(
        fmt::format("detect_range_jumps: t has {} frames, residuals {}", t.size(), y.size()));
  }
  RangeJumpResult out;
  out.is_jump.assign(y.size(), 0);
  out.offset_m.assign(y.size(), kNaN);
  std::vector<std::size_t> data;
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (std::isfinite(t[i]) && std::isfinite(y[i])) data.push_back(i);
  }
  double previous_t = -std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i])) continue;
    if (t[i] < previous_t) {
      throw std::invalid_argument(fmt::format(
          "detect_range_jumps: t[{}] = {:.17g}: the finite t must be non-decreasing", i, t[i]));
    }
    previous_t = t[i];
  }
  const std::size_t min_frames = std::max(kMinFramesWithData, 2 * options.min_jump_frames);
  if (data.size() < min_frames) {
    out.status = "failed";
    out.message =
        fmt::format("{} frames with data: at least {} are needed", data.size(), min_frames);
    return out;
  }
  std::vector<double> baseline = running_median(y, data, options.baseline.window);
  std::vector<char> excluded(y.size(), 0);
  std::vector<double> d(data.size());
  Classification c;
  bool settled = false;
  for (int round = 0; round < options.max_rounds; ++round) {
    out.rounds = round + 1;
    if (round > 0) baseline = savitzky_golay_baseline(t, y, excluded, options.baseline);
    for (std::size_t k = 0; k < data.size(); ++k) d[k] = y[data[k]] - baseline[data[k]];
    c = classify(d, options);
    // Frames that may be jumps leave the next baseline: a missed jump frame inside the fit
    // would lift the baseline under its neighbours (by h0 x 2.9 m = 0.13 m each) and hide them.
    std::vector<char> next(y.size(), 0);
    for (std::size_t k = 0; k < data.size(); ++k) {
      next[data[k]] =
          c.found ? c.mixture.posterior[k] > options.baseline_exclusion_posterior : char{0};
    }
    // Round 0's running median is only the seed: at least one Savitzky-Golay round follows.
    if (round > 0 && next == excluded) {
      settled = true;
      break;
    }
    excluded = std::move(next);
  }
  for (std::size_t k = 0; k < data.size(); ++k) out.offset_m[data[k]] = d[k];
  const std::string rounds_note =
      settled ? fmt::format("{} rounds", out.rounds)
              : fmt::format("baseline exclusions still changing after {} rounds (max_rounds)",
                            out.rounds);
  out.status = "ok";
  if (!c.found) {
    out.noise_sd_m = mean_sd(d).sd;
    out.message = c.message + "; " + rounds_note;
    return out;
  }
  std::vector<double> jump_offsets;
  for (std::size_t k = 0; k < data.size(); ++k) {
    if (c.is_jump[k]) {
      out.is_jump[data[k]] = 1;
      out.frames.push_back(data[k]);
      jump_offsets.push_back(d[k]);
    }
  }
  const Mixture& m = c.mixture;
  out.count = out.frames.size();
  out.fraction = static_cast<double>(out.count) / static_cast<double>(data.size());
  // The mixture means, not the hard-classified means: a threshold truncates both components
  // and would bias the size away from the baseline (by 0.3 m at 0.8 m jitter).
  out.size_m = m.mu1 - m.mu0;
  out.size_sigma_m = size_standard_error(d, m);
  out.jump_sd_m = mean_sd(jump_offsets).sd;
  out.noise_sd_m = m.s;
  out.bic_improvement = c.bic_improvement;
  out.message = fmt::format(
      "{} jump frames ({:.2f} %), size {:.3f} +- {:.3f} m, noise SD {:.3f} m, BIC improvement "
      "{:.1f}; {}",
      out.count, 100.0 * out.fraction, out.size_m, out.size_sigma_m, m.s, c.bic_improvement,
      rounds_note);
  return out;
}

}  // namespace xcal::registration
