// Robust grouped GLS (see calibration.hpp). The frame-common jitter makes the pixels of a frame
// correlated; treating them as independent would make the sigmas too small and let the jitter
// leak into the boresight (docs/conventions.md, advice). Per group the covariance is
// C_g = D_g + s^2 1 1^T, whose inverse is D^-1 - gamma (D^-1 1)(D^-1 1)^T with
// gamma = s^2 / (1 + s^2 1^T D^-1 1) (Sherman-Morrison).
// GCC 12 reports a false maybe-uninitialized inside Eigen's self-adjoint products; the region
// covers Eigen's headers only.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include "registration/calibration.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>
#pragma GCC diagnostic pop

#include "registration/robust_stats.hpp"

namespace xcal::registration {
namespace {

// Maps arbitrary non-negative ids to 0..k-1 in ascending id order (deterministic).
std::vector<int> dense_ids(const std::vector<int>& ids, std::size_t n, std::vector<int>* distinct) {
  std::vector<int> out(n, 0);
  distinct->clear();
  if (ids.empty()) {
    distinct->push_back(0);
    return out;
  }
  std::map<int, int> index;
  for (int id : ids) index.emplace(id, 0);
  int k = 0;
  for (auto& [id, i] : index) {
    i = k++;
    distinct->push_back(id);
  }
  for (std::size_t i = 0; i < n; ++i) out[i] = index.at(ids[i]);
  return out;
}

// The near-side outlier component (GroupedLsqOptions::near_side_outliers): e = n - X with
// n ~ N(0, s^2) and X ~ Exp(mean lambda), so v = -e is exponentially modified Gaussian,
//   g(v) = (1/lambda) exp(s^2 / (2 lambda^2) - v / lambda) Phi(v / s - s / lambda),
// and the clean component is N(0, s^2). One fraction f and one lambda for every noise class
// (the displacement is a property of the returns, not of the class's noise level).
struct NearSideMixture {
  double f = 0.01;
  double lambda_m = std::numeric_limits<double>::quiet_NaN();  // set from the first SDs

