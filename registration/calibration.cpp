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
// n ~ N(0, s_c^2) (the clean core of noise class c) and X >= 0 a displacement toward the
// instrument of unknown shape, shared in metres by every class (a property of the returns, not
// of a class's noise level). Its distribution G is nonparametric: atoms x_k = k dx (k = 1..K)
// with weights pi_k, f = sum pi_k, fitted by EM (the grid NPMLE); the clean component is the
// atom at 0 with weight 1 - f. Why not a parametric X: an exponential fitted to gamma-shaped
// displacements (a mode away from zero) put its mass near zero, ate into the core's near side
// and pushed the bias the other way (+4 cm on a hard campaign). The grid spacing is a fraction
// of the smallest class SD, so the atoms' comb is smooth after the convolution with any class's
// noise; a displacement beyond the residuals' extent is not needed.
constexpr double kAtomSpacingPerSd = 1.0;       // dx / (smallest class SD)
constexpr int kMaxAtoms = 160;                  // K at most (dx widens instead)
constexpr double kFirstOutlierFraction = 0.01;  // f before any residual is seen
constexpr double kMaxOutlierFraction = 0.5;     // the clean core is the majority
constexpr int kNearSideEmSteps = 100;  // SQUAREM cycles (3 EM steps each) per pass, warm start
constexpr double kNearSideEmTolerance = 1e-7;  // stop when no weight moves by more than this
// The per-class tables of the clean posterior: z = u / s from kTableLo in kTableStep steps.
constexpr double kTableLo = -12.0, kTableStep = 0.05;
constexpr int kTableBins = 400;  // up to kTableLo + kTableBins kTableStep = 8

struct NearSideMixture {
  double dx_m = 0.0;       // atom spacing; 0 until the first fit
  std::vector<double> pi;  // atom weights (x_k = (k + 1) dx_m)
  double f() const {
    double t = 0.0;
    for (double p : pi) t += p;
    return t;
  }
  double mean_m() const {
    double t = 0.0, m = 0.0;
    for (std::size_t k = 0; k < pi.size(); ++k) {
      t += pi[k];
      m += pi[k] * static_cast<double>(k + 1) * dx_m;
    }
    return t > 0.0 ? m / t : std::numeric_limits<double>::quiet_NaN();
  }
  // log of sum_k pi_k phi_s(u + x_k) / ((1 - f) phi_s(u)): the log odds of the outlier.
  double log_odds(double u, double s) const {
    const double f_out = f();
    if (!(f_out > 0.0)) return -std::numeric_limits<double>::infinity();
    double m = -std::numeric_limits<double>::infinity();
    thread_local std::vector<double> t;
    t.resize(pi.size());
    for (std::size_t k = 0; k < pi.size(); ++k) {
      const double x = static_cast<double>(k + 1) * dx_m;
      t[k] = pi[k] > 0.0 ? std::log(pi[k]) - (2.0 * u * x + x * x) / (2.0 * s * s)
                         : -std::numeric_limits<double>::infinity();
      m = std::max(m, t[k]);
    }
    if (!std::isfinite(m)) return m;
    double sum = 0.0;
    for (double v : t) sum += std::exp(v - m);
    return m + std::log(sum) - std::log(1.0 - f_out);
  }
};

double posterior_from_log_odds(double z) {
  if (z == -std::numeric_limits<double>::infinity()) return 0.0;
  return z > 0.0 ? 1.0 / (1.0 + std::exp(-z)) : std::exp(z) / (1.0 + std::exp(z));
}

// Per class, the histogram of z = u / s on kTableBins bins (counts and sums of z), and the
// deepest near-side residual.
struct ZHistogram {
  std::vector<double> count, sum_z;
  double extent_m = 0.0;
};
ZHistogram z_histogram(const std::vector<double>& u, const std::vector<int>& class_of,
                       const std::vector<double>& sigma_c) {
  const std::size_t num_classes = sigma_c.size();
  ZHistogram h{std::vector<double>(num_classes * kTableBins, 0.0),
               std::vector<double>(num_classes * kTableBins, 0.0), 0.0};
  for (std::size_t i = 0; i < u.size(); ++i) {
    const std::size_t c = static_cast<std::size_t>(class_of[i]);
    const double z = u[i] / sigma_c[c];
    const int b =
        std::clamp(static_cast<int>(std::floor((z - kTableLo) / kTableStep)), 0, kTableBins - 1);
    h.count[c * kTableBins + static_cast<std::size_t>(b)] += 1.0;
    h.sum_z[c * kTableBins + static_cast<std::size_t>(b)] += z;
    h.extent_m = std::max(h.extent_m, -u[i]);
  }
  return h;
}

