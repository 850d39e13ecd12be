// The calibration ICP (docs/registration.md, "Calibration ICP"): a robust L1 point-to-plane
// registration of a flash scan's pixels to the terrain whose unknowns are the instrument's own,
// the range bias and the boresight (dx, dy), instead of a rigid transform of the cloud. Every
// iteration places every pixel at the current parameters (the point-cloud projection model,
// eqs. 10-11, lidar::project_ranges: exactly when the parameters have moved by more than
// reproject_*, else by its per-pixel linearisation, and exactly at the end), pairs each point
// with the plane under it along its line of sight in a VoxelPlaneMap (its column's cell planes,
// or the nearest sample), and solves the IRLS L1 point-to-plane problem in the three
// parameters, then a few iterations more with Tukey's biweight from the L1 answer (resistant to
// one-sided contamination). A second estimate beside the line-of-sight GLS
// (registration/flash_calibration.hpp) from the same pixels.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "lidar/measurement_model.hpp"
#include "lidar/world.hpp"
#include "registration/voxel_plane_map.hpp"

namespace xcal::registration {

struct CalibrationIcpOptions {
  double weight_floor_m = 0.02;  ///< L1 weight 1 / max(|r|, floor); > 0
  /// No pair beyond this point-to-plane distance; the cut used is the smaller of this and the
  /// map's cell along the view direction (the 27 cells hold every sample within one cell: the
  /// cut is then symmetric about the surface). 2 m: 3 SD of a GNC pixel's noise; cuts the
  /// near-side returns metres short of the surface. > 0.
  double max_correspondence_m = 2.0;
  /// Residuals are point-to-plane distances divided by |n . u| (line-of-sight units, the
  /// pixels' noise being along the line of sight); a pair seen more obliquely than this cosine
  /// (78 deg) is left out: its division would amplify the plane's own errors. In (0, 1).
  double min_cos_incidence = 0.2;
  /// Pairs from the map's cell planes (VoxelPlaneMap::cell_plane_under: a key lookup of the
  /// point's column, planes fitted once per target) instead of the sample nearest the line of
  /// sight among the ~100 of the 27 cells (under()). The answers agree within a small fraction
  /// of a sigma (docs/registration.md, "Cell planes"); the searches are several times cheaper.
  bool use_cell_planes = true;
  int max_iterations = 30;     ///< correspondence searches of the L1 phase; >= 1
  int reweighting_passes = 8;  ///< IRLS solves per search (pairs and Jacobian fixed); >= 1
  /// After the L1 iterations end (converged or at max_iterations), up to biweight_iterations
  /// more searches with Tukey's biweight, w = (1 - u^2)^2 for |u| < 1 (0 beyond), u = r / c,
  /// c = biweight_k s, s = 1.4826 MAD of the line-of-sight residuals at the L1 answer (held
  /// fixed). The L1's psi = sign(r) counts every residual alike, so a one-sided contamination
  /// (near-side returns metres short of the surface) moves its median by about eps / (2 f(0));
  /// the biweight gives nothing to residuals beyond c and little near it. 3: rejection beyond
  /// 3 sigma, and on Gaussian noise 0.91 of the L1's sigma (its efficiency 0.77 against the
  /// L1's 0.64; docs/registration.md). 0 iterations: the L1 answer. > 0; >= 0.
  double biweight_k = 3.0;
  int biweight_iterations = 10;
  /// Converged when one iteration changes each parameter by less than its tolerance or by less
  /// than step_sigma_fraction of its current formal sigma, whichever is larger (0.1 mm and
  /// 0.1 urad: a hundredth of a flash scan's sigmas). The fraction ends the limit cycle of
  /// pixels changing samples between iterations (on a level plane the angles swing by ~0.03
  /// sigma per iteration; on a 15 m GNC strip the boresight by up to ~0.08 sigma): a tenth of a
  /// sigma moves nothing that matters. > 0.
  double bias_tol_m = 1e-4;
  double boresight_tol_rad = 1e-7;
  double step_sigma_fraction = 0.1;
  std::size_t min_correspondences = 50;  ///< fewer pairs: kTooFewPoints; >= 3
  /// Between exact re-projections the points move by the partials (the projection is ~11 us a
  /// pixel: re-projecting 50 000 pixels at each of 20 iterations cost 7 s a scan). A pixel is
  /// re-projected when the parameters have moved this far from its last projection (the
  /// linearisation then errs by rho |d theta|^2 / 2 <= 0.08 mm at 650 m), and always at the
  /// end. > 0.
  double reproject_bias_m = 1.0;
  double reproject_rad = 5e-4;
  /// Below this relative information (smallest over largest eigenvalue of the 3x3 normal matrix
  /// in [m, m, m] units: angles times the mean range) the problem is kDegenerate. In (0, 1).
  double degenerate_ratio = 1e-8;
  std::vector<std::string> validate() const;
};

/// The pixels: emission epoch, line of sight (L frame, nominal mounting) and observed range
/// (jump frames already corrected or left out by the caller); equal sizes. `group` (optional:
/// empty, or one id per row) names rows that share an error, a flash frame's range jitter:
/// the covariance is then the cluster-robust sandwich over the groups.
struct CalibrationIcpRows {
  std::vector<double> t_tdb_s;
  std::vector<Eigen::Vector3d> los_L;
  std::vector<double> range_m;
  std::vector<std::uint32_t> group;
};

enum class CalibrationIcpStatus { kConverged, kMaxIterations, kTooFewPoints, kDegenerate };
/// "converged", "max_iterations", "too_few_points", "degenerate".
const char* calibration_icp_status_name(CalibrationIcpStatus status);

struct CalibrationIcpResult {
  CalibrationIcpStatus status = CalibrationIcpStatus::kTooFewPoints;
  std::string message;  ///< why it stopped, pairs, residual scale, the estimate in words
  /// Totals (a priori included), as lidar::InstrumentGeometry holds them.
  double range_bias_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  /// Covariance of (bias m, dx rad, dy rad): the M-estimator sandwich A^-1 B A^-1 of the last
  /// phase's robust function (the biweight's, or the L1's with the robust residual scale;
  /// docs/registration.md), B summed over the rows' groups when they are given (else equal to
  /// covariance_formal); the sigmas are its diagonal's roots.
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Constant(std::numeric_limits<double>::quiet_NaN());
  /// The same with every row independent (B summed over rows).
  Eigen::Matrix3d covariance_formal =
      Eigen::Matrix3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double range_bias_sigma_m = std::numeric_limits<double>::quiet_NaN();
  Eigen::Vector2d boresight_sigma_rad =
      Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  int iterations = 0;           ///< correspondence searches (+ IRLS solves) done
  int biweight_iterations = 0;  ///< of which in the biweight phase
  double biweight_c_m = std::numeric_limits<double>::quiet_NaN();  ///< its rejection point c
  int num_projections = 0;              ///< exact projections of every row (eqs. 10-11)
  std::size_t num_correspondences = 0;  ///< pairs at the final parameters
  std::size_t num_projected = 0;        ///< rows projected (valid) at the final parameters
  /// 1.4826 MAD of the line-of-sight residuals (point-to-plane / |n . u|): the pixels' noise
  double residual_scale_m = std::numeric_limits<double>::quiet_NaN();
  double median_abs_point_to_plane_m = std::numeric_limits<double>::quiet_NaN();
  /// Per row at the final parameters: the projected point (NaN when not projected) and its
  /// signed point-to-plane distance (NaN without a pair).
  std::vector<Eigen::Vector3d> points_A;
  std::vector<double> point_to_plane_m;

  bool ok() const {
    return status == CalibrationIcpStatus::kConverged ||
           status == CalibrationIcpStatus::kMaxIterations;
  }
};

/// Estimates the range bias and boresight of `apriori` (the starting point; its clock model and
/// mounting are held) from the rows against the target. Deterministic for any number of TBB
/// threads. Bad data never throws (read status); throws std::invalid_argument when the options
/// are invalid or the rows' sizes differ.
CalibrationIcpResult calibration_icp(const lidar::World& world,
                                     const lidar::InstrumentGeometry& apriori,
                                     const lidar::ModelOptions& model,
                                     const CalibrationIcpRows& rows, const VoxelPlaneMap& target,
                                     const CalibrationIcpOptions& options = {});

}  // namespace xcal::registration
