// Estimation of calibration parameters from ray-traced line-of-sight residuals: a robust,
// grouped generalised least squares that knows the pixels of a flash frame share a jitter
// (docs/conventions.md, advice for the estimators). Used for the flash range bias and boresight
// (parameters: bias, dx, dy) and for the OLA trajectory correction (parameters: position offset
// and rate). Pure maths on plain arrays; the pipeline forms the residuals and partials.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

namespace xcal::registration {

/// r = J x + j_g + e: r the O - C residuals (m), J their partials (N x p), j_g a random offset
/// shared by every observation of group g (variance sigma_group^2: the flash frame-common
/// jitter), e independent noise whose SD depends on the observation's noise class (for example
/// an intensity bin), estimated from the data.
struct GroupedLsqProblem {
  Eigen::MatrixXd J;             ///< N x p partial derivatives of the computed range
  Eigen::VectorXd r;             ///< N residuals, observed minus computed, metres
  std::vector<int> group;        ///< N group ids (>= 0), or empty: every observation its own
  std::vector<int> noise_class;  ///< N class ids (>= 0), or empty: one class
  std::vector<std::string> parameter_names;  ///< p names, for messages
};

struct GroupedLsqOptions {
  int max_iterations = 30;  ///< reweighting passes; each re-estimates the noise model
  double huber_k = 1.5;     ///< Huber threshold in units of the class SD (robustness to
                            ///< the outliers skewed above the surface)
  /// Model the outliers on the near side (negative residuals: returns short of the surface,
  /// docs/formats.md section 8's "outliers skewed above the surface") as a mixture component: e = n
  /// - X with probability f, X >= 0 a displacement of unknown shape (a grid of atoms one smallest
  /// class SD apart, weights fitted by EM: the nonparametric maximum likelihood), shared in metres
  /// by every noise class, and weight each observation by its posterior probability of being
  /// clean (times the Huber weight); the class SDs are then those of the clean core (the
  /// clean-posterior-weighted MAD). Why: Huber weights only bound a one-sided outlier's pull, and
  /// 3 % of near-side outliers at 1.5 m pulled a flash bias by -1.5 to -2 cm (6-8 sigma on
  /// orbital-b); with the clean posterior the estimating equation is unbiased when the mixture fits
  /// (E[(1 - p) e] = (1 - f) E_clean[e] = 0), and a free shape fits whatever the returns do (an
  /// exponential fitted to gamma-shaped displacements biased a hard campaign by +4 cm). false:
  /// Huber alone (the OLA trajectory fit).
  bool near_side_outliers = false;
  bool estimate_group_variance = true;  ///< false: sigma_group = 0 (independent observations)
  /// Frame-robust group term (docs/statistics.md): the group-common offset j_g is
  /// N(0, sigma_group^2) with probability 1 - eps and N(0, (frame_outlier_scale x
  /// sigma_group)^2) with probability eps (a frame-wide offset nobody flagged: a missed range
  /// jump, a timing glitch), eps fitted by EM on the groups' mean residuals. Each group enters
  /// the GLS with its posterior mix of the two covariances, so an outlying group's mean is
  /// absorbed by its own offset (no pull on the bias) while its pixels still inform the
  /// parameters that vary within the group. Why: with a Gaussian j_g each missed +2.9 m jump
  /// frame pulled the bias at full weight (28 of 1500 frames: +5.4 cm) and inflated
  /// sigma_group. Only with groups and estimate_group_variance.
  bool frame_outliers = true;
  double frame_outlier_scale = 10.0;  ///< > 1: SD of the outlying offsets / sigma_group
  double tolerance = 1e-4;       ///< stop when every parameter moves by < tolerance x its sigma
  double weak_condition = 1e10;  ///< information condition number above which -> degenerate
  std::vector<std::string> validate() const;
};

enum class LsqStatus { kConverged, kMaxIterations, kTooFewObservations, kDegenerate };
const char* lsq_status_name(LsqStatus status);

struct GroupedLsqResult {
  Eigen::VectorXd x;                  ///< p estimated corrections
  Eigen::MatrixXd covariance;         ///< p x p formal covariance (GLS with the fitted noise model)
  double sigma_group_m = 0.0;         ///< estimated SD of the group-common offset
  std::vector<double> sigma_class_m;  ///< estimated SD of e per noise class
  /// With near_side_outliers: the fitted outlier fraction f and the mean displacement of the
  /// fitted component (m, toward the instrument); NaN otherwise. Displacements well under the
  /// core's SD are not told from the core, so f counts the resolvable ones.
  double outlier_fraction = std::numeric_limits<double>::quiet_NaN();
  double outlier_mean_m = std::numeric_limits<double>::quiet_NaN();
  /// With frame_outliers (and groups): the fitted fraction eps of outlying groups, the groups
  /// with an outlier posterior above 0.5, and each group's posterior (order of group_ids); NaN,
  /// 0 and empty otherwise.
  double frame_outlier_fraction = std::numeric_limits<double>::quiet_NaN();
  std::size_t num_outlier_groups = 0;
  std::vector<double> group_outlier_posterior;
  Eigen::VectorXd weights;             ///< final Huber weights per observation (0..1)
  Eigen::VectorXd postfit_m;           ///< r - J x per observation
  std::vector<int> group_ids;          ///< distinct groups, ascending
  std::vector<double> group_offset_m;  ///< BLUP of j_g for each of group_ids
  std::size_t num_used = 0;
  int iterations = 0;
  LsqStatus status = LsqStatus::kMaxIterations;
  std::string message;
};

/// Solves the grouped robust GLS by iteratively reweighted least squares. Per group the
/// covariance D + sigma_group^2 1 1^T is inverted in closed form (Sherman-Morrison), so the cost
/// is linear in N. Deterministic (single pass in input order). Throws std::invalid_argument on
/// invalid options or inconsistent sizes.
GroupedLsqResult solve_grouped_lsq(const GroupedLsqProblem& problem,
                                   const GroupedLsqOptions& options = {});

}  // namespace xcal::registration
