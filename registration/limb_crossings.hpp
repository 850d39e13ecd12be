// The maths of the limb-crossing checkout (docs/registration.md, "Limb crossings"): the delay of
// an observed limb edge behind the predicted one from the frames' pixel counts, the pointing
// (boresight), timing and apparent-size offsets that the delays of many crossings imply, and the
// range-walk law fitted to binned residuals. Pure functions on plain numbers: the pipeline
// (pipelines/limb_scan.cpp) does the ray tracing.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <string>
#include <vector>

namespace xcal::registration {

/// The frames of one crossing, as the edge fit needs them: per frame the pixels the model says
/// hit the body at the frame's epoch shifted by the current delay (n_predicted), the rate of
/// change of that count with time (n_rate_per_s, from the model), and the returns seen
/// (n_observed).
struct EdgeFrames {
  std::vector<double> n_predicted;
  std::vector<double> n_rate_per_s;
  std::vector<double> n_observed;
};

/// One Gauss-Newton step of the edge delay d in
///   n_observed(t) = background + gain x n_predicted(t - d),
/// background the false returns off the body and gain the fraction of the pixels on the body
/// that return less the false-return rate (both fitted: missing returns must not read as a
/// delay). Linearised about the caller's current delay (n_predicted evaluated at t - d), the
/// regressors (1, n_predicted, -rate) give (background, gain, gain x step) by least squares; the
/// caller adds the step and re-traces. sigma_s from the frames' scatter about the fit (at least
/// one pixel a frame), and in quadrature the edge's quantisation (a count locates the edge to
/// one pixel: 1 / sqrt(12) counts at the mean rate).
struct EdgeStep {
  bool ok = false;
  std::string message;
  double step_s = std::numeric_limits<double>::quiet_NaN();
  double sigma_s = std::numeric_limits<double>::quiet_NaN();
  double background = std::numeric_limits<double>::quiet_NaN();  ///< counts a frame
  double gain = std::numeric_limits<double>::quiet_NaN();
  double rms_residual_px = std::numeric_limits<double>::quiet_NaN();
  int frames_used = 0;    ///< frames in the fit
  int moving_frames = 0;  ///< of them, frames where the model's edge moves (rate != 0)
};
EdgeStep edge_delay_step(const EdgeFrames& frames);

/// One crossing as the pointing fit sees it: the delay of the observed epoch behind the
/// predicted one, its sigma, and the model's partials of the predicted epoch with respect to
/// the boresight angles (dx, dy, rad) and the body's apparent size (relative scale).
struct CrossingDelay {
  double delay_s = 0.0;
  double sigma_s = 0.0;                                  ///< this crossing's own error (the counts)
  Eigen::Vector3d dt_d_param = Eigen::Vector3d::Zero();  ///< s/rad, s/rad, s per unit scale
  /// An error shared by the crossings of one group (the off and on crossings of one limb point
  /// see the same apparent limb): 1 sigma of it in this crossing's delay (s, signed), the
  /// covariance of two crossings of one group being shared_s_k shared_s_l. group < 0: none.
  int group = -1;
  double shared_s = 0.0;
};

/// Settings of the pointing fit. Defaults documented in docs/registration.md.
struct LimbPointingOptions {
  /// Singular values of the whitened design below this fraction of the largest mark
  /// unobserved parameter directions (reported as weak, their values and sigmas NaN).
  double weak_singular_ratio = 1e-6;
  /// A parameter is also weak when its sigma exceeds this multiple of its sigma with every other
  /// parameter known: it is then nearly degenerate with another (one limb per slew axis makes the
  /// boresight along that axis and the apparent size trade almost one for one).
  double max_sigma_inflation = 10.0;
  /// Whether the apparent-size term (returns vanishing before the geometric limb, a DTM whose
  /// limb is off) is fitted; without it that effect leaks into the boresight and timing.
  bool fit_apparent_size = true;
  std::vector<std::string> validate() const;
};

/// delay_k = tau + dt_d_param_k . (dx, dy, ds): tau the timing offset common to every crossing
/// (an epoch error), (dx, dy) the boresight correction relative to the geometry the predictions
/// used, ds the apparent relative size offset of the body (negative: the returns stop inside
/// the model's limb). Weighted least squares; the covariance is scaled by the reduced chi-square
/// when that exceeds 1 (crossing sigmas from counting noise alone are optimistic).
struct LimbPointingFit {
  bool ok = false;
  std::string message;
  int crossings = 0;
  double timing_offset_s = std::numeric_limits<double>::quiet_NaN();
  double timing_offset_sigma_s = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d boresight_sigma_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  double size_offset = std::numeric_limits<double>::quiet_NaN();  ///< relative (ds)
  double size_offset_sigma = std::numeric_limits<double>::quiet_NaN();
  double reduced_chi2 = std::numeric_limits<double>::quiet_NaN();
  std::vector<std::string> weak;   ///< parameters the crossings do not observe
  std::vector<double> residual_s;  ///< per crossing, observed delay minus the fit
};
LimbPointingFit fit_limb_pointing(const std::vector<CrossingDelay>& crossings,
                                  const LimbPointingOptions& options = {});

/// The range-walk law residual = offset + coefficient x footprint_m x tan(incidence), fitted by
/// weighted least squares to binned medians (x_k = the bin's mean footprint_m tan(incidence),
/// y_k its median residual, sigma_k the median's sigma): footprint_m = range x IFOV, the width
/// of a pixel's footprint at normal incidence, so the coefficient is the fraction of the
/// footprint's depth spread that the measured range lengthens by.
struct RangeWalkFit {
  bool ok = false;
  std::string message;
  double offset_m = std::numeric_limits<double>::quiet_NaN();
  double offset_sigma_m = std::numeric_limits<double>::quiet_NaN();
  double coefficient = std::numeric_limits<double>::quiet_NaN();
  double coefficient_sigma = std::numeric_limits<double>::quiet_NaN();
  double reduced_chi2 = std::numeric_limits<double>::quiet_NaN();
};
RangeWalkFit fit_range_walk(const std::vector<double>& x_m, const std::vector<double>& median_m,
                            const std::vector<double>& sigma_m);

}  // namespace xcal::registration
