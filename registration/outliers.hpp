// Outlier removal before registration, as in the cross-calibration paper: first the points
// farther than 5 m from the terrain, then statistical outliers among the remaining scan points
// (mean distance to the k nearest neighbours above mean + n sigma). Every point gets a status;
// kept + removed == input.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <vector>

#include "lidar/shots.hpp"
#include "registration/icp.hpp"

namespace xcal::registration {

struct OutlierOptions {
  /// Remove points whose Euclidean distance to the nearest target point exceeds this
  /// (kOutlier5m). Euclidean, not point-to-plane: a point beyond the DTM's edge is far from
  /// the terrain even when it lies in the extension of the edge's tangent plane. > 0.
  double max_distance_to_terrain_m = 5.0;
  int statistical_k = 20;          ///< neighbours among the scan points (self excluded). >= 1
  double statistical_sigma = 3.0;  ///< n in mean + n sigma of the per-point mean distances. > 0
  bool statistical = true;         ///< run the statistical filter at all
  /// One message per broken rule, e.g. "statistical_k = 0: must be >= 1".
  std::vector<std::string> validate() const;
};

struct OutlierResult {
  /// Per input point: kValid (kept), kOutlier5m, kStatistical, or kBadValue (not finite).
  std::vector<lidar::ShotStatus> status;
  std::size_t num_far = 0;               ///< kOutlier5m
  std::size_t num_statistical = 0;       ///< kStatistical
  std::size_t num_bad = 0;               ///< kBadValue: a coordinate not finite
  std::size_t num_kept = 0;              ///< kValid; num_kept + num_far + num_statistical + num_bad
                                         ///< == input size
  double statistical_threshold_m = 0.0;  ///< mean + n sigma of the mean k-NN distances used
};

/// Classifies every scan point (A frame, metres). Throws std::invalid_argument when
/// options.validate() is not empty. Deterministic for any number of TBB threads.
OutlierResult remove_outliers(const std::vector<Eigen::Vector3d>& points_A,
                              const PlaneTarget& target, const OutlierOptions& options = {});

/// The same with one distance gate per point (max_distance_m[i] replaces
/// options.max_distance_to_terrain_m for point i; see noise_scaled_gates). Throws
/// std::invalid_argument when the sizes differ or a gate is not finite and > 0.
OutlierResult remove_outliers(const std::vector<Eigen::Vector3d>& points_A,
                              const PlaneTarget& target, const OutlierOptions& options,
                              const std::vector<double>& max_distance_m);

/// Distance gates that widen with a point's noise (docs/registration.md, "Noise-scaled gate"):
/// a fixed gate of a few metres cuts the Gaussian core of a noisy class (pixel SD 1.5-3.6 m on
/// a noisy flash unit) at 1.4-3 sigma, and since the cut is made about the a-priori geometry
/// rather than the true bias, and the near-side outliers fill one tail, what survives has a
/// location pulled toward the a-priori value (seen: -14 cm range bias). The gate of class c is
/// max(base_m, sigma_multiple x SD_c) with SD_c the MAD SD of the class's residuals about the
/// median of all of them: the core is then cut beyond 5 sigma only (a 6e-7 fraction), and a
/// quiet class keeps the fixed gate.
struct NoiseScaledGateOptions {
  double base_m = 5.0;          ///< the fixed gate (the paper's 5 m); never narrower. > 0
  double sigma_multiple = 5.0;  ///< class SDs of the core kept inside the gate. > 0
  std::vector<std::string> validate() const;
};

/// One gate per point from its line-of-sight residual (m, NaN: base_m) and noise class (>= 0).
/// Throws std::invalid_argument on invalid options or differing sizes.
std::vector<double> noise_scaled_gates(const std::vector<double>& residual_m,
                                       const std::vector<int>& noise_class,
                                       const NoiseScaledGateOptions& options = {});

/// The points whose status is kValid, in input order.
std::vector<Eigen::Vector3d> kept_points(const std::vector<Eigen::Vector3d>& points_A,
                                         const OutlierResult& result);

}  // namespace xcal::registration