  // exp(a^2 / 2) Phi(a), without overflow or underflow in the tails: the one transcendental of
  // both the posterior and the E-step (phi(a) / Phi(a) = 1 / (sqrt(2 pi) h(a))). Infinity above
  // a = 37, where exp overflows.
  static double h(double a) {
    if (a > 37.0) return std::numeric_limits<double>::infinity();
    if (a > -25.0) return std::exp(0.5 * a * a) * 0.5 * std::erfc(-a / std::sqrt(2.0));
    // Mills ratio: Phi(a) ~ phi(a) / -a (1 - 1/a^2 + 3/a^4)
    const double ia2 = 1.0 / (a * a);
    return (1.0 - ia2 + 3.0 * ia2 * ia2) / (-a * std::sqrt(2.0 * M_PI));
  }
  // P(outlier | e) for a residual e of a class with clean SD s, given h(a) at a = -e / s -
  // s / lambda. With v = -e the exponents of g and of the Gaussian combine into a^2 / 2, so
  // the odds are g / phi = (f / (1 - f)) (s sqrt(2 pi) / lambda) h(a).
  double posterior_from_h(double h_a, double s) const {
    if (!(f > 0.0)) return 0.0;
    if (std::isinf(h_a)) return 1.0;  // the odds are astronomically for the outlier
    const double odds = f / (1.0 - f) * (s * std::sqrt(2.0 * M_PI) / lambda_m) * h_a;
    return odds / (1.0 + odds);
  }
  // P(outlier | e) (one exp and one erfc per observation: this runs on every observation of
  // every pass).
  double outlier_posterior(double e, double s) const {
    return posterior_from_h(h(-e / s - s / lambda_m), s);
  }
};

// EM for (f, lambda) on the residuals u, run to convergence on per-class histograms of u / s
// (0.05 s bins over [-12 s, 8 s), each bin represented by the mean of its members, the ends
// catching the rest): a step costs classes x 400 evaluations instead of one per observation, so
// the mixture is converged in every reweighting pass (one EM step per pass left the passes
// chasing a drifting mixture and never converging). M-step for lambda: the posterior mean of X
// given an outlier, X | v ~ N(v - s^2 / lambda, s^2) truncated to X >= 0.
void near_side_em(const std::vector<double>& u, const std::vector<int>& class_of,
                  const std::vector<double>& sigma_c, NearSideMixture* mix) {
  constexpr double kLo = -12.0, kWidth = 0.05;
  constexpr int kBins = 400;  // up to kLo + kBins kWidth = 8
  const std::size_t num_classes = sigma_c.size();
  std::vector<double> count(num_classes * kBins, 0.0), sum_z(num_classes * kBins, 0.0);
  double s_sum = 0.0;
  for (std::size_t i = 0; i < u.size(); ++i) {
    const std::size_t c = static_cast<std::size_t>(class_of[i]);
    const double z = u[i] / sigma_c[c];
    const int b = std::clamp(static_cast<int>(std::floor((z - kLo) / kWidth)), 0, kBins - 1);
    count[c * kBins + static_cast<std::size_t>(b)] += 1.0;
    sum_z[c * kBins + static_cast<std::size_t>(b)] += z;
    s_sum += sigma_c[c];
  }
  const double n = static_cast<double>(std::max<std::size_t>(1, u.size()));
  if (!std::isfinite(mix->lambda_m)) mix->lambda_m = 3.0 * s_sum / n;
  // Bounds keep the component identifiable: a fraction of at most a half, and a displacement
  // of at least a tenth of the smallest class SD.
  double s_min = std::numeric_limits<double>::infinity();
  for (double s : sigma_c) s_min = std::min(s_min, s);
  for (int step = 0; step < 100; ++step) {
    double sum_p = 0.0, sum_px = 0.0;
    for (std::size_t c = 0; c < num_classes; ++c) {
      const double s = sigma_c[c];
      for (std::size_t b = 0; b < kBins; ++b) {
        const double k = count[c * kBins + b];
        if (k == 0.0) continue;
        const double e = s * sum_z[c * kBins + b] / k;
        const double mu = -e - s * s / mix->lambda_m;
        const double h_a = NearSideMixture::h(mu / s);  // a = mu / s, the posterior's argument
        const double p = mix->posterior_from_h(h_a, s);
        // E[X] = mu + s phi(a) / Phi(a) = mu + s / (sqrt(2 pi) h(a)).
        const double ratio = 1.0 / (std::sqrt(2.0 * M_PI) * h_a);
        sum_p += k * p;
        sum_px += k * p * std::max(0.0, mu + s * ratio);
      }
    }
    const double f = std::clamp(sum_p / n, 1e-6, 0.5);
    const double lambda = sum_p > 0.0 ? std::max(0.1 * s_min, sum_px / sum_p) : mix->lambda_m;
    const bool settled =
        std::abs(f - mix->f) <= 1e-5 * f && std::abs(lambda - mix->lambda_m) <= 1e-5 * lambda;
    mix->f = f;
    mix->lambda_m = lambda;
    if (settled) break;
  }
}

// EM for the fraction eps of outlying groups (GroupedLsqOptions::frame_outliers) on the groups'
// weighted mean residuals m_g, of noise variance v_g: m_g ~ N(0, sigma_g2 + v_g) for a clean
// group and N(0, kappa2 sigma_g2 + v_g) for an outlying one. Fills q (the posteriors; 0 for
// groups of one observation, whose mean is not told from its noise) and returns eps.
// Bounds and stopping rule of the frame-outlier EM: the fraction stays in [kMinFrameEps,
// kMaxFrameEps] (the clean component the majority, the outlying one never exactly gone), and
// it stops when eps moves by less than kFrameEpsTolerance of itself or after kFrameEmSteps.
constexpr double kMinFrameEps = 1e-6;
constexpr double kMaxFrameEps = 0.5;
constexpr double kFrameEpsTolerance = 1e-6;
constexpr int kFrameEmSteps = 100;
// First guess of eps, before any frame has been seen: a per cent of frames.
constexpr double kFrameEpsStart = 0.01;
// A group counts as outlying (num_outlier_groups) when its posterior exceeds this.
constexpr double kOutlyingPosterior = 0.5;

double frame_outlier_em(const std::vector<double>& mean, const std::vector<double>& var,
                        const std::vector<std::vector<std::size_t>>& members, double sigma_g2,
                        double kappa2, double eps, std::vector<double>* q) {
  const std::size_t num_groups = mean.size();
  // Log-density ratio outlying / clean per group, then the fraction to convergence.
  std::vector<double> log_ratio(num_groups, 0.0);
  std::size_t used = 0;
  for (std::size_t g = 0; g < num_groups; ++g) {
    if (members[g].size() < 2 || !(var[g] > 0.0)) continue;
    const double t_clean = sigma_g2 + var[g], t_out = kappa2 * sigma_g2 + var[g];
    const double m2 = mean[g] * mean[g];
    log_ratio[g] = 0.5 * (m2 / t_clean - m2 / t_out) - 0.5 * std::log(t_out / t_clean);
    ++used;
  }
  if (used == 0) return eps;
  for (int step = 0; step < kFrameEmSteps; ++step) {
    const double log_odds_prior = std::log(eps / (1.0 - eps));
    double sum = 0.0;
    for (std::size_t g = 0; g < num_groups; ++g) {
      if (members[g].size() < 2 || !(var[g] > 0.0)) {
        (*q)[g] = 0.0;
        continue;
      }
      const double z = log_odds_prior + log_ratio[g];
      (*q)[g] = z > 0.0 ? 1.0 / (1.0 + std::exp(-z)) : std::exp(z) / (1.0 + std::exp(z));
      sum += (*q)[g];
    }
    const double next = std::clamp(sum / static_cast<double>(used), kMinFrameEps, kMaxFrameEps);
    const bool settled = std::abs(next - eps) <= kFrameEpsTolerance * next;
    eps = next;
    if (settled) break;
  }
  return eps;
}

}  // namespace

const char* lsq_status_name(LsqStatus status) {
  switch (status) {
    case LsqStatus::kConverged:
      return "converged";
    case LsqStatus::kMaxIterations:
      return "max_iterations";
    case LsqStatus::kTooFewObservations:
      return "too_few_observations";
    case LsqStatus::kDegenerate:
      return "degenerate";
  }
  return "unknown";
}

std::vector<std::string> GroupedLsqOptions::validate() const {
  std::vector<std::string> errors;
  if (max_iterations < 1) {
    errors.push_back("max_iterations = " + std::to_string(max_iterations) + ": must be >= 1");
  }
  if (!(huber_k > 0.0)) errors.push_back("huber_k = " + std::to_string(huber_k) + ": must be > 0");
  if (!(tolerance > 0.0)) {
    errors.push_back("tolerance = " + std::to_string(tolerance) + ": must be > 0");
  }
  if (!(frame_outlier_scale > 1.0)) {
    errors.push_back("frame_outlier_scale = " + std::to_string(frame_outlier_scale) +
                     ": must be > 1");
  }
  if (!(weak_condition > 1.0)) {
    errors.push_back("weak_condition = " + std::to_string(weak_condition) + ": must be > 1");
  }
  return errors;
}

GroupedLsqResult solve_grouped_lsq(const GroupedLsqProblem& problem,
                                   const GroupedLsqOptions& options) {
  const auto errors = options.validate();
  if (!errors.empty()) {
    std::string all;
    for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
    throw std::invalid_argument("GroupedLsqOptions: " + all);
  }
  const std::size_t n = static_cast<std::size_t>(problem.r.size());
  const int p = static_cast<int>(problem.J.cols());
  if (static_cast<std::size_t>(problem.J.rows()) != n ||
      (!problem.group.empty() && problem.group.size() != n) ||
      (!problem.noise_class.empty() && problem.noise_class.size() != n)) {
    throw std::invalid_argument("solve_grouped_lsq: J, r, group and noise_class sizes differ");
  }

  GroupedLsqResult result;
  result.x = Eigen::VectorXd::Zero(p);
  result.covariance = Eigen::MatrixXd::Zero(p, p);
  result.weights = Eigen::VectorXd::Ones(static_cast<Eigen::Index>(n));
  result.postfit_m = problem.r;
  result.num_used = n;
  if (n < static_cast<std::size_t>(p) + 2) {
    result.status = LsqStatus::kTooFewObservations;
    result.message =
        "only " + std::to_string(n) + " observations for " + std::to_string(p) + " parameters";
    return result;
  }

  // Groups: each observation its own group when none are given.
  std::vector<int> group_of(n);
  if (problem.group.empty()) {
    for (std::size_t i = 0; i < n; ++i) group_of[i] = static_cast<int>(i);
    result.group_ids.clear();
  } else {
    group_of = dense_ids(problem.group, n, &result.group_ids);
  }
  const int num_groups =
      problem.group.empty() ? static_cast<int>(n) : static_cast<int>(result.group_ids.size());
  std::vector<std::vector<std::size_t>> members(static_cast<std::size_t>(num_groups));
  for (std::size_t i = 0; i < n; ++i) members[static_cast<std::size_t>(group_of[i])].push_back(i);
  std::vector<int> class_ids;
  const std::vector<int> class_of = dense_ids(problem.noise_class, n, &class_ids);
  const std::size_t num_classes = class_ids.size();

  const bool grouped = !problem.group.empty() && options.estimate_group_variance;
  // Start: class SDs from the raw residual spread, no group variance, unit weights.
  std::vector<double> sigma_c(num_classes, 1.0);
  {
    std::vector<std::vector<double>> by_class(num_classes);
    for (std::size_t i = 0; i < n; ++i)
      by_class[static_cast<std::size_t>(class_of[i])].push_back(problem.r[i]);
    for (std::size_t c = 0; c < num_classes; ++c) {
      sigma_c[c] = std::max(1e-9, mad_sd_in_place(by_class[c]));
    }
  }
  double sigma_g2 = 0.0;
  const bool frame_robust = grouped && options.frame_outliers;
  const double kappa2 = options.frame_outlier_scale * options.frame_outlier_scale;
  std::vector<double> frame_q(static_cast<std::size_t>(num_groups), 0.0);  // P(outlying group)
  double frame_eps = kFrameEpsStart;
  NearSideMixture mix;
  Eigen::VectorXd w = Eigen::VectorXd::Ones(static_cast<Eigen::Index>(n));
  Eigen::VectorXd x = Eigen::VectorXd::Zero(p);
  Eigen::MatrixXd info(p, p);
  std::vector<double> gamma(static_cast<std::size_t>(num_groups), 0.0);
  std::vector<double> offset(static_cast<std::size_t>(num_groups), 0.0);
  Eigen::VectorXd e(static_cast<Eigen::Index>(n));

  result.status = LsqStatus::kMaxIterations;
  for (int iter = 1; iter <= options.max_iterations; ++iter) {
    info.setZero();
    Eigen::VectorXd rhs = Eigen::VectorXd::Zero(p);
    for (int g = 0; g < num_groups; ++g) {
      double a = 0.0, s_r = 0.0;
      Eigen::VectorXd s_J = Eigen::VectorXd::Zero(p);
      for (std::size_t i : members[static_cast<std::size_t>(g)]) {
        if (w[i] <= 0.0) continue;
        const double s = sigma_c[static_cast<std::size_t>(class_of[i])];
        const double inv_d = w[i] / (s * s);
        const auto Ji = problem.J.row(static_cast<Eigen::Index>(i)).transpose();
        info.noalias() += inv_d * Ji * Ji.transpose();
        rhs.noalias() += inv_d * problem.r[i] * Ji;
        a += inv_d;
        s_J += inv_d * Ji;
        s_r += inv_d * problem.r[i];
      }
      // The group's covariance is the posterior mix of the clean and the outlying offset's
      // (the EM M step: the expected complete-data information), i.e. a mix of the two gammas.
      double gam = 0.0;
      if (grouped) {
        const double q = frame_q[static_cast<std::size_t>(g)];
        const double s2_out = kappa2 * sigma_g2;
        gam = (1.0 - q) * sigma_g2 / (1.0 + sigma_g2 * a) + q * s2_out / (1.0 + s2_out * a);
      }
      gamma[static_cast<std::size_t>(g)] = gam;
      if (gam > 0.0) {
        info.noalias() -= gam * s_J * s_J.transpose();
        rhs.noalias() -= gam * s_r * s_J;
      }
    }
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(info);
    const double lmax = eig.eigenvalues().maxCoeff();
    const double lmin = eig.eigenvalues().minCoeff();
    if (!(lmax > 0.0) || !(lmin > lmax / options.weak_condition)) {
      result.status = LsqStatus::kDegenerate;
      std::ostringstream msg;
      msg << "the data do not constrain every parameter (information eigenvalues " << lmin << " .. "
          << lmax << ")";
      int weakest = 0;
      eig.eigenvalues().minCoeff(&weakest);
      msg << "; weakest combination:";
      for (int k = 0; k < p; ++k) {
        msg << " "
            << (k < static_cast<int>(problem.parameter_names.size())
                    ? problem.parameter_names[static_cast<std::size_t>(k)]
                    : "p" + std::to_string(k))
            << "=" << eig.eigenvectors()(k, weakest);
      }
      result.message = msg.str();
      result.iterations = iter;
      return result;
    }
    const Eigen::MatrixXd cov = eig.eigenvectors() * eig.eigenvalues().cwiseInverse().asDiagonal() *
                                eig.eigenvectors().transpose();
    const Eigen::VectorXd x_new = cov * rhs;
    double max_step = 0.0;
    for (int k = 0; k < p; ++k) {
      max_step = std::max(max_step, std::abs(x_new[k] - x[k]) / std::sqrt(cov(k, k)));
    }
    x = x_new;
    result.covariance = cov;
    result.iterations = iter;

    // Residuals, group offsets (BLUP), standardised pixel-level residuals.
    e = problem.r - problem.J * x;
    std::vector<double> group_mean(static_cast<std::size_t>(num_groups), 0.0);
    std::vector<double> group_var(static_cast<std::size_t>(num_groups), 0.0);
    for (int g = 0; g < num_groups; ++g) {
      double a = 0.0, s_e = 0.0;
      for (std::size_t i : members[static_cast<std::size_t>(g)]) {
        if (w[i] <= 0.0) continue;
        const double s = sigma_c[static_cast<std::size_t>(class_of[i])];
        const double inv_d = w[i] / (s * s);
        a += inv_d;
        s_e += inv_d * e[i];
      }
      offset[static_cast<std::size_t>(g)] = gamma[static_cast<std::size_t>(g)] * s_e;
      group_mean[static_cast<std::size_t>(g)] = a > 0.0 ? s_e / a : 0.0;
      group_var[static_cast<std::size_t>(g)] = a > 0.0 ? 1.0 / a : 0.0;
    }
    std::vector<std::vector<double>> u_by_class(num_classes);
    std::vector<double> u(n);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t g = static_cast<std::size_t>(group_of[i]);
      const double s = sigma_c[static_cast<std::size_t>(class_of[i])];
      // Leverage of the group offset on this observation: d offset / d e_i = gamma / d_i.
      const double h = grouped ? std::min(0.95, gamma[g] * w[i] / (s * s)) : 0.0;
      u[i] = (e[i] - offset[g]) / std::sqrt(1.0 - h);
      u_by_class[static_cast<std::size_t>(class_of[i])].push_back(std::abs(u[i]));
    }
    for (std::size_t c = 0; c < num_classes; ++c) {
      if (!u_by_class[c].empty())
        sigma_c[c] = std::max(1e-9, kMadToSd * median_in_place(u_by_class[c]));
    }
    if (grouped) {
      // Moment estimate of the group variance from the weighted group means (robust: median of
      // the squared means minus their noise share, scaled to a Gaussian variance).
      std::vector<double> excess;
      std::vector<double> abs_mean;
      for (int g = 0; g < num_groups; ++g) {
        if (members[static_cast<std::size_t>(g)].size() < 2) continue;
        abs_mean.push_back(std::abs(group_mean[static_cast<std::size_t>(g)]));
        excess.push_back(group_var[static_cast<std::size_t>(g)]);
      }
      if (!abs_mean.empty()) {
        const double total = std::pow(kMadToSd * median_of(abs_mean), 2);
        sigma_g2 = std::max(0.0, total - median_of(excess));
      }
    }
    if (frame_robust && sigma_g2 > 0.0) {
      frame_eps =
          frame_outlier_em(group_mean, group_var, members, sigma_g2, kappa2, frame_eps, &frame_q);
    }
    if (options.near_side_outliers) near_side_em(u, class_of, sigma_c, &mix);
    for (std::size_t i = 0; i < n; ++i) {
      const double s = sigma_c[static_cast<std::size_t>(class_of[i])];
      const double z = std::abs(u[i]) / s;
      w[i] = z <= options.huber_k ? 1.0 : options.huber_k / z;
      if (options.near_side_outliers) w[i] *= 1.0 - mix.outlier_posterior(u[i], s);
    }
    if (iter >= 4 && max_step < options.tolerance) {
      result.status = LsqStatus::kConverged;
      break;
    }
  }
  result.x = x;
  result.sigma_group_m = std::sqrt(sigma_g2);
  result.sigma_class_m = sigma_c;
  if (options.near_side_outliers) {
    result.outlier_fraction = mix.f;
    result.outlier_mean_m = mix.lambda_m;
  }
  if (frame_robust) {
    result.frame_outlier_fraction = frame_eps;
    result.group_outlier_posterior = frame_q;
    for (double q : frame_q) result.num_outlier_groups += q > kOutlyingPosterior;
  }
  result.weights = w;
  result.postfit_m = e;
  if (!problem.group.empty()) result.group_offset_m = offset;
  std::ostringstream msg;
  msg << lsq_status_name(result.status) << " after " << result.iterations << " iterations; " << n
      << " observations";
  if (!problem.group.empty()) {
    msg << " in " << num_groups << " groups, group SD " << result.sigma_group_m << " m";
    if (frame_robust) msg << ", " << result.num_outlier_groups << " outlying groups";
  }
  result.message = msg.str();
  return result;
}

}  // namespace xcal::registration
