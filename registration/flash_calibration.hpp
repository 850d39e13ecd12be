// The flash LIDAR's calibration fit (docs/pipeline.md, "Flash calibration"): range bias,
// boresight (dx, dy), optionally the range-jump size and the clock-drift terms, from the
// ray-traced line-of-sight residuals of every kept pixel by the grouped robust GLS (frames
// share a jitter; noise classes by intensity; near-side outliers as a mixture component), with
// outer passes that re-trace the pixels at the updated boresight (the model is nonlinear in it).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "lidar/measurement_model.hpp"
#include "lidar/surface.hpp"
#include "lidar/world.hpp"
#include "registration/calibration.hpp"
#include "registration/jackknife.hpp"

namespace xcal::registration {

/// Clock-drift terms estimated with bias and boresight (eqs. 8-9: delta_clock = RTLT (b + a (2u +
/// RTLT)), u = t_e - t_ref). The offset c is not separable from the range bias.
enum class ClockTerms { kNone, kLinear, kQuadratic };
const char* clock_terms_name(ClockTerms terms);  ///< "none", "linear", "quadratic"

/// Which column of the design holds which parameter (-1: not estimated).
struct FlashParameterLayout {
  static constexpr Eigen::Index kBias = 0, kDx = 1, kDy = 2;
  Eigen::Index jump = -1;     ///< range-jump size increment on the detected jump frames
  Eigen::Index clock_b = -1;  ///< linear drift (scaled column, see FlashCalibrationResult)
  Eigen::Index clock_a = -1;  ///< quadratic drift (scaled column)
  Eigen::Index size = 3;
  static FlashParameterLayout make(bool with_jump, ClockTerms clock);
  std::vector<std::string> names() const;
};

/// Settings of the flash calibration fit.
struct FlashCalibrationOptions {
  ClockTerms clock = ClockTerms::kNone;
  int max_passes = 5;  ///< linearise, solve, re-trace at the new boresight (>= 1)
  /// Converged when the boresight step is below this (mdeg; a tenth of a typical sigma).
  double boresight_step_tolerance_mdeg = 0.02;
  /// Intensity class edges (DN, increasing) of the noise model: class k holds the pixels with
  /// k edges at or below their intensity (the flash noise falls with intensity, docs/simulate.md).
  std::vector<double> intensity_class_edges_dn = {150, 250, 350, 450, 550, 700, 900, 1100};
  /// The GLS itself; near-side outliers on by default (the returns short of the surface are a
  /// one-sided population).
  GroupedLsqOptions lsq = [] {
    GroupedLsqOptions o;
    o.near_side_outliers = true;
    return o;
  }();
  /// The statistical sigmas are the larger of the formal GLS ones and the delete-a-block
  /// jackknife's over blocks of consecutive frames (errors shared by neighbouring frames: the
  /// DTM's mismatch under the track, slow pointing and trajectory errors). false: formal only.
  bool jackknife = true;
  JackknifeOptions jackknife_options;
  std::vector<std::string> validate() const;
};

/// One-sigma uncertainties of (range bias, dx, dy) from one source; m and rad.
struct SigmaTriple {
  double bias_m = 0.0;
  double dx_rad = 0.0;
  double dy_rad = 0.0;
};

/// Where the reported sigmas come from: total^2 = statistical^2 + trajectory^2 + attitude^2,
/// statistical = max(formal, jackknife) per parameter.
struct SigmaBudget {
  SigmaTriple formal;      ///< the GLS covariance (pixel noise and frame jitter)
  SigmaTriple jackknife;   ///< zero when not computed
  SigmaTriple trajectory;  ///< the bracketing OLA corrections' covariance, propagated
  SigmaTriple attitude;    ///< the campaign's attitude knowledge (constant over a scan)
  SigmaTriple total;
};

/// The pixels of the fit (equal sizes): observed range with the detected jumps' telemetry size
/// already removed on jump frames, and the first model results (a-priori geometry).
struct FlashFitRows {
  std::vector<double> t_tdb_s;
  std::vector<Eigen::Vector3d> los_L;
  std::vector<double> range_m;  ///< observed range, jump-corrected on jump frames
  std::vector<std::uint32_t> frame;
  std::vector<double> intensity_dn;
  std::vector<char> on_jump_frame;
  std::vector<lidar::RangeResult> model;
};

struct FlashCalibrationResult {
  GroupedLsqResult fit;  ///< the last solve (status, message, covariance in layout order)
  FlashParameterLayout layout;
  lidar::InstrumentGeometry geometry;  ///< a-priori geometry plus the estimated corrections
  double range_bias_m = std::numeric_limits<double>::quiet_NaN();  ///< total, a priori included
  double range_bias_sigma_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d boresight_sigma_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  double jump_increment_m = std::numeric_limits<double>::quiet_NaN();  ///< added to the prior
  double jump_increment_sigma_m = std::numeric_limits<double>::quiet_NaN();
  ClockTerms clock_estimated = ClockTerms::kNone;  ///< kNone when asked but not estimable
  std::string clock_message;  ///< why the clock terms were dropped; empty otherwise
  double clock_b = std::numeric_limits<double>::quiet_NaN();  ///< total (a priori + increment)
  double clock_b_sigma = std::numeric_limits<double>::quiet_NaN();
  double clock_a = std::numeric_limits<double>::quiet_NaN();
  double clock_a_sigma = std::numeric_limits<double>::quiet_NaN();
  JackknifeResult jackknife;  ///< of the last pass's linear problem (when options.jackknife)
  SigmaBudget sigma_budget;
  std::vector<double> postfit_m;          ///< per row, NaN where the row was never fitted
  std::vector<lidar::RangeResult> model;  ///< per row, at the last linearisation point
  int passes = 0;
  bool ok() const {
    return fit.status == LsqStatus::kConverged || fit.status == LsqStatus::kMaxIterations;
  }
};

/// Intensity class of a pixel: the number of edges at or below intensity_dn.
int intensity_class(double intensity_dn, const std::vector<double>& edges_dn);

/// Fits bias, boresight and the optional terms. Pass k solves about the boresight of pass k - 1
/// (the bias enters linearly and stays at its a-priori value in the re-trace); the fit stops when
/// the boresight step is below the tolerance. When the clock columns make the problem degenerate
/// (the drift is a range scale, usually inseparable from the bias over one scan), the fit starts
/// again without them and says so in clock_message. Throws std::invalid_argument on invalid
/// options or inconsistent sizes.
FlashCalibrationResult fit_flash_calibration(const lidar::World& world,
                                             const lidar::InstrumentGeometry& apriori,
                                             const lidar::SurfaceIntersector& surface,
                                             const lidar::ModelOptions& model,
                                             const FlashFitRows& rows,
                                             const FlashCalibrationOptions& options = {});

/// Adds the errors shared by every pixel of the scan to the result's sigmas (sigma_budget, then
/// range_bias_sigma_m and boresight_sigma_rad): a trajectory error c (covariance
/// trajectory_cov_L_m2 in the L frame at mid-scan) moves every line of sight's origin like the
/// footprint: its L-z component is a range bias, its L-x and L-y components at range R act as
/// boresight angles dy = c_x / R and dx = -c_y / R (Rx(dx) Ry(dy) z = (dy, -dx, 1) to first
/// order); an attitude error of attitude_sigma_rad per axis turns the lines of sight like a
/// boresight error. Both are constant over a scan, so no pixel average reduces them.
void add_shared_errors(const Eigen::Matrix3d& trajectory_cov_L_m2, double mean_range_m,
                       double attitude_sigma_rad, FlashCalibrationResult* result);

}  // namespace xcal::registration