// The first pass's atoms: spaced kAtomSpacingPerSd of the smallest SD (or wider, to span the
// extent with kMaxAtoms), kFirstOutlierFraction shared among them.
void initial_atoms(const std::vector<double>& sigma_c, double extent_m, NearSideMixture* mix) {
  double s_min = std::numeric_limits<double>::infinity();
  for (double s : sigma_c) s_min = std::min(s_min, s);
  mix->dx_m = std::max(kAtomSpacingPerSd * s_min, extent_m / kMaxAtoms);
  const int k_atoms = std::clamp(static_cast<int>(std::ceil(extent_m / mix->dx_m)), 1, kMaxAtoms);
  mix->pi.assign(static_cast<std::size_t>(k_atoms), kFirstOutlierFraction / k_atoms);
}

// Kernel rows: a_0 (clean) and a_k (atom k) relative to their largest, per occupied bin.
struct KernelRow {
  double count;
  std::vector<double> a;  // [0] clean, [k + 1] atom k
};
std::vector<KernelRow> kernel_rows(const ZHistogram& h, const std::vector<double>& sigma_c,
                                   const NearSideMixture& mix) {
  const std::size_t k_atoms = mix.pi.size();
  std::vector<KernelRow> rows;
  for (std::size_t c = 0; c < sigma_c.size(); ++c) {
    const double s = sigma_c[c];
    for (std::size_t b = 0; b < kTableBins; ++b) {
      const double k = h.count[c * kTableBins + b];
      if (k == 0.0) continue;
      const double e = s * h.sum_z[c * kTableBins + b] / k;
      KernelRow row{k, std::vector<double>(k_atoms + 1)};
      double m = 0.0;  // log a_0 = 0
      for (std::size_t j = 0; j < k_atoms; ++j) {
        const double x = static_cast<double>(j + 1) * mix.dx_m;
        row.a[j + 1] = -(2.0 * e * x + x * x) / (2.0 * s * s);
        m = std::max(m, row.a[j + 1]);
      }
      row.a[0] = std::exp(-m);
      for (std::size_t j = 1; j <= k_atoms; ++j) row.a[j] = std::exp(row.a[j] - m);
      rows.push_back(std::move(row));
    }
  }
  return rows;
}

// One EM step pi -> *next over n observations; returns the log-likelihood at pi (up to a
// constant).
double em_step(const std::vector<KernelRow>& rows, double n, const std::vector<double>& pi,
               std::vector<double>* next) {
  const std::size_t k_atoms = pi.size();
  double f_in = 0.0;
  for (double v : pi) f_in += v;
  const double clean = 1.0 - f_in;
  next->assign(k_atoms, 0.0);
  double ll = 0.0;
  for (const KernelRow& row : rows) {
    double d = clean * row.a[0];
    for (std::size_t j = 0; j < k_atoms; ++j) d += pi[j] * row.a[j + 1];
    if (!(d > 0.0)) continue;
    ll += row.count * std::log(d);
    const double scale = row.count / (d * n);
    for (std::size_t j = 0; j < k_atoms; ++j) (*next)[j] += pi[j] * row.a[j + 1] * scale;
  }
  double f = 0.0;
  for (double v : *next) f += v;
  if (f > kMaxOutlierFraction) {
    for (double& v : *next) v *= kMaxOutlierFraction / f;
  }
  return ll;
}

