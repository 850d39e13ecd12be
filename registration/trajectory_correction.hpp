// The trajectory error measured with OLA (docs/pipeline.md, "Trajectory correction"): per OLA
// scan a position offset and rate c(t) = c0 + c1 (t - t_mid) (N frame) added to the campaign's
// spacecraft trajectory, fitted by Gauss-Newton on the ray-traced line-of-sight residuals, and
// its series between scans (a cubic Hermite on the anchors' values and rates) that the flash
// scans bracketed by them use.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "lidar/measurement_model.hpp"
#include "lidar/surface.hpp"
#include "lidar/world.hpp"
#include "registration/calibration.hpp"
#include "registration/jackknife.hpp"

namespace xcal::registration {

/// One OLA scan's trajectory correction c(t) = c0_m + c1_m_s (t - t_mid_s), N frame, metres.
struct TrajectoryAnchor {
  std::string scan_id;
  double t_mid_s = 0.0;    ///< TDB s, middle of the scan's used shots
  double t_begin_s = 0.0;  ///< TDB s, first used shot
  double t_end_s = 0.0;    ///< TDB s, last used shot
  Eigen::Vector3d c0_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d c1_m_s = Eigen::Vector3d::Zero();
  /// Covariance of (c0, c1 * rate_scale_s) as fitted (m^2; the rate column scaled by the scan's
  /// half span).
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Zero();
  double rate_scale_s = 1.0;
};

/// The correction and its rate at one epoch.
struct TrajectoryCorrection {
  Eigen::Vector3d c_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d c_dot_m_s = Eigen::Vector3d::Zero();
};

/// The correction at t_tdb_s from anchors sorted by t_mid_s: between two anchors the cubic
/// Hermite on their values and rates (the trajectory error varies smoothly over hours); before
/// the first or after the last anchor that anchor's own line; zero without anchors.
TrajectoryCorrection correction_at(const std::vector<TrajectoryAnchor>& anchors, double t_tdb_s);

/// Covariance (N frame, m^2) of the trajectory correction c(t) at t_tdb_s (correction_at) from
/// its anchors' covariances: c is linear in each anchor's (c0, c1 rate_scale_s) through the
/// Hermite weights (or the line beyond the outermost anchor), and the anchors are independent
/// (different OLA scans).
Eigen::Matrix3d correction_covariance(const std::vector<TrajectoryAnchor>& anchors, double t_tdb_s);

/// The world with the spacecraft trajectory corrected at every ephemeris sample (position plus
/// c, velocity plus c_dot); the world itself without anchors.
lidar::World corrected_world(const lidar::World& world,
                             const std::vector<TrajectoryAnchor>& anchors);

/// The anchors that bracket a span: the nearest anchor with t_mid at or before t_begin_s and the
/// nearest at or after t_end_s (either may be missing).
struct Bracket {
  std::vector<TrajectoryAnchor> anchors;  ///< before, then after
  std::string scan_ids;                   ///< "OLA-01, OLA-02", empty without anchors
};
Bracket bracketing_anchors(const std::vector<TrajectoryAnchor>& anchors, double t_begin_s,
                           double t_end_s);

/// Settings of the OLA trajectory fit. Metres, seconds.
struct TrajectoryFitOptions {
  /// Gauss-Newton steps at most: the partials come from the DTM's facet normals, noisy at the
  /// facet scale, so one linear step underestimates the lateral offset (errors in the
  /// regressors); re-tracing with the corrected trajectory converges to the consistent solution.
  int max_gauss_newton_steps = 6;
  /// Converged when both the offset step and the scaled rate step are below this (m).
  double step_tolerance_m = 2e-4;
  /// Shots whose residual exceeds this (m) are left out of a step (outliers, wrong facet).
  double residual_gate_m = 5.0;
  /// Shots with |n . u| below this (grazing incidence: the partial -n/(n.u) explodes) are left out.
  double min_abs_cos_incidence = 1e-3;
  /// The anchor's covariance: the formal one, each parameter's SD scaled up to the delete-a-block
  /// jackknife's over blocks of consecutive shots where that is larger (the DTM's mismatch under
  /// a stretch of the raster is shared by its shots). Off by default: it costs one fit per block
  /// on 10^5 shots, and the anchors' sigmas (sub-millimetre) barely move a flash sigma.
  bool jackknife = false;
  JackknifeOptions jackknife_options;
  /// Rows per parallel block when forming the partials (a performance setting only).
  std::size_t rows_per_block = 1024;
  /// One message per broken rule, e.g. "residual_gate_m = -1: must be > 0".
  std::vector<std::string> validate() const;
};

/// The shots of one OLA scan that the fit uses (equal sizes), with their first model results.
struct TrajectoryFitShots {
  std::vector<double> t_tdb_s;
  std::vector<Eigen::Vector3d> los_L;
  std::vector<double> range_m;            ///< observed
  std::vector<lidar::RangeResult> model;  ///< ray-traced with the a-priori trajectory
  double t_begin_s = 0.0, t_end_s = 0.0;  ///< the scan's span (anchor epochs)
};

struct TrajectoryFitResult {
  TrajectoryAnchor anchor;     ///< the correction (zero when the first step failed)
  GroupedLsqResult last_step;  ///< the last linear solve (status, message, covariance)
  int gauss_newton_steps = 0;  ///< steps taken (>= 1)
  double dt_scale_s = 1.0;     ///< the rate column's time unit: max(1, half the span)
  bool ok() const {
    return last_step.status == LsqStatus::kConverged ||
           last_step.status == LsqStatus::kMaxIterations;
  }
  std::string message;        ///< the last solve's message and the number of steps
  JackknifeResult jackknife;  ///< of the last step's linear problem (when options.jackknife)
};

/// Fits c0, c1 so that the corrected trajectory explains the shots: r = J c with J = -n / (n . u)
/// (n the facet normal and u the line of sight, N frame; a position offset c of the lidar moves
/// the hit along u by -n.c / n.u), rate column scaled by (t - t_mid) / dt_scale. Each step
/// re-traces the shots with the corrected world. Throws std::invalid_argument on invalid
/// options or inconsistent sizes.
TrajectoryFitResult fit_trajectory_correction(const lidar::World& world,
                                              const lidar::InstrumentGeometry& instrument,
                                              const lidar::SurfaceIntersector& surface,
                                              const lidar::ModelOptions& model,
                                              TrajectoryFitShots shots, const std::string& scan_id,
                                              const TrajectoryFitOptions& options = {});

}  // namespace xcal::registration
