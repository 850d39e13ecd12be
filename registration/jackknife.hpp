// Uncertainties that know the errors shared by many observations (docs/statistics.md,
// "Honest uncertainties"): the delete-a-block jackknife of a grouped GLS solution.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "registration/calibration.hpp"

namespace xcal::registration {

/// Delete-a-block jackknife settings.
struct JackknifeOptions {
  /// Blocks of consecutive observations (in problem order): each is left out once. Errors that
  /// are correlated within a block (the DTM's mismatch to the terrain under a stretch of track,
  /// slow attitude and trajectory errors) show in the scatter of the leave-one-out estimates,
  /// which the formal covariance, built on independent pixels and frames, cannot see. 10 blocks:
  /// the variance estimate has ~9 degrees of freedom (its SD ~24 %) for ten extra fits. >= 4.
  int blocks = 10;
  /// The leave-one-out solves' iteration cap (GroupedLsqOptions::max_iterations for the folds):
  /// a fold stopped at its cap is left out, and with fewer than blocks - 1 converged folds the
  /// jackknife is not used at all, so the folds get more room than the full solve's 30. Why: on
  /// the hard preset's scans 2-4 of the 10 folds needed 31-49 iterations; at 30 they were left
  /// out, the jackknife dropped and the bias sigmas fell to the formal ones (Monte Carlo bias
  /// RMS z 1.75, max 5.0). >= 1.
  int max_fold_iterations = 100;
  std::vector<std::string> validate() const;
};

struct JackknifeResult {
  Eigen::MatrixXd covariance;  ///< p x p, (B - 1) / B sum_b (x_(-b) - mean)(x_(-b) - mean)^T
  int blocks_used = 0;         ///< blocks whose leave-one-out solve succeeded
  bool ok = false;             ///< at least `blocks - 1` solves succeeded
  std::string message;
};

/// The jackknife covariance of solve_grouped_lsq(problem, lsq) by leaving out, in turn, each of
/// options.blocks blocks of consecutive rows (block edges fall between groups, so that a frame is
/// never split). Leave-one-out solves run in parallel; the result does not depend on the thread
/// count. Throws std::invalid_argument on invalid options.
JackknifeResult jackknife_covariance(const GroupedLsqProblem& problem, const GroupedLsqOptions& lsq,
                                     const JackknifeOptions& options = {});

}  // namespace xcal::registration