// EM for the atom weights on per-class histograms of z = u / s (kTableStep bins, each bin at
// the mean of its members, the ends catching the rest): a step costs classes x bins x atoms
// multiply-adds, the kernels computed once per call. Warm-started from the previous pass's
// weights; run to convergence (kNearSideEmTolerance) or kNearSideEmSteps.
void near_side_em(const std::vector<double>& u, const std::vector<int>& class_of,
                  const std::vector<double>& sigma_c, NearSideMixture* mix) {
  const ZHistogram h = z_histogram(u, class_of, sigma_c);
  const double n = static_cast<double>(std::max<std::size_t>(1, u.size()));
  if (mix->pi.empty()) initial_atoms(sigma_c, h.extent_m, mix);
  const std::size_t k_atoms = mix->pi.size();
  const std::vector<KernelRow> rows = kernel_rows(h, sigma_c, *mix);
  // The grid NPMLE's EM crawls along the likelihood's flat directions; SQUAREM (Varadhan and
  // Roland 2008, scheme S3: two EM steps, a squared extrapolation, one EM step from there,
  // kept only when the likelihood did not fall) speeds it up without changing its fixed point.
  std::vector<double> p1, p2, p3, extrapolated(k_atoms);
  for (int step = 0; step < kNearSideEmSteps; ++step) {
    const double ll0 = em_step(rows, n, mix->pi, &p1);
    em_step(rows, n, p1, &p2);
    double rr = 0.0, vv = 0.0;
    for (std::size_t j = 0; j < k_atoms; ++j) {
      const double r = p1[j] - mix->pi[j], v = p2[j] - p1[j] - r;
      rr += r * r;
      vv += v * v;
    }
    std::vector<double> accepted = p2;
    if (vv > 0.0) {
      const double alpha = std::min(-1.0, -std::sqrt(rr / vv));
      double f = 0.0;
      for (std::size_t j = 0; j < k_atoms; ++j) {
        const double r = p1[j] - mix->pi[j], v = p2[j] - p1[j] - r;
        extrapolated[j] = std::max(0.0, mix->pi[j] - 2.0 * alpha * r + alpha * alpha * v);
        f += extrapolated[j];
      }
      if (f > kMaxOutlierFraction) {
        for (double& v : extrapolated) v *= kMaxOutlierFraction / f;
      }
      if (em_step(rows, n, extrapolated, &p3) >= ll0) accepted = p3;
    }
    double moved = 0.0;
    for (std::size_t j = 0; j < k_atoms; ++j)
      moved = std::max(moved, std::abs(accepted[j] - mix->pi[j]));
    mix->pi = accepted;
    if (moved < kNearSideEmTolerance) break;
  }
}

// Per class, the clean posterior on a z grid (kTableStep apart): log odds interpolated
// linearly in z (the log odds is a smooth log-sum-exp of lines), so the per-observation cost
// is one interpolation instead of K exponentials.
struct PosteriorTable {
  std::vector<double> log_odds;  // num_classes x (kTableBins + 1)
  double outlier_posterior(std::size_t c, double z) const {
    const double t = std::clamp((z - kTableLo) / kTableStep, 0.0, static_cast<double>(kTableBins));
    const std::size_t i = std::min<std::size_t>(static_cast<std::size_t>(t), kTableBins - 1);
    const double w = t - static_cast<double>(i);
    const double* row = &log_odds[c * (kTableBins + 1)];
    const double lo = row[i], hi = row[i + 1];
    if (!std::isfinite(lo) || !std::isfinite(hi)) return posterior_from_log_odds(w < 0.5 ? lo : hi);
    return posterior_from_log_odds(lo + w * (hi - lo));
  }
};

PosteriorTable posterior_table(const NearSideMixture& mix, const std::vector<double>& sigma_c) {
  PosteriorTable t;
  t.log_odds.resize(sigma_c.size() * (kTableBins + 1));
  for (std::size_t c = 0; c < sigma_c.size(); ++c) {
    for (int i = 0; i <= kTableBins; ++i) {
      const double z = kTableLo + kTableStep * i;
      t.log_odds[c * (kTableBins + 1) + static_cast<std::size_t>(i)] =
          mix.log_odds(z * sigma_c[c], sigma_c[c]);
    }
  }
  return t;
}

