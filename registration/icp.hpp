// Robust point-to-plane ICP of a scan (flash or scanning LIDAR points) to the voxelised DTM:
// the reusable target index (PlaneTarget) and the L1-weighted iteratively reweighted least
// squares of Babin, Giguere and Pomerleau 2019 ("Analysis of robust functions for registration
// algorithms"), with the covariance, the information matrix and the weakly constrained
// directions of the answer. The equations are in docs/registration.md.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "dtm/voxel_dtm.hpp"

namespace xcal::registration {

/// The registration target: the DTM's points and unit normals with a KD-tree over the points.
/// The tree holds the points centred on their centroid in double, so that a tile 250 m from
/// the body centre keeps sub-micrometre resolution. Immutable once built; const queries are
/// thread-safe. Move-only (owns the tree).
class PlaneTarget {
 public:
  static constexpr std::size_t kNoIndex = std::numeric_limits<std::size_t>::max();

  struct Neighbour {
    std::size_t index = kNoIndex;  ///< into points_A()/normals_A(); kNoIndex on an empty target
    double distance_m = std::numeric_limits<double>::infinity();  ///< Euclidean, metres
  };

  /// Copies the target's points and normals. Throws std::invalid_argument when points_A and
  /// normals_A differ in size or a point or normal is not finite. An empty target is allowed
  /// (every query then returns kNoIndex).
  explicit PlaneTarget(const dtm::VoxelDtm& target);
  ~PlaneTarget();
  PlaneTarget(PlaneTarget&&) noexcept;
  PlaneTarget& operator=(PlaneTarget&&) noexcept;
  PlaneTarget(const PlaneTarget&) = delete;
  PlaneTarget& operator=(const PlaneTarget&) = delete;

  /// The nearest target point (Euclidean) to point_A (A frame, metres).
  Neighbour nearest(const Eigen::Vector3d& point_A) const;
  /// Same, for a point already centred (point_A - centroid_A()): what ICP uses internally.
  Neighbour nearest_centred(const Eigen::Vector3d& point_centred_m) const;
  /// Signed point-to-plane distance n . (point - q) to the plane of target point `index`.
  double point_to_plane_m(const Eigen::Vector3d& point_A, std::size_t index) const;

