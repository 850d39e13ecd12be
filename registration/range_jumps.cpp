// Range-jump detection: a first classification on a low-quantile baseline (a tied-variance
// two-Gaussian mixture by EM, with the tests that let it collapse to "no jumps"), then EM of a
// smooth baseline plus jump size times a two-state hidden Markov chain.
#include "registration/range_jumps.hpp"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <utility>

#include "registration/robust_stats.hpp"
#include "registration/statistics.hpp"

namespace xcal::registration {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kLog2Pi = 1.8378770664093453;
constexpr std::size_t kMinFramesWithData = 10;

// Evaluate the running quantile at every kQuantileStride-th frame with data and interpolate
// linearly between: the window spans hundreds of frames, so the quantile moves little from one
// frame to the next, and the first baseline needs to be right to a fraction of the jump only.
constexpr std::size_t kQuantileStride = 8;
// Bound of the fitted P(baseline -> jump): at most every other frame starts a run (at least
// one run a scan); beyond, the jump state would be the usual one.
constexpr double kMaxRunStartProbability = 0.5;

// Running q-quantile over `window` samples with data (by position among them), the window
// clamped to the first / last `window` at the ends. Robust first baseline: a jump run filling
// less than 1 - q of the window leaves it on the baseline frames.
std::vector<double> running_quantile(const std::vector<double>& y,
                                     const std::vector<std::size_t>& data, int window, double q) {
  std::vector<double> out(y.size(), kNaN);
  const std::size_t m = data.size();
  const std::size_t w = std::min<std::size_t>(static_cast<std::size_t>(window), m);
  const std::size_t half = w / 2;
  const auto rank = static_cast<std::size_t>(q * static_cast<double>(w - 1));
  std::vector<double> scratch(w);
  std::vector<std::size_t> at;
  std::vector<double> value;
  for (std::size_t k = 0; k < m; k += kQuantileStride) {
    at.push_back(k);
    if (k + kQuantileStride >= m && k != m - 1) at.push_back(m - 1);
  }
  for (std::size_t k : at) {
    const std::size_t start = std::min(k >= half ? k - half : std::size_t{0}, m - w);
    for (std::size_t j = 0; j < w; ++j) scratch[j] = y[data[start + j]];
    std::nth_element(scratch.begin(), scratch.begin() + static_cast<std::ptrdiff_t>(rank),
                     scratch.end());
    value.push_back(scratch[rank]);
  }
  for (std::size_t i = 0; i + 1 < at.size(); ++i) {
    for (std::size_t k = at[i]; k <= at[i + 1]; ++k) {
      const double f = static_cast<double>(k - at[i]) /
                       static_cast<double>(std::max<std::size_t>(1, at[i + 1] - at[i]));
      out[data[k]] = value[i] + f * (value[i + 1] - value[i]);
    }
  }
  if (at.size() == 1) out[data[0]] = value[0];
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

// The jump sizes EM starts from: with `warm` its size alone; else expected_jump_m and the mean
// offset from the median m0 of the offsets beyond seed_threshold_sigma robust SDs (when at
// least min_jump_frames), on the expected side and, two-sided, on the other too.
std::vector<double> seed_jumps(const std::vector<double>& d, double m0, double s_robust,
                               const RangeJumpOptions& options, const Mixture* warm) {
  if (warm != nullptr) return {warm->mu1 - warm->mu0};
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
  return seeds;
}

// The mixture EM starts from for one seed: the baseline at m0, the jump state at m0 + jump, the
// robust SD, and as prior weight the share of offsets past the midpoint (at least
// min_jump_frames); with `warm` its mixture.
Mixture seed_mixture(const std::vector<double>& d, double m0, double s_robust, double jump,
                     const RangeJumpOptions& options, const Mixture* warm) {
  Mixture seed;
  if (warm != nullptr) {
    seed.mu0 = warm->mu0;
    seed.mu1 = warm->mu1;
    seed.s = warm->s;
    seed.pi = warm->pi;
    return seed;
  }
  const double n = static_cast<double>(d.size());
  seed.mu0 = m0;
  seed.mu1 = m0 + jump;
  seed.s = s_robust;
  std::size_t beyond = 0;
  for (double v : d) beyond += (jump > 0 ? v - m0 > 0.5 * jump : v - m0 < 0.5 * jump);
  seed.pi = std::clamp(
      std::max(static_cast<double>(beyond), static_cast<double>(options.min_jump_frames)) / n,
      1.0 / n, 0.5);
  return seed;
}

// Why a fitted mixture is not accepted (empty when it is): collapsed, still moving, on the
// wrong side, too little separation, too few frames, too many mirrored, too little BIC gain.
std::string rejection_of(const std::vector<double>& d, const Mixture& fit, double improvement,
                         const RangeJumpOptions& options) {
  const double sign = options.expected_jump_m > 0.0 ? 1.0 : -1.0;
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
  if (fit.collapsed) return "the jump component lost its weight or sank into the baseline";
  if (!fit.converged) {
    return fmt::format("EM still moving after {} iterations", options.max_em_iterations);
  }
  if (!options.two_sided && separation * sign <= 0.0) {
    return fmt::format("the second component sits on the other side ({:.3f} m)", separation);
  }
  if (std::abs(separation) < options.min_separation_sigma * fit.s) {
    return fmt::format("separation {:.3f} m < {} x noise SD {:.3f} m", separation,
                       options.min_separation_sigma, fit.s);
  }
  if (n_jump < options.min_jump_frames) {
    return fmt::format("{} frames classified, fewer than {}", n_jump, options.min_jump_frames);
  }
  if (static_cast<double>(n_mirror) >
      (1.0 - options.min_excess_over_mirror) * static_cast<double>(n_jump)) {
    return fmt::format(
        "{} frames classified but {} as far on the other side: heavy-tailed noise, not jumps",
        n_jump, n_mirror);
  }
  if (!(improvement > options.min_bic_improvement)) {
    return fmt::format("BIC improvement {:.1f} <= {}", improvement, options.min_bic_improvement);
  }
  return "";
}

// Fits the mixture from each seed; keeps the accepted fit of highest likelihood. With `warm`
// (a round's previous fit, on offsets that moved little) EM starts from it alone.
Classification classify(const std::vector<double>& d, const RangeJumpOptions& options,
                        const Mixture* warm = nullptr) {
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
  const double bic_one = -2.0 * single_gaussian_log_likelihood(d) + 2.0 * std::log(n);
  double best_ll = -std::numeric_limits<double>::infinity();
  std::string best_reject;
  for (double jump : seed_jumps(d, m0, s_robust, options, warm)) {
    const Mixture fit = fit_mixture(d, seed_mixture(d, m0, s_robust, jump, options, warm), options);
    const double improvement = bic_one - (-2.0 * fit.log_likelihood + 4.0 * std::log(n));
    const std::string reject = rejection_of(d, fit, improvement, options);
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

// The two-state chain of the rounds: P(0 -> 1) = a (fitted), P(1 -> 0) = b (fixed); emissions
// N(mu0, s^2) and N(mu0 + size, s^2) on the offsets.
struct ChainFit {
  std::vector<double> posterior;  // P(jump | all offsets), per offset
  double a = 0.0;                 // re-estimated P(0 -> 1) (Baum-Welch)
  double log_likelihood = 0.0;
};

// Forward-backward with per-step normalisation (Rabiner 1989, eqs. 92-93: the scaled alpha and
// beta), in index order over the frames with data (a frame without data neither breaks nor
// joins a run). The emissions are scaled by their larger one, which cancels in the posteriors.
ChainFit forward_backward(const std::vector<double>& d, double mu0, double size, double s, double a,
                          double b) {
  const std::size_t n = d.size();
  ChainFit out;
  out.posterior.assign(n, 0.0);
  std::vector<double> e0(n), e1(n), alpha0(n), alpha1(n), scale(n);
  const double inv_s = 1.0 / s;
  double ll = -static_cast<double>(n) * (0.5 * kLog2Pi + std::log(s));
  for (std::size_t k = 0; k < n; ++k) {
    const double z0 = (d[k] - mu0) * inv_s;
    const double z1 = (d[k] - mu0 - size) * inv_s;
    const double l0 = -0.5 * z0 * z0, l1 = -0.5 * z1 * z1;
    const double top = std::max(l0, l1);
    e0[k] = std::exp(l0 - top);
    e1[k] = std::exp(l1 - top);
    ll += top;
  }
  const double pi1 = a / (a + b);  // stationary start
  for (std::size_t k = 0; k < n; ++k) {
    double f0, f1;
    if (k == 0) {
      f0 = (1.0 - pi1) * e0[k];
      f1 = pi1 * e1[k];
    } else {
      f0 = (alpha0[k - 1] * (1.0 - a) + alpha1[k - 1] * b) * e0[k];
      f1 = (alpha0[k - 1] * a + alpha1[k - 1] * (1.0 - b)) * e1[k];
    }
    scale[k] = f0 + f1;
    alpha0[k] = f0 / scale[k];
    alpha1[k] = f1 / scale[k];
    ll += std::log(scale[k]);
  }
  out.log_likelihood = ll;
  double beta0 = 1.0, beta1 = 1.0;
  double sum_xi01 = 0.0, sum_from0 = 0.0;
  out.posterior[n - 1] = alpha1[n - 1];
  for (std::size_t k = n - 1; k-- > 0;) {
    const double next0 = e0[k + 1] * beta0 / scale[k + 1];
    const double next1 = e1[k + 1] * beta1 / scale[k + 1];
    sum_xi01 += alpha0[k] * a * next1;
    const double b0 = (1.0 - a) * next0 + a * next1;
    const double b1 = b * next0 + (1.0 - b) * next1;
    beta0 = b0;
    beta1 = b1;
    const double g1 = alpha1[k] * beta1;
    const double g0 = alpha0[k] * beta0;
    out.posterior[k] = g1 / (g0 + g1);
    sum_from0 += 1.0 - out.posterior[k];
  }
  out.a = sum_from0 > 0.0 ? sum_xi01 / sum_from0 : a;
  return out;
}

// Runs of consecutive flagged offsets, [begin, end) index pairs; a run ends where a baseline
// segment begins (segment_start[k] != 0): across a long gap the frames are not neighbours.
std::vector<std::pair<std::size_t, std::size_t>> runs_of(const std::vector<char>& flag,
                                                         const std::vector<char>& segment_start) {
  std::vector<std::pair<std::size_t, std::size_t>> runs;
  for (std::size_t k = 0; k < flag.size();) {
    if (!flag[k]) {
      ++k;
      continue;
    }
    std::size_t end = k + 1;
    while (end < flag.size() && flag[end] && !segment_start[end]) ++end;
    runs.emplace_back(k, end);
    k = end;
  }
  return runs;
}
// The Savitzky-Golay baseline of the rounds on the samples with data, as
// savitzky_golay_baseline computes it: the local polynomial on the actual t of the `window`
// non-excluded samples nearest by position, clamped at segment ends; segments split at gaps
// (here only those longer than a window); a short segment fitted with one polynomial of order
// < its size. Without savitzky_golay_
// baseline's per-call checks and allocations (it runs twice a round), and with the Gram matrix
// from power sums in fixed-capacity storage.
class BaselineSmoother {
 public:
  BaselineSmoother(const std::vector<double>& t, const SavitzkyGolayOptions& options)
      : t_(t), options_(options) {
    std::vector<double> steps;
    for (std::size_t k = 1; k < t.size(); ++k) {
      if (t[k] > t[k - 1]) steps.push_back(t[k] - t[k - 1]);
    }
    const double median_step =
        steps.empty() ? std::numeric_limits<double>::infinity() : median_in_place(steps);
    // Gaps shorter than a window are bridged (unlike savitzky_golay_baseline): a run that
    // begins or ends at a dropout shows its step only against the frames across it.
    const double split_step =
        std::max(options.max_gap_factor, static_cast<double>(options.window)) * median_step;
    std::size_t begin = 0;
    for (std::size_t k = 1; k < t.size(); ++k) {
      if (t[k] - t[k - 1] > split_step) {
        segments_.emplace_back(begin, k);
        begin = k;
      }
    }
    segments_.emplace_back(begin, t.size());
  }

  // [begin, end) of the segments the series is fitted in.
  const std::vector<std::pair<std::size_t, std::size_t>>& segments() const { return segments_; }

  // The smoothed value of v at every sample, fitted through the samples with !exclude[k]; NaN
  // in a segment without fitted samples.
  std::vector<double> smooth(const std::vector<double>& v, const std::vector<char>& exclude) {
    const auto window = static_cast<std::size_t>(options_.window);
    std::vector<double> out(v.size(), kNaN);
    std::vector<double> x(window);
    for (const auto& [begin, end] : segments_) {
      fit_.clear();
      for (std::size_t k = begin; k < end; ++k) {
        if (!exclude[k]) fit_.push_back(k);
      }
      const std::size_t m = fit_.size();
      if (m == 0) continue;
      const std::size_t w = std::min(window, m);
      const int order = static_cast<int>(std::min<std::size_t>(options_.order, w - 1));
      const std::size_t half = w / 2;
      // Fixed capacity (no allocation per sample) for the orders a baseline uses.
      using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 8, 8>;
      using SmallVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 8, 1>;
      Small gram(order + 1, order + 1);
      SmallVector moment(order + 1);
      std::vector<double> power_sum(2 * static_cast<std::size_t>(order) + 1);
      std::size_t before = 0;
      for (std::size_t k = begin; k < end; ++k) {
        while (before < m && fit_[before] < k) ++before;
        const std::size_t start = std::min(before >= half ? before - half : std::size_t{0}, m - w);
        // Abscissae about t_k scaled to [-1, 1]: a well-conditioned Gram matrix.
        double span = 0.0;
        for (std::size_t j = 0; j < w; ++j) {
          x[j] = t_[fit_[start + j]] - t_[k];
          span = std::max(span, std::abs(x[j]));
        }
        const double inv_span = span > 0.0 ? 1.0 / span : 1.0;
        // Normal equations G c = V^T v; the monomial Gram matrix is Hankel, G_rq = sum u^(r+q).
        std::fill(power_sum.begin(), power_sum.end(), 0.0);
        moment.setZero();
        for (std::size_t j = 0; j < w; ++j) {
          const double u = x[j] * inv_span;
          const double value = v[fit_[start + j]];
          double pw = 1.0;
          for (std::size_t q = 0; q < power_sum.size(); ++q) {
            power_sum[q] += pw;
            if (q <= static_cast<std::size_t>(order)) moment[static_cast<int>(q)] += pw * value;
            pw *= u;
          }
        }
        for (int r = 0; r <= order; ++r) {
          for (int q = 0; q <= order; ++q) gram(r, q) = power_sum[static_cast<std::size_t>(r + q)];
        }
        // The fitted value at t_k is the constant coefficient.
        out[k] = gram.ldlt().solve(moment)[0];
      }
    }
    return out;
  }

 private:
  const std::vector<double>& t_;
  SavitzkyGolayOptions options_;
  std::vector<std::pair<std::size_t, std::size_t>> segments_;
  std::vector<std::size_t> fit_;
};

void throw_if_invalid(const RangeJumpOptions& options) {
  const std::vector<std::string> problems = options.validate();
  if (problems.empty()) return;
  std::string all = "RangeJumpOptions:";
  for (const std::string& p : problems) all += " " + p + ";";
  throw std::invalid_argument(all);
}

// The frames with data (finite t and residual), in order; throws when the sizes differ or the
// finite t decrease somewhere.
std::vector<std::size_t> frames_with_data(const std::vector<double>& t,
                                          const std::vector<double>& y) {
  if (t.size() != y.size()) {
    throw std::invalid_argument(
        fmt::format("detect_range_jumps: t has {} frames, residuals {}", t.size(), y.size()));
  }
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
  return data;
}

// y - baseline on the frames with data.
std::vector<double> offsets_from(const std::vector<double>& y, const std::vector<std::size_t>& data,
                                 const std::vector<double>& baseline) {
  std::vector<double> d(data.size());
  for (std::size_t k = 0; k < data.size(); ++k) d[k] = y[data[k]] - baseline[data[k]];
  return d;
}

struct FirstClassification {
  std::vector<double> d;  // offsets of the frames with data
  Classification c;
  int rounds = 0;
};

// Step 1: the mixture on the low-quantile baseline's offsets; failing that, on SG(y)'s (the
// jumps are then short, and the quantile baseline's lag behind the terrain hid them).
FirstClassification first_classification(const std::vector<double>& t, const std::vector<double>& y,
                                         const std::vector<std::size_t>& data,
                                         const RangeJumpOptions& options) {
  FirstClassification f;
  f.d =
      offsets_from(y, data, running_quantile(y, data, options.init_window, options.init_quantile));
  f.c = classify(f.d, options);
  f.rounds = 1;
  if (!f.c.found) {
    f.d = offsets_from(y, data, savitzky_golay_baseline(t, y, {}, options.baseline));
    f.c = classify(f.d, options);
    f.rounds = 2;
  }
  return f;
}

// The frames' states of one round: the chain's posteriors and the per-run check's verdicts.
struct FrameStates {
  std::vector<double> posterior;  // P(jump | all level offsets), per frame with data
  std::vector<char> state;        // jump frames after the per-run check
  std::vector<char> rejected;     // frames of the runs the per-run check dropped
  std::size_t runs = 0, rejected_runs = 0;
  std::vector<double> run_count, run_mean;  // kept runs: edge frames and their mean gap offset
};

// Step 2's state, over the frames with data (index k by position among them). Two baselines:
// "level" through y - size on the confident jump frames (it follows the terrain under a run of
// any length: the states' offsets d come from it), and "gap" through the frames that are not
// jumps only (under a run, the local polynomial through the frames beside it: the mixture's size
// and acceptance come from its offsets next to fitted frames, which no run can have lifted; the
// level baseline would return the size it was given).
struct Rounds {
  Rounds(const std::vector<double>& t, const std::vector<double>& y,
         const std::vector<std::size_t>& data, FirstClassification first,
         const RangeJumpOptions& options)
      : n(data.size()),
        td(at_frames(t, data)),
        yd(at_frames(y, data)),
        smoother(td, options.baseline),
        segment_start(n, 0),
        d(std::move(first.d)),
        d_gap(d),
        distance(n, 0),
        c(std::move(first.c)),
        b(options.run_end_probability),
        rounds(first.rounds) {
    for (const auto& segment : smoother.segments()) segment_start[segment.first] = 1;
    // Start: the chain's stationary jump share equal to the mixture's weight, a / (a + b) = pi.
    a = std::clamp(c.mixture.pi * b / (1.0 - c.mixture.pi), 1.0 / static_cast<double>(n),
                   kMaxRunStartProbability);
  }
  Rounds(const Rounds&) = delete;  // the smoother refers to td
  Rounds& operator=(const Rounds&) = delete;

  static std::vector<double> at_frames(const std::vector<double>& v,
                                       const std::vector<std::size_t>& data) {
    std::vector<double> out(data.size());
    for (std::size_t k = 0; k < data.size(); ++k) out[k] = v[data[k]];
    return out;
  }

  std::size_t n;
  std::vector<double> td, yd;
  BaselineSmoother smoother;
  std::vector<char> segment_start;
  std::vector<double> d;      // level offsets
  std::vector<double> d_gap;  // gap offsets
  // distance[k]: frames (by position, within k's segment) to the nearest frame fitted by the gap
  // baseline; n when its segment has none. 0 before the first gap baseline: the first offsets
  // (low-quantile baseline) extrapolate nowhere.
  std::vector<std::size_t> distance;
  Classification c;
  double b;      // P(jump -> baseline), fixed
  double a = 0;  // P(baseline -> jump), by Baum-Welch
  FrameStates frames;
  std::vector<double> near;  // gap offsets within edge_frames of a fitted frame
  int rounds;
  bool settled = false;
};

// The per-run check: a run's mean gap offset over the frames within edge_frames of its ends and
// of a fitted frame must be the jump state's mean. Inside a long run the level offsets are about
// y - size by construction and would pass any run. A run with no such frame (at the start or end
// of a segment) shows no step to check and is kept.
void check_runs(const Rounds& r, const RangeJumpOptions& options, FrameStates* f) {
  const Mixture& m = r.c.mixture;
  for (const auto& [first, last] : runs_of(f->state, r.segment_start)) {
    const std::size_t edge = std::min(options.edge_frames, last - first);
    double sum = 0.0, count = 0.0;
    for (std::size_t k = first; k < last; ++k) {
      if ((k < first + edge || k + edge >= last) && r.distance[k] <= options.edge_frames) {
        sum += r.d_gap[k];
        count += 1.0;
      }
    }
    if (count == 0.0) {
      ++f->runs;
      continue;
    }
    const double mean = sum / count;
    const double tolerance =
        options.run_size_tolerance_sigma *
        std::sqrt(m.s * m.s / count + options.run_size_spread_m * options.run_size_spread_m);
    if (std::abs(mean - m.mu1) > std::min(tolerance, std::abs(mean - m.mu0))) {
      for (std::size_t k = first; k < last; ++k) {
        f->state[k] = 0;
        f->rejected[k] = 1;
      }
      ++f->rejected_runs;
    } else {
      ++f->runs;
      f->run_count.push_back(count);
      f->run_mean.push_back(mean);
    }
  }
}

// The chain's E step on the level offsets with the current mixture's states (r->a re-estimated),
// then the per-run check.
FrameStates classify_frames(Rounds* r, const RangeJumpOptions& options) {
  const Mixture& m = r->c.mixture;
  const ChainFit chain = forward_backward(r->d, m.mu0, m.mu1 - m.mu0, m.s, r->a, r->b);
  FrameStates f;
  f.posterior = chain.posterior;
  r->a = std::clamp(chain.a, 1.0 / static_cast<double>(r->n), kMaxRunStartProbability);
  f.state.assign(r->n, 0);
  for (std::size_t k = 0; k < r->n; ++k) f.state[k] = f.posterior[k] > options.posterior_threshold;
  f.rejected.assign(r->n, 0);
  check_runs(*r, options, &f);
  return f;
}

// The frames each baseline leaves out, and the level baseline's input.
struct Exclusions {
  std::vector<char> gap, level;
  std::vector<double> level_input;  // y less the size on the confident jump frames
};

Exclusions baseline_exclusions(const Rounds& r, const RangeJumpOptions& options) {
  const Mixture& m = r.c.mixture;
  const std::vector<double>& p = r.frames.posterior;
  const std::vector<char>& rejected = r.frames.rejected;
  const double lo = options.baseline_exclusion_posterior;
  Exclusions e;
  e.gap.assign(r.n, 0);
  e.level.assign(r.n, 0);
  e.level_input.assign(r.n, 0.0);
  for (std::size_t k = 0; k < r.n; ++k) {
    const bool outlying = std::abs(r.d[k] - m.mu0) > options.baseline_outlier_sigma * m.s &&
                          std::abs(r.d[k] - m.mu1) > options.baseline_outlier_sigma * m.s;
    // A missed jump frame inside a fit lifts the baseline under its neighbours (h0 x 2.9 m =
    // 0.13 m): the gap baseline leaves out every frame that may be a jump, the level
    // baseline the ambiguous ones.
    e.gap[k] = p[k] > lo || outlying || rejected[k];
    e.level[k] = (p[k] > lo && p[k] < 1.0 - lo) || outlying || rejected[k];
    e.level_input[k] = r.yd[k] - (p[k] >= 1.0 - lo && !rejected[k] ? m.mu1 - m.mu0 : 0.0);
  }
  return e;
}

// Both baselines refitted, the offsets from them; a segment left without fitted frames keeps
// its previous offsets.
void refit_offsets(const Exclusions& e, Rounds* r) {
  const std::vector<double> gap = r->smoother.smooth(r->yd, e.gap);
  const std::vector<double> level = r->smoother.smooth(e.level_input, e.level);
  for (std::size_t k = 0; k < r->n; ++k) {
    if (std::isfinite(gap[k])) r->d_gap[k] = r->yd[k] - gap[k];
    if (std::isfinite(level[k])) r->d[k] = r->yd[k] - level[k];
  }
}

// Frames (by position, within each segment) to the nearest frame the gap baseline fitted; n
// where the segment has none.
std::vector<std::size_t> distance_to_fitted(
    const std::vector<std::pair<std::size_t, std::size_t>>& segments,
    const std::vector<char>& exclude_gap) {
  const std::size_t n = exclude_gap.size();
  std::vector<std::size_t> distance(n, n);
  for (const auto& [begin, end] : segments) {
    for (std::size_t k = begin, last = n; k < end; ++k) {
      if (!exclude_gap[k]) last = k;
      if (last < n) distance[k] = k - last;
    }
    for (std::size_t k = end, next = n; k-- > begin;) {
      if (!exclude_gap[k]) next = k;
      if (next < n) distance[k] = std::min(distance[k], next - k);
    }
  }
  return distance;
}

// The gap offsets the mixture is refitted on: within edge_frames of a fitted frame (farther
// ones are extrapolations across a long run), neither rejected runs nor outlying frames (they
// are neither state).
std::vector<double> offsets_near_fitted(const Rounds& r, const std::vector<char>& exclude_gap,
                                        const RangeJumpOptions& options) {
  std::vector<double> near;
  const double lo = options.baseline_exclusion_posterior;
  for (std::size_t k = 0; k < r.n; ++k) {
    const bool neither = r.frames.rejected[k] || (exclude_gap[k] && r.frames.posterior[k] <= lo);
    if (r.distance[k] <= options.edge_frames && !neither) near.push_back(r.d_gap[k]);
  }
  return near;
}

// Step 2: rounds of frame classification and baseline refits until the baseline exclusions no
// longer change, max_rounds pass, or the refitted mixture is no longer accepted.
void run_rounds(const RangeJumpOptions& options, Rounds* r) {
  std::vector<char> previous_gap, previous_level;
  for (int round = 0; round < options.max_rounds; ++round) {
    r->frames = classify_frames(r, options);
    const Exclusions e = baseline_exclusions(*r, options);
    if (e.gap == previous_gap && e.level == previous_level) {
      r->settled = true;
      break;
    }
    previous_gap = e.gap;
    previous_level = e.level;
    ++r->rounds;
    refit_offsets(e, r);
    r->distance = distance_to_fitted(r->smoother.segments(), e.gap);
    r->near = offsets_near_fitted(*r, e.gap, options);
    Classification next = classify(r->near, options, &r->c.mixture);
    r->c = std::move(next);
    if (!r->c.found) break;
  }
  if (r->c.found) r->frames = classify_frames(r, options);
}

// The size's variance from the scatter of the kept runs' edge means (a cluster sandwich, runs as
// clusters): the frames of one run edge share the gap baseline's error where it extrapolates
// into the run, so it bounds the size's error from below when a few long runs carry it. 0 with
// fewer than two runs.
double run_cluster_variance(const FrameStates& f, double mu1) {
  if (f.run_count.size() < 2) return 0.0;
  double total = 0.0, ss = 0.0;
  for (double w : f.run_count) total += w;
  for (std::size_t r = 0; r < f.run_count.size(); ++r) {
    const double e = f.run_count[r] * (f.run_mean[r] - mu1);
    ss += e * e;
  }
  const double clusters = static_cast<double>(f.run_count.size());
  return ss / (total * total) * clusters / (clusters - 1.0);
}

// Step 3: the result from the rounds' final states.
void package_rounds(const Rounds& r, const std::vector<std::size_t>& data,
                    const RangeJumpOptions& options, RangeJumpResult* out) {
  const std::size_t n = r.n;
  for (std::size_t k = 0; k < n; ++k) out->offset_m[data[k]] = r.d[k];
  out->rounds = r.rounds;
  const std::string rounds_note =
      r.settled ? fmt::format("{} rounds", r.rounds)
                : fmt::format("baseline exclusions still changing after {} rounds (max_rounds)",
                              r.rounds);
  out->status = "ok";
  std::size_t n_state = 0;
  for (char v : r.frames.state) n_state += v;
  if (!r.c.found || n_state < options.min_jump_frames) {
    out->noise_sd_m = mean_sd(r.d).sd;
    out->message = (r.c.found ? fmt::format("no jumps: {} frames after the per-run check, fewer "
                                            "than {}",
                                            n_state, options.min_jump_frames)
                              : r.c.message) +
                   "; " + rounds_note;
    return;
  }
  std::vector<double> jump_offsets;
  for (std::size_t k = 0; k < n; ++k) {
    if (r.frames.state[k]) {
      out->is_jump[data[k]] = 1;
      out->frames.push_back(data[k]);
      jump_offsets.push_back(r.d[k]);
    }
  }
  const Mixture& m = r.c.mixture;
  out->count = out->frames.size();
  out->fraction = static_cast<double>(out->count) / static_cast<double>(n);
  // The mixture means, not the hard-classified means: a threshold truncates both components
  // and would bias the size away from the baseline (by 0.3 m at 0.8 m jitter).
  out->size_m = m.mu1 - m.mu0;
  const double mixture_se = size_standard_error(r.near, m);
  out->size_sigma_m =
      std::sqrt(std::max(mixture_se * mixture_se, run_cluster_variance(r.frames, m.mu1)));
  out->jump_sd_m = mean_sd(jump_offsets).sd;
  out->noise_sd_m = m.s;
  out->bic_improvement = r.c.bic_improvement;
  out->run_start_probability = r.a;
  out->runs = r.frames.runs;
  out->rejected_runs = r.frames.rejected_runs;
  out->message = fmt::format(
      "{} jump frames ({:.2f} %) in {} runs ({} rejected by the size check), size {:.3f} +- "
      "{:.3f} m, noise SD {:.3f} m, BIC improvement {:.1f}; {}",
      out->count, 100.0 * out->fraction, out->runs, out->rejected_runs, out->size_m,
      out->size_sigma_m, m.s, r.c.bic_improvement, rounds_note);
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

  if (init_window < 3 || init_window % 2 == 0) {
    problems.push_back(fmt::format("init_window = {}: must be odd and >= 3", init_window));
  }
  if (!(init_quantile > 0.0 && init_quantile <= 0.5)) {
    problems.push_back(fmt::format("init_quantile = {}: must be in (0, 0.5]", init_quantile));
  }
  if (!(baseline_outlier_sigma > 0.0)) {
    problems.push_back(
        fmt::format("baseline_outlier_sigma = {}: must be > 0", baseline_outlier_sigma));
  }
  if (!(run_end_probability > 0.0 && run_end_probability < 1.0)) {
    problems.push_back(
        fmt::format("run_end_probability = {}: must be in (0, 1)", run_end_probability));
  }
  if (!(run_size_tolerance_sigma > 0.0)) {
    problems.push_back(
        fmt::format("run_size_tolerance_sigma = {}: must be > 0", run_size_tolerance_sigma));
  }
  if (!(run_size_spread_m >= 0.0)) {
    problems.push_back(fmt::format("run_size_spread_m = {}: must be >= 0", run_size_spread_m));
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
  throw_if_invalid(options);
  const std::vector<double>& y = frame_residual_m;
  const std::vector<std::size_t> data = frames_with_data(t, y);
  RangeJumpResult out;
  out.is_jump.assign(y.size(), 0);
  out.offset_m.assign(y.size(), kNaN);
  const std::size_t min_frames = std::max(kMinFramesWithData, 2 * options.min_jump_frames);
  if (data.size() < min_frames) {
    out.status = "failed";
    out.message =
        fmt::format("{} frames with data: at least {} are needed", data.size(), min_frames);
    return out;
  }
  FirstClassification first = first_classification(t, y, data, options);  // 1.
  if (!first.c.found) {
    for (std::size_t k = 0; k < data.size(); ++k) out.offset_m[data[k]] = first.d[k];
    out.rounds = first.rounds;
    out.status = "ok";
    out.noise_sd_m = mean_sd(first.d).sd;
    out.message = first.c.message + "; first classification";
    return out;
  }
  Rounds rounds(t, y, data, std::move(first), options);
  run_rounds(options, &rounds);                 // 2.
  package_rounds(rounds, data, options, &out);  // 3.
  return out;
}

}  // namespace xcal::registration