// The SD of the clean core from the far side (see the reweighting loop): the upper quartile q of
// the residuals u (reordered in place) and the near-side fraction f give s = q / z with
// Phi(z) = 1 - 1 / (4 (1 - f)); z by Newton's method from the normal's quartile.
double far_side_sd(std::vector<double>& u, double f) {
  const std::size_t k = (3 * u.size()) / 4;
  std::nth_element(u.begin(), u.begin() + static_cast<std::ptrdiff_t>(k), u.end());
  const double q = u[k];
  const double p = 1.0 - 0.25 / (1.0 - std::min(f, kMaxOutlierFraction));
  double z = 0.6744897501960817;  // Phi^-1(3/4)
  for (int step = 0; step < 8; ++step) {
    const double cdf = 0.5 * std::erfc(-z / std::sqrt(2.0));
    const double pdf = std::exp(-0.5 * z * z) / std::sqrt(2.0 * M_PI);
    z -= (cdf - p) / pdf;
  }
  return q > 0.0 && z > 0.0 ? q / z : std::numeric_limits<double>::quiet_NaN();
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

void throw_if_invalid(const GroupedLsqProblem& problem, const GroupedLsqOptions& options) {
  const auto errors = options.validate();
  if (!errors.empty()) {
    std::string all;
    for (const auto& e : errors) all += (all.empty() ? "" : "; ") + e;
    throw std::invalid_argument("GroupedLsqOptions: " + all);
  }
  const std::size_t n = static_cast<std::size_t>(problem.r.size());
  if (static_cast<std::size_t>(problem.J.rows()) != n ||
      (!problem.group.empty() && problem.group.size() != n) ||
      (!problem.noise_class.empty() && problem.noise_class.size() != n)) {
    throw std::invalid_argument("solve_grouped_lsq: J, r, group and noise_class sizes differ");
  }
}

// The observations' groups (each observation its own when none are given) and noise classes as
// dense indices.
struct Grouping {
  std::vector<int> group_of;  // per observation
  int num_groups = 0;
  std::vector<std::vector<std::size_t>> members;  // per group, in input order
  std::vector<int> class_of;                      // per observation
  std::size_t num_classes = 0;
};

Grouping grouping_of(const GroupedLsqProblem& problem, std::vector<int>* group_ids) {
  const std::size_t n = static_cast<std::size_t>(problem.r.size());
  Grouping g;
  g.group_of.resize(n);
  if (problem.group.empty()) {
    for (std::size_t i = 0; i < n; ++i) g.group_of[i] = static_cast<int>(i);
    group_ids->clear();
  } else {
    g.group_of = dense_ids(problem.group, n, group_ids);
  }
  g.num_groups = problem.group.empty() ? static_cast<int>(n) : static_cast<int>(group_ids->size());
  g.members.resize(static_cast<std::size_t>(g.num_groups));
  for (std::size_t i = 0; i < n; ++i)
    g.members[static_cast<std::size_t>(g.group_of[i])].push_back(i);
  std::vector<int> class_ids;
  g.class_of = dense_ids(problem.noise_class, n, &class_ids);
  g.num_classes = class_ids.size();
  return g;
}

// The noise model and the weights that the passes re-estimate.
struct NoiseModel {
  std::vector<double> sigma_c;        // per class SD
  double sigma_g2 = 0.0;              // group variance
  std::vector<double> frame_q;        // per group P(outlying group)
  double frame_eps = kFrameEpsStart;  // fraction of outlying groups
  NearSideMixture mix;
  Eigen::VectorXd w;  // per observation weight
};

// Start: class SDs from the raw residual spread, no group variance, unit weights.
NoiseModel initial_noise(const GroupedLsqProblem& problem, const Grouping& g) {
  const std::size_t n = static_cast<std::size_t>(problem.r.size());
  NoiseModel m;
  m.sigma_c.assign(g.num_classes, 1.0);
  std::vector<std::vector<double>> by_class(g.num_classes);
  for (std::size_t i = 0; i < n; ++i)
    by_class[static_cast<std::size_t>(g.class_of[i])].push_back(problem.r[i]);
  for (std::size_t c = 0; c < g.num_classes; ++c) {
    m.sigma_c[c] = std::max(1e-9, mad_sd_in_place(by_class[c]));
  }
  m.frame_q.assign(static_cast<std::size_t>(g.num_groups), 0.0);
  m.w = Eigen::VectorXd::Ones(static_cast<Eigen::Index>(n));
  return m;
}

// The GLS normal equations info x = rhs, each group's covariance inverted by Sherman-Morrison;
// gamma per group (0 without the group term).
void normal_equations(const GroupedLsqProblem& problem, const Grouping& grouping,
                      const NoiseModel& noise, bool grouped, double kappa2, Eigen::MatrixXd* info,
                      Eigen::VectorXd* rhs, std::vector<double>* gamma) {
  const int p = static_cast<int>(problem.J.cols());
  // Each member's weight w / s^2 (0 for a row without weight or group): the information
  // J^T diag(d) J is then one matrix product (BLAS-3, no per-row p x p outer product).
  Eigen::VectorXd inv_d = Eigen::VectorXd::Zero(problem.J.rows());
  for (int g = 0; g < grouping.num_groups; ++g) {
    for (std::size_t i : grouping.members[static_cast<std::size_t>(g)]) {
      if (noise.w[i] <= 0.0) continue;
      const double s = noise.sigma_c[static_cast<std::size_t>(grouping.class_of[i])];
      inv_d[static_cast<Eigen::Index>(i)] = noise.w[i] / (s * s);
    }
  }
  // A row without weight stays out as it did when rows were summed one by one: zeroed, so that
  // a non-finite partial or residual there cannot reach the sums (0 x NaN).
  Eigen::MatrixXd J_w = problem.J;
  Eigen::VectorXd d_r = inv_d.cwiseProduct(problem.r);
  for (Eigen::Index i = 0; i < J_w.rows(); ++i) {
    if (inv_d[i] > 0.0) continue;
    J_w.row(i).setZero();
    d_r[i] = 0.0;
  }
  *rhs = J_w.transpose() * d_r;
  J_w.array().colwise() *= inv_d.array().sqrt();
  info->setZero();
  info->selfadjointView<Eigen::Lower>().rankUpdate(J_w.transpose());
  Eigen::VectorXd s_J(p);
  for (int g = 0; g < grouping.num_groups; ++g) {
    // The group's covariance is the posterior mix of the clean and the outlying offset's
    // (the EM M step: the expected complete-data information), i.e. a mix of the two gammas.
    double gam = 0.0;
    if (grouped) {
      double a = 0.0;
      for (std::size_t i : grouping.members[static_cast<std::size_t>(g)])
        a += inv_d[static_cast<Eigen::Index>(i)];
      const double q = noise.frame_q[static_cast<std::size_t>(g)];
      const double s2_out = kappa2 * noise.sigma_g2;
      gam =
          (1.0 - q) * noise.sigma_g2 / (1.0 + noise.sigma_g2 * a) + q * s2_out / (1.0 + s2_out * a);
    }
    (*gamma)[static_cast<std::size_t>(g)] = gam;
    if (!(gam > 0.0)) continue;
    double s_r = 0.0;
    s_J.setZero();
    for (std::size_t i : grouping.members[static_cast<std::size_t>(g)]) {
      const double d = inv_d[static_cast<Eigen::Index>(i)];
      if (d <= 0.0) continue;
      s_J.noalias() += d * problem.J.row(static_cast<Eigen::Index>(i)).transpose();
      s_r += d * problem.r[static_cast<Eigen::Index>(i)];
    }
    info->selfadjointView<Eigen::Lower>().rankUpdate(s_J, -gam);
    rhs->noalias() -= gam * s_r * s_J;
  }
  info->triangularView<Eigen::StrictlyUpper>() = info->transpose();
}

// Why the information is degenerate, with its weakest combination of parameters.
std::string degenerate_message(const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>& eig,
                               const GroupedLsqProblem& problem, double lmin, double lmax) {
  const int p = static_cast<int>(problem.J.cols());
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
  return msg.str();
}

// Per group the weighted mean residual and its noise variance (0 for a group without weight).
struct GroupMeans {
  std::vector<double> mean, var;
};

// The group offsets (BLUP, gamma_g times the weighted residual sum) into *offset.
GroupMeans group_offsets(const Grouping& grouping, const NoiseModel& noise,
                         const std::vector<double>& gamma, const Eigen::VectorXd& e,
                         std::vector<double>* offset) {
  const std::size_t num_groups = static_cast<std::size_t>(grouping.num_groups);
  GroupMeans out;
  out.mean.assign(num_groups, 0.0);
  out.var.assign(num_groups, 0.0);
  for (std::size_t g = 0; g < num_groups; ++g) {
    double a = 0.0, s_e = 0.0;
    for (std::size_t i : grouping.members[g]) {
      if (noise.w[i] <= 0.0) continue;
      const double s = noise.sigma_c[static_cast<std::size_t>(grouping.class_of[i])];
      const double inv_d = noise.w[i] / (s * s);
      a += inv_d;
      s_e += inv_d * e[i];
    }
    (*offset)[g] = gamma[g] * s_e;
    out.mean[g] = a > 0.0 ? s_e / a : 0.0;
    out.var[g] = a > 0.0 ? 1.0 / a : 0.0;
  }
  return out;
}

// The pixel-level residuals less their group's offset, standardised by the offset's leverage.
std::vector<double> standardised_residuals(const Grouping& grouping, const NoiseModel& noise,
                                           const std::vector<double>& gamma,
                                           const std::vector<double>& offset,
                                           const Eigen::VectorXd& e, bool grouped) {
  const std::size_t n = grouping.group_of.size();
  std::vector<double> u(n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t g = static_cast<std::size_t>(grouping.group_of[i]);
    const double s = noise.sigma_c[static_cast<std::size_t>(grouping.class_of[i])];
    // Leverage of the group offset on this observation: d offset / d e_i = gamma / d_i.
    const double h = grouped ? std::min(0.95, gamma[g] * noise.w[i] / (s * s)) : 0.0;
    u[i] = (e[i] - offset[g]) / std::sqrt(1.0 - h);
  }
  return u;
}

// Each class's SD from its residuals u: the MAD of |u|, or with the near-side component (after
// the first pass) from its far side, where the near-side outliers do not reach: the upper
// quartile q of the class's residuals satisfies (1 - f) (1 - Phi(q / s)) = 1/4, so s = q /
// Phi^-1(1 - 1 / (4 (1 - f))). An order statistic of a fixed set moves continuously with the
// residuals (a median of the u > 0 subset jumps as points cross zero and kept the passes
// cycling), and the core's width cannot be traded for atoms near zero (a clean-posterior-weighted
// scale let the core shrink and the component grow on leave-one-out refits, inflating the
// jackknife tenfold).
void update_class_sd(const std::vector<double>& u, const Grouping& grouping,
                     const GroupedLsqOptions& options, int iter, NoiseModel* noise) {
  // Per class its residuals (signed for the far side, absolute for the MAD: the latter only
  // where the former is not used or not finite), each class's vector sized once.
  const bool far_side = options.near_side_outliers && iter > 1;
  std::vector<std::size_t> count(grouping.num_classes, 0);
  for (int c : grouping.class_of) ++count[static_cast<std::size_t>(c)];
  std::vector<std::vector<double>> by_class(grouping.num_classes);
  for (std::size_t c = 0; c < grouping.num_classes; ++c) by_class[c].reserve(count[c]);
  auto fill = [&](bool absolute) {
    for (auto& v : by_class) v.clear();
    for (std::size_t i = 0; i < u.size(); ++i) {
      by_class[static_cast<std::size_t>(grouping.class_of[i])].push_back(absolute ? std::abs(u[i])
                                                                                  : u[i]);
    }
  };
  std::vector<double> far(grouping.num_classes, std::numeric_limits<double>::quiet_NaN());
  if (far_side) {
    fill(false);
    for (std::size_t c = 0; c < grouping.num_classes; ++c)
      if (count[c] > 0) far[c] = far_side_sd(by_class[c], noise->mix.f());
  }
  bool need_mad = false;
  for (std::size_t c = 0; c < grouping.num_classes; ++c)
    need_mad = need_mad || (count[c] > 0 && !std::isfinite(far[c]));
  if (need_mad) fill(true);
  for (std::size_t c = 0; c < grouping.num_classes; ++c) {
    if (count[c] == 0) continue;
    noise->sigma_c[c] =
        std::max(1e-9, std::isfinite(far[c]) ? far[c] : kMadToSd * median_in_place(by_class[c]));
  }
}

// Moment estimate of the group variance from the weighted group means (robust: median of the
// squared means minus their noise share, scaled to a Gaussian variance); unchanged when no group
// has two observations.
void update_group_variance(const Grouping& grouping, const GroupMeans& means, NoiseModel* noise) {
  std::vector<double> excess;
  std::vector<double> abs_mean;
  for (std::size_t g = 0; g < static_cast<std::size_t>(grouping.num_groups); ++g) {
    if (grouping.members[g].size() < 2) continue;
    abs_mean.push_back(std::abs(means.mean[g]));
    excess.push_back(means.var[g]);
  }
  if (abs_mean.empty()) return;
  const double total = std::pow(kMadToSd * median_of(abs_mean), 2);
  noise->sigma_g2 = std::max(0.0, total - median_of(excess));
}

// The weights: Huber's on z = u / s, times the clean posterior with the near-side component
// (refitted here first).
void reweight(const std::vector<double>& u, const Grouping& grouping,
              const GroupedLsqOptions& options, NoiseModel* noise) {
  PosteriorTable table;
  if (options.near_side_outliers) {
    near_side_em(u, grouping.class_of, noise->sigma_c, &noise->mix);
    table = posterior_table(noise->mix, noise->sigma_c);
  }
  for (std::size_t i = 0; i < u.size(); ++i) {
    const std::size_t c = static_cast<std::size_t>(grouping.class_of[i]);
    const double z = u[i] / noise->sigma_c[c];
    noise->w[i] = std::abs(z) <= options.huber_k ? 1.0 : options.huber_k / std::abs(z);
    if (options.near_side_outliers) {
      noise->w[i] *= 1.0 - table.outlier_posterior(c, z);
    }
  }
}

// The noise model, the final weights and offsets and the message into *result.
void summarise(const GroupedLsqProblem& problem, const GroupedLsqOptions& options,
               const Grouping& grouping, const NoiseModel& noise, bool frame_robust,
               std::vector<double> offset, GroupedLsqResult* result) {
  result->sigma_group_m = std::sqrt(noise.sigma_g2);
  result->sigma_class_m = noise.sigma_c;
  if (options.near_side_outliers) {
    result->outlier_fraction = noise.mix.f();
    result->outlier_mean_m = noise.mix.mean_m();
  }
  if (frame_robust) {
    result->frame_outlier_fraction = noise.frame_eps;
    result->group_outlier_posterior = noise.frame_q;
    for (double q : noise.frame_q) result->num_outlier_groups += q > kOutlyingPosterior;
  }
  result->weights = noise.w;
  if (!problem.group.empty()) result->group_offset_m = std::move(offset);
  std::ostringstream msg;
  msg << lsq_status_name(result->status) << " after " << result->iterations << " iterations; "
      << problem.r.size() << " observations";
  if (!problem.group.empty()) {
    msg << " in " << grouping.num_groups << " groups, group SD " << result->sigma_group_m << " m";
    if (frame_robust) msg << ", " << result->num_outlier_groups << " outlying groups";
  }
  result->message = msg.str();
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
  throw_if_invalid(problem, options);
  const std::size_t n = static_cast<std::size_t>(problem.r.size());
  const int p = static_cast<int>(problem.J.cols());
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
  const Grouping grouping = grouping_of(problem, &result.group_ids);
  const bool grouped = !problem.group.empty() && options.estimate_group_variance;
  const bool frame_robust = grouped && options.frame_outliers;
  const double kappa2 = options.frame_outlier_scale * options.frame_outlier_scale;
  NoiseModel noise = initial_noise(problem, grouping);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(p);
  Eigen::MatrixXd info(p, p);
  Eigen::VectorXd rhs;
  std::vector<double> gamma(static_cast<std::size_t>(grouping.num_groups), 0.0);
  std::vector<double> offset(static_cast<std::size_t>(grouping.num_groups), 0.0);
  Eigen::VectorXd e(static_cast<Eigen::Index>(n));
  result.status = LsqStatus::kMaxIterations;
  for (int iter = 1; iter <= options.max_iterations; ++iter) {
    normal_equations(problem, grouping, noise, grouped, kappa2, &info, &rhs, &gamma);
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(info);
    const double lmax = eig.eigenvalues().maxCoeff();
    const double lmin = eig.eigenvalues().minCoeff();
    if (!(lmax > 0.0) || !(lmin > lmax / options.weak_condition)) {
      result.status = LsqStatus::kDegenerate;
      result.message = degenerate_message(eig, problem, lmin, lmax);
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
    // The noise model from the residuals: group offsets, class SDs, group variance, the
    // outlying groups, the weights.
    e = problem.r - problem.J * x;
    const GroupMeans means = group_offsets(grouping, noise, gamma, e, &offset);
    const std::vector<double> u =
        standardised_residuals(grouping, noise, gamma, offset, e, grouped);
    update_class_sd(u, grouping, options, iter, &noise);
    if (grouped) update_group_variance(grouping, means, &noise);
    if (frame_robust && noise.sigma_g2 > 0.0) {
      noise.frame_eps = frame_outlier_em(means.mean, means.var, grouping.members, noise.sigma_g2,
                                         kappa2, noise.frame_eps, &noise.frame_q);
    }
    reweight(u, grouping, options, &noise);
    if (iter >= 4 && max_step < options.tolerance) {
      result.status = LsqStatus::kConverged;
      break;
    }
  }
  result.x = x;
  result.postfit_m = e;
  summarise(problem, options, grouping, noise, frame_robust, std::move(offset), &result);
  return result;
}

}  // namespace xcal::registration