  std::size_t size() const;
  bool empty() const { return size() == 0; }
  const Eigen::Vector3d& centroid_A() const;
  const std::vector<Eigen::Vector3d>& points_A() const;
  const std::vector<Eigen::Vector3d>& normals_A() const;
  /// Target point `index` minus centroid_A().
  const Eigen::Vector3d& point_centred(std::size_t index) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Signed point-to-plane distance of every point (A frame) to the plane of its nearest target
/// point (Euclidean nearest neighbour, no distance cut); NaN on an empty target.
std::vector<double> point_to_plane_distances(const std::vector<Eigen::Vector3d>& points_A,
                                             const PlaneTarget& target);

/// Robust estimators (Babin et al. 2019, Table 1), as IRLS weights w(r) of the residual r.
/// u = r / (k s): s the residual scale (IcpOptions::scale_m, or 1.4826 MAD of the current
/// residuals), k the tuning constant (IcpOptions::tuning_k, or the default below: 95 %
/// asymptotic efficiency under Gaussian noise).
enum class Estimator {
  kL1,            ///< w = 1 / max(|r|, weight_floor_m); needs no scale
  kHuber,         ///< w = 1 for |u| <= 1, 1/|u| beyond; k = 1.345
  kCauchy,        ///< w = 1 / (1 + u^2); k = 2.3849
  kGemanMcClure,  ///< w = 1 / (1 + u^2)^2; k = 3.787 (redescending)
  kWelsch,        ///< w = exp(-u^2); k = 2.9846 (redescending)
  kTukey,         ///< w = (1 - u^2)^2 for |u| < 1, else 0; k = 4.6851 (redescending)
};

/// "l1", "huber", "cauchy", "geman_mcclure", "welsch", "tukey".
const char* estimator_name(Estimator estimator);
/// The default tuning constant k of an estimator (0 for kL1, which has none).
double default_tuning_k(Estimator estimator);

/// Robust point-to-plane ICP settings. Metres and radians.
struct IcpOptions {
  Estimator estimator = Estimator::kL1;  ///< Babin et al. 2019; L1 needs no scale.
  double weight_floor_m = 0.02;          ///< L1 weight is 1 / max(|r|, floor). > 0.
  double scale_m = 0.0;        ///< fixed residual scale s; 0: 1.4826 MAD of current residuals. >= 0
  double tuning_k = 0.0;       ///< k in units of s; 0: default_tuning_k(estimator). >= 0
  int max_iterations = 50;     ///< correspondence searches. >= 1
  int reweighting_passes = 8;  ///< IRLS solves per correspondence search. >= 1
  double max_correspondence_m = 5.0;  ///< no pair beyond this Euclidean distance. > 0
  double translation_tol_m = 1e-4;    ///< converged when one iteration moves less. > 0
  double rotation_tol_rad = 1e-6;     ///< ... and turns less than this. > 0
  /// ... or when the iteration's step is below this fraction of the transform's current sigma
  /// (Mahalanobis, posterior information with the prior): a tenth of a sigma moves nothing that
  /// matters, and ends the limit cycle of pairs changing samples on a strip. 0: off. >= 0
  double step_sigma_fraction = 0.1;
  std::size_t min_correspondences = 50;  ///< fewer: kTooFewPoints. >= 6
  /// A direction whose information, relative to the best constrained one, is below this is
  /// reported in weak_directions (rotations scaled by the scan's RMS radius, so that both
  /// compare as metres of displacement). In (0, 1).
  double weak_ratio = 1e-2;
  /// Below this relative information a direction is unobservable: the solve leaves it at the
  /// initial guess and the result terminates kDegenerate. In (0, weak_ratio].
  double degenerate_ratio = 1e-6;
  /// A-priori sigmas of the transform about the initial guess (0: no prior). With a prior the
  /// solve is the MAP one (the prior's information added to the IRLS system in its units), a
  /// direction whose data information is below the prior's along it (the data cannot see it
  /// better than it was known) is held near the initial guess and listed in weak_directions as
  /// "held at the prior", and the covariance is the posterior's. >= 0.
  double prior_sigma_translation_m = 0.0;
  double prior_sigma_rotation_rad = 0.0;
  /// One message per broken rule, e.g. "weight_floor_m = -1: must be > 0".
  std::vector<std::string> validate() const;
};

enum class Termination { kConverged, kMaxIterations, kTooFewPoints, kDegenerate };
/// "converged", "max_iterations", "too_few_points", "degenerate".
const char* termination_name(Termination termination);

/// Parameter order of covariance, information and weak_directions: a left perturbation
/// [dt_x, dt_y, dt_z (m), w_x, w_y, w_z (rad)] in the target (A) frame, the rotation about
/// the aligned scan centroid: x_target = exp([w]x) (T x_scan - c) + c + dt, c = T * centroid.
using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;

struct IcpResult {
  Eigen::Isometry3d T_target_from_scan = Eigen::Isometry3d::Identity();
  Eigen::Vector3d scan_centroid_target_m = Eigen::Vector3d::Zero();  ///< c above, A frame
  /// s^2 A^-1 B A^-1 (M-estimator sandwich, docs/registration.md); pseudo-inverse when
  /// kDegenerate (then nothing along the unobservable directions: read weak_directions).
  Matrix6d covariance = Matrix6d::Zero();
  Matrix6d information = Matrix6d::Zero();  ///< A B^-1 A / s^2 (inverse of covariance)
  /// Unit 6-vectors (order above) of eigenvectors of the scaled information below weak_ratio
  /// of the largest eigenvalue, weakest first; also named in words in `message`.
  std::vector<Vector6d> weak_directions;
  /// Per weak direction: its relative information (no prior), or with a prior the ratio of the
  /// data's information to the prior's along it (generalised eigenvalue, < 1 when held).
  std::vector<double> weak_ratios;
  /// Per weak direction: true when the data see it less well than the prior
  /// (IcpOptions::prior_sigma_*), which then holds it near the initial guess.
  std::vector<bool> weak_held;
  Termination termination = Termination::kMaxIterations;
  std::string message;                       ///< Why it stopped, in words a user can act on.
  int iterations = 0;                        ///< correspondence searches done
  std::size_t num_correspondences = 0;       ///< pairs within max_correspondence_m, last iteration
  double residual_scale_m = 0.0;             ///< s: 1.4826 MAD of the final residuals (or fixed)
  double median_abs_point_to_plane_m = 0.0;  ///< of the final pairs
  std::size_t num_above = 0;  ///< final pairs with residual > 0 (outside the surface)
  std::size_t num_below = 0;  ///< final pairs with residual < 0
  /// Per input point: signed point-to-plane n . (T p - q) at the final transform, NaN for
  /// points without a correspondence (or not finite).
  std::vector<double> residuals_m;

  bool ok() const { return termination == Termination::kConverged; }
};

/// Aligns scan points (A frame, metres) to the target. Bad data never throws: read termination.
/// Non-finite scan points get no correspondence. Deterministic: the same result for any
/// number of TBB threads. Throws std::invalid_argument when options.validate() is not empty.
IcpResult align(const std::vector<Eigen::Vector3d>& scan_points_A, const PlaneTarget& target,
                const Eigen::Isometry3d& T_target_from_scan_initial,
                const IcpOptions& options = {});

}  // namespace xcal::registration
