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

/// The points whose status is kValid, in input order.
std::vector<Eigen::Vector3d> kept_points(const std::vector<Eigen::Vector3d>& points_A,
                                         const OutlierResult& result);

}  // namespace xcal::registration
